"""node_common.spin cleans up whatever fails: the node is destroyed, rclpy shut down and the
throttle's temporary Fast DDS profile file removed, even when close() or rclpy.init raises."""
import os
import pathlib

import pytest

rclpy = pytest.importorskip("rclpy", reason="run inside the workspace env (scripts/test)")
from rclpy.node import Node  # noqa: E402

from flycns_bridge import node_common, qos  # noqa: E402

# limb_0 writes a packet topic: a throttle on the command line makes spin write a profile file.
THROTTLED_ARGS = ["limb_node", "--ros-args", "-p", "qos:=throttled_40000"]


@pytest.fixture
def in_process(monkeypatch):
    """spin run inside the test process: no profile from the environment, and neither the fault
    handler (it would write into pytest's capture) nor gc.freeze left behind."""
    for name in (qos.PROFILES_ENV, qos.MODE_ENV):  # set first, so that the undo also removes what spin sets
        monkeypatch.setenv(name, "")
        monkeypatch.delenv(name)
    monkeypatch.setattr(node_common.faulthandler, "enable", lambda: None)
    monkeypatch.setattr(node_common.gc, "freeze", lambda: None)


class _CloseFails(Node):
    """A node that is finished at once and whose close() raises."""

    def __init__(self, seen: dict) -> None:
        super().__init__("flycns_test_close_fails")
        self.seen, self.finished = seen, True
        seen["profile"] = os.environ[qos.PROFILES_ENV]

    def close(self) -> None:
        raise RuntimeError("close failed")

    def destroy_node(self) -> None:
        self.seen["destroyed"] = True
        super().destroy_node()


def test_a_node_whose_close_raises_is_still_destroyed_and_its_profile_file_removed(in_process):
    seen: dict = {}
    with pytest.raises(RuntimeError, match="close failed"):
        node_common.spin(lambda: _CloseFails(seen), THROTTLED_ARGS, "limb_0")
    assert seen.get("destroyed") and not rclpy.ok()
    assert not pathlib.Path(seen["profile"]).exists()


def test_the_profile_file_is_removed_when_rclpy_fails_to_start(in_process, monkeypatch):
    seen: dict = {}

    def init_fails(args=None) -> None:
        seen["profile"] = os.environ[qos.PROFILES_ENV]
        raise RuntimeError("init failed")

    monkeypatch.setattr(node_common.rclpy, "init", init_fails)
    with pytest.raises(RuntimeError, match="init failed"):
        node_common.spin(lambda: None, THROTTLED_ARGS, "limb_0")
    assert not pathlib.Path(seen["profile"]).exists()
