"""The recorder acts only on slots that pass every node's checks: a forged STOP is recorded but
does not close the bag; the bus's own STOP does."""
import time

import pytest

rclpy = pytest.importorskip("rclpy", reason="run inside the workspace env (scripts/test)")
from flycns_msgs.msg import BusSlot  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402

from flycns_bridge import auth, wire  # noqa: E402
from flycns_bridge.audit import audit  # noqa: E402
from flycns_bridge.bag import read_messages  # noqa: E402
from flycns_bridge.topics import SLOT_TOPIC  # noqa: E402

KEY = auth.new_key()


@pytest.fixture
def recorder(tmp_path, monkeypatch):
    """A late-joining recorder (as scripts/record starts it) holding the run's key, and a
    publisher of /bus/slot, on a domain of their own."""
    monkeypatch.setenv(auth.KEY_ENV, KEY.hex())
    rclpy.init(args=["--ros-args", "-p", f"bag:={tmp_path / 'bag'}", "-p", "handshake:=false"])
    from flycns_bridge.recorder import RecorderNode

    node = RecorderNode()
    other = rclpy.create_node("slot_writer")
    pub = other.create_publisher(BusSlot, SLOT_TOPIC, node.wiring.qos(SLOT_TOPIC))
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    executor.add_node(other)
    _spin_until(executor, lambda: pub.get_subscription_count() >= 1, 10.0)  # the bag's, which it also acts on
    yield node, pub, executor
    node.close()
    node.destroy_node()
    other.destroy_node()
    rclpy.shutdown()


def _spin_until(executor, done, seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while not done() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    return done()


def _stop(key: bytes | None) -> bytes:
    raw = serialize_message(BusSlot(bus_id=7, episode=0, step=100, phase=BusSlot.PHASE_STOP))
    return auth.sign_raw(wire.codec(BusSlot), raw, key)


def test_a_forged_stop_is_recorded_but_does_not_close_the_bag(recorder, tmp_path):
    node, pub, executor = recorder
    pub.publish(_stop(None))  # no MAC
    assert not _spin_until(executor, lambda: node.finished, 2.0)
    pub.publish(_stop(KEY))
    assert _spin_until(executor, lambda: node.finished, 5.0)
    node.close()
    slots = [m for m in read_messages(tmp_path / "bag").messages if m.topic == SLOT_TOPIC]
    assert len(slots) == 2  # the bag holds what crossed DDS, the forgery included
    report = audit(tmp_path / "bag", KEY)
    assert report["forged_slots"] == 1 and not report["ended_before_stop"]
