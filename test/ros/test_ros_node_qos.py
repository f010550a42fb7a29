"""A node given a throttled QoS by name gets the throttle, however it is started, or refuses to start;
its data topics, which the throttle does not cover, are wired reliable.

The writer is a real process started as a graph node is (node_common.spin, parameters on its
command line, no launcher): it sends a burst of packets, and the flow controller of a throttle
spreads them over more than a second where an unthrottled writer delivers them at once.
"""
import os
import pathlib
import subprocess
import sys
import time

import pytest

rclpy = pytest.importorskip("rclpy", reason="run inside the workspace env (scripts/test)")
from flycns_msgs.msg import BusPacket  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from flycns_bridge import qos  # noqa: E402
from flycns_bridge.node_common import Wiring  # noqa: E402

HERE = pathlib.Path(__file__).parent
sys.path.insert(0, str(HERE))
from burst_writer import BURST, TOPIC  # noqa: E402

# throttled_10000 lets 1000 B per 100 ms onto the wire: a few ~250-byte packets per period, so
# the burst takes about 1.4 s (unthrottled: about 0.05 s). Half a second tells them apart.
THROTTLE, SPREAD_S = "throttled_10000", 0.5


@pytest.fixture
def no_profile_env(monkeypatch):
    """No Fast DDS profile from the environment this test runs in."""
    for name in (qos.PROFILES_ENV, qos.MODE_ENV):
        monkeypatch.delenv(name, raising=False)


def _writer(ros_args: list[str], env: dict | None = None) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(HERE / "burst_writer.py"), "--ros-args", *ros_args],
                            env={**os.environ, **(env or {})}, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


def _burst_span(writer: subprocess.Popen) -> float:
    """Seconds between the first and the last packet of the writer's burst, as received here."""
    rclpy.init()
    node = rclpy.create_node("flycns_test_burst_reader")
    arrivals: list[float] = []
    try:
        node.create_subscription(BusPacket, TOPIC, lambda _: arrivals.append(time.monotonic()),
                                 qos.qos_profile("reliable"))
        deadline = time.monotonic() + 60.0
        while len(arrivals) < BURST and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
            assert writer.poll() is None, writer.communicate()[0].decode(errors="replace")
    finally:
        writer.terminate()
        writer.wait(timeout=10)
        node.destroy_node()
        rclpy.shutdown()
    assert len(arrivals) == BURST
    return arrivals[-1] - arrivals[0]


def test_a_throttled_qos_on_the_command_line_throttles_the_writer(no_profile_env):
    assert _burst_span(_writer(["-p", f"qos:={THROTTLE}"])) > SPREAD_S


def test_a_throttled_qos_in_a_wildcard_params_file_throttles_the_writer(no_profile_env, tmp_path):
    params = tmp_path / "params.yaml"  # the form ros2 launch writes a node's parameters in
    params.write_text(f"/**:\n  ros__parameters:\n    qos_overrides: {TOPIC}={THROTTLE}\n")
    assert _burst_span(_writer(["--params-file", str(params)])) > SPREAD_S


def test_an_unthrottled_writer_delivers_the_burst_at_once(no_profile_env):
    assert _burst_span(_writer(["-p", "qos:=reliable"])) < SPREAD_S


def test_a_throttle_the_environment_does_not_provide_is_refused_naming_what_to_do(no_profile_env, tmp_path):
    env = qos.throttle_env({TOPIC: "throttled_20000"}, tmp_path / "other.xml")  # another rate
    writer = _writer(["-p", f"qos:={THROTTLE}"], env)
    out = writer.communicate(timeout=60)[0].decode(errors="replace")
    assert writer.returncode == 2, out
    assert f"{TOPIC}={THROTTLE}" in out and qos.PROFILES_ENV in out and "--ros-args -p qos:=" in out


def test_under_a_throttled_qos_the_sim_wires_its_data_topics_reliable(no_profile_env):
    rclpy.init()
    node = rclpy.create_node("flycns_test_sim", parameter_overrides=[Parameter("qos", value="throttled_40000")])
    try:
        wiring = Wiring(node, "sim", "modular")  # it writes no packet topic: no profile file to refuse
        assert {wiring.profile(t).name for t in ("/limb_0/state", "/body/state", "/limb_0/command")} == {"reliable"}
    finally:
        node.destroy_node()
        rclpy.shutdown()
