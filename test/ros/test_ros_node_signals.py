"""A node stopped by SIGTERM (as a supervisor or `kill` stops it) exits as one stopped by a
signal, status 130, without a traceback."""
import os
import pathlib
import signal
import subprocess
import time

import pytest

rclpy = pytest.importorskip("rclpy", reason="run inside the workspace env (scripts/test)")

from flycns_bringup.launcher import find_executable  # noqa: E402

POLICY = pathlib.Path(__file__).resolve().parents[2] / "policies" / "full"


def _wait_for_publisher(topic: str, proc: subprocess.Popen, seconds: float = 90.0) -> None:
    rclpy.init()
    node = rclpy.create_node("flycns_test_signal_watch")
    try:
        deadline = time.monotonic() + seconds
        while not node.count_publishers(topic):
            assert proc.poll() is None, "the node exited before it started"
            assert time.monotonic() < deadline, f"no publisher on {topic}"
            rclpy.spin_once(node, timeout_sec=0.2)
    finally:
        node.destroy_node()
        rclpy.shutdown()


def test_sigterm_stops_a_running_node_with_status_130_and_no_traceback(monkeypatch):
    monkeypatch.setenv("ROS_DOMAIN_ID", str(200 + os.getpid() % 30))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    proc = subprocess.Popen([find_executable("flycns_limb", "limb_node"), "--ros-args", "-p", "limb:=3",
                             "-p", f"policy_dir:={POLICY}"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    try:
        _wait_for_publisher("/limb_3/ascending", proc)
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, out
    assert "Traceback" not in out and "cannot start" not in out
