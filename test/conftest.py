"""Make the workspace's pure-Python packages importable straight from src/ in tests, and give
the test session a ROS domain no other test session on this host holds."""
import fcntl
import os
import pathlib
import sys

import pytest

_SRC = pathlib.Path(__file__).resolve().parents[1] / "src"
for pkg in sorted(_SRC.iterdir()):
    if (pkg / "package.xml").exists() and str(pkg) not in sys.path:
        sys.path.insert(0, str(pkg))

# Fast DDS maps a domain id to UDP ports up to id 232; 0 and the ones just above are where a
# user's own graph runs.
TEST_DOMAINS = range(100, 230)


def _claim_domain(first: int | None = None):
    """A domain id and the open lock file that holds it for this process (flock: released when
    the process ends, however it ends), trying `first` first (by default one drawn from the pid)."""
    start = os.getpid() % len(TEST_DOMAINS) if first is None else TEST_DOMAINS.index(first)
    for k in range(len(TEST_DOMAINS)):
        domain = TEST_DOMAINS[(start + k) % len(TEST_DOMAINS)]
        path = f"/tmp/flycns-test-ros-domain-{domain}.lock"
        try:  # another user's lock file can be read (flock needs no more), not opened for writing
            lock = open(path, "r") if os.path.exists(path) else open(path, "a")
        except OSError:
            continue
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            lock.close()
            continue
        return domain, lock
    raise RuntimeError(f"every test ROS domain {TEST_DOMAINS.start}-{TEST_DOMAINS.stop - 1} is held by another session")


@pytest.fixture(autouse=True, scope="session")
def private_ros_domain():
    """This session's nodes meet only each other: one domain per test session, on this host only."""
    domain, lock = _claim_domain()
    names = ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")
    saved = {name: os.environ.get(name) for name in names}
    os.environ.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    yield domain
    for name, value in saved.items():
        if value is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = value
    lock.close()
