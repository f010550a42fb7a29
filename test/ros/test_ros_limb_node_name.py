"""A limb node started as the README says (`-p limb:=N`, no remap) is named limb_N, the name the
topic table gives limb N's writer, so the bus does not count it as a publisher of another graph."""
import pathlib
import signal
import subprocess

import pytest

rclpy = pytest.importorskip("rclpy", reason="run inside the workspace env (scripts/test)")

from flycns_bringup.launcher import find_executable  # noqa: E402
from flycns_limb.limb_node import node_name  # noqa: E402
from graph_watch import wait_on_graph  # noqa: E402

POLICY = pathlib.Path(__file__).resolve().parents[2] / "policies" / "full"


@pytest.mark.parametrize("cli, name", [({"limb": 2}, "limb_2"), ({}, "limb_0"), ({"limb": "3"}, "limb_3"),
                                       ({"limb": 4}, "limb"), ({"limb": True}, "limb"), ({"limb": "x"}, "limb")])
def test_a_limb_is_named_after_its_index(cli, name):
    assert node_name(cli) == name


def _node_names(wanted: set[str], procs: list[subprocess.Popen]) -> set[str]:
    """The node names on this domain once `wanted` are among them and every limb has started (its
    packet publisher is up: a node stopped while it is still starting may linger), or the time is up."""
    names: set[str] = set()

    def started(node) -> bool:
        names.clear()
        names.update(node.get_node_names())
        return wanted <= names and all(node.count_publishers(f"/limb_{i}/ascending") for i in (1, 2))

    wait_on_graph(started, procs)
    return names


def test_a_limb_started_with_only_its_index_is_named_limb_n_and_a_remap_still_wins():
    exe = find_executable("flycns_limb", "limb_node")
    common = ["-p", f"policy_dir:={POLICY}"]
    procs = [subprocess.Popen([exe, "--ros-args", "-p", "limb:=2", *common], stdout=subprocess.DEVNULL,
                              stderr=subprocess.STDOUT),
             subprocess.Popen([exe, "--ros-args", "-r", "__node:=front_left", "-p", "limb:=1", *common],
                              stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)]
    try:
        names = _node_names({"limb_2", "front_left"}, procs)
    finally:
        for p in procs:  # as the launcher stops a node
            p.send_signal(signal.SIGINT)
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    assert {"limb_2", "front_left"} <= names and "limb" not in names
