"""Fixtures of the graph tests: real processes talking over Fast DDS on a private domain."""
import os
import pathlib
import threading
import time

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
POLICIES = pathlib.Path(os.environ.get("FLYCNS_TEST_POLICIES", REPO / "policies"))


@pytest.fixture(autouse=True, scope="session")
def needs_rclpy():
    """The graphs run on the session's private domain (test/conftest.py: private_ros_domain)."""
    pytest.importorskip("rclpy", reason="run inside the workspace env (scripts/test)")


def policy_dir(name: str) -> pathlib.Path:
    path = POLICIES / name
    assert (path / "manifest.json").is_file(), f"shipped policy {path} is missing"
    return path


def after_step_0(procs, seconds: float, then) -> None:
    """Call `then(procs)` `seconds` after the bus logged that the run is under way, however long
    the graph took to start."""
    bus_log = next(p for p in procs if p.name == "bus").log

    def later():
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and "step 0 begins" not in bus_log.read_text(errors="replace"):
            time.sleep(0.1)
        time.sleep(seconds)
        then(procs)
    threading.Thread(target=later, daemon=True).start()


def kill(name: str):
    """A fault: SIGKILL the graph's process called `name`."""
    return lambda procs: next(p for p in procs if p.name == name).popen.kill()
