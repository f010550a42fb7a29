"""Every flycns_msgs type crosses Fast DDS between two processes with all fields intact."""
import os
import pathlib
import subprocess
import sys
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy", reason="run inside the workspace env (scripts/test)")
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402

HERE = pathlib.Path(__file__).parent
sys.path.insert(0, str(HERE))
from msg_samples import TOPICS, samples  # noqa: E402


def _assert_same(a, b, path=""):
    fields = getattr(a, "get_fields_and_field_types", None)
    if fields is None:
        if isinstance(a, (np.ndarray, list, tuple)) or hasattr(a, "__array__"):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=path)
        else:
            assert a == b, f"{path}: {a!r} != {b!r}"
        return
    for name in fields():
        _assert_same(getattr(a, name), getattr(b, name), f"{path}.{name}")


def test_every_message_type_arrives_field_by_field():
    expected = samples()
    env = dict(os.environ, PYTHONPATH=f"{HERE}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    publisher = subprocess.Popen([sys.executable, str(HERE / "publish_samples.py")], env=env)
    rclpy.init()
    node = rclpy.create_node("flycns_test_checker")
    received = {}
    try:
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        for topic, cls in TOPICS.items():
            node.create_subscription(cls, topic, lambda m, t=topic: received.setdefault(t, m), qos)
        deadline = time.monotonic() + 30.0
        while len(received) < len(TOPICS) and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
            assert publisher.poll() is None, "publisher process died"
    finally:
        publisher.terminate()
        publisher.wait(timeout=10)
        node.destroy_node()
        rclpy.shutdown()
    assert set(received) == set(TOPICS), f"missing: {set(TOPICS) - set(received)}"
    for topic in TOPICS:
        _assert_same(received[topic], expected[topic], topic)
