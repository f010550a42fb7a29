"""A node stopped by SIGTERM (as a supervisor or `kill` stops it) exits as one stopped by a
signal, status 130, without a traceback."""
import pathlib
import signal
import subprocess

import pytest

rclpy = pytest.importorskip("rclpy", reason="run inside the workspace env (scripts/test)")

from flycns_bringup.launcher import find_executable  # noqa: E402
from graph_watch import wait_on_graph  # noqa: E402

POLICY = pathlib.Path(__file__).resolve().parents[2] / "policies" / "full"


def test_sigterm_stops_a_running_node_with_status_130_and_no_traceback():
    proc = subprocess.Popen([find_executable("flycns_limb", "limb_node"), "--ros-args", "-p", "limb:=3",
                             "-p", f"policy_dir:={POLICY}"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    try:
        assert wait_on_graph(lambda node: node.count_publishers("/limb_3/ascending") > 0, [proc]), \
            "the limb never published"
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, out
    assert "Traceback" not in out and "cannot start" not in out
