"""Degraded modes of a realtime graph, as a real robot bus degrades: a silent coordinator leaves
the limbs on their caches, a silent limb leaves the sim holding that leg's last command, and a
killed node started again with scripts/start_node rejoins at the next episode; and in any
timing, a dead recorder leaves the next episodes to run without it."""
import signal
import subprocess
import time

import numpy as np

from conftest import REPO, after_step_0, kill, policy_dir
from flycns_bringup.launcher import GraphConfig, _process_env, _ros_args, node_specs, run


def test_a_coordinator_killed_mid_episode_leaves_the_limbs_on_their_caches(tmp_path):
    cfg = GraphConfig(policy=policy_dir("full"), out=tmp_path, timing="realtime", commands="scripted", steps=400,
                      timeout=120)
    summary = run(cfg, on_start=lambda procs: after_step_0(procs, 2.0, kill("coordinator")))
    assert summary["ended"] == "completed" and summary["steps"] == 400
    assert [d["node"] for d in summary["degraded"]] == ["coordinator"]
    assert 0.0 <= summary["S"] <= 1.0
    stats = np.load(tmp_path / "bus_stats.npz")
    down = stats["packets"][:, 1]
    assert down[:50].sum() > 0 and down[-50:].sum() == 0  # its packets stopped; the limbs went on
    limb_log = (tmp_path / "logs" / "limb_0.log").read_text()
    assert "Traceback" not in limb_log


def test_a_killed_limb_started_again_rejoins_at_the_next_episode(tmp_path):
    cfg = GraphConfig(policy=policy_dir("full"), out=tmp_path, timing="realtime", commands="scripted",
                      episodes="0-1", steps=300, timeout=180)
    restarted: list[subprocess.Popen] = []

    def restart(procs):
        next(p for p in procs if p.name == "limb_1").popen.kill()
        time.sleep(1.0)
        name, _, params = next(spec for spec in node_specs(cfg) if spec[0] == "limb_1")
        log = open(tmp_path / "logs" / "limb_1_again.log", "wb")
        restarted.append(subprocess.Popen(["bash", str(REPO / "scripts" / "start_node"), "limb",
                                           *_ros_args(name, params)], stdout=log, stderr=subprocess.STDOUT,
                                          env=_process_env(cfg, name, params)))

    try:
        summary = run(cfg, on_start=lambda procs: after_step_0(procs, 2.0, restart))
        assert restarted and restarted[0].wait(timeout=30) == 0  # it followed the bus to its STOP
    finally:
        for p in restarted:
            p.kill()
    assert summary["ended"] == "completed" and summary["episodes"] == [0, 1]
    assert [d["node"] for d in summary["degraded"]] == ["limb_1"]
    stats = np.load(tmp_path / "bus_stats.npz")
    up_1 = (stats["sent_mask"][:, 0] >> 1) & 1
    first, second = up_1[stats["episode"] == 0], up_1[stats["episode"] == 1]
    assert first[-50:].sum() == 0  # silent after the kill
    # FULL sends every step: the restarted limb is back on the bus (a loaded machine misses a few deadlines)
    assert second.mean() > 0.5


def _stop(name: str, signum: int):
    return lambda procs: next(p for p in procs if p.name == name).popen.send_signal(signum)


# SIGTERM: the node exits and leaves the ROS graph at once, as one that fails does (disk full); a
# SIGKILLed one stays listed, its endpoints too, until its DDS lease runs out, then leaves alike.
def test_a_recorder_that_dies_in_the_first_episode_leaves_the_second_to_run_without_it(tmp_path):
    cfg = GraphConfig(policy=policy_dir("full"), out=tmp_path / "run", commands="scripted", episodes="0-1",
                      steps=400, record=tmp_path / "bag", timeout=120)
    summary = run(cfg, on_start=lambda procs: after_step_0(procs, 1.0, _stop("recorder", signal.SIGTERM)))
    assert summary["ended"] == "completed" and summary["episodes"] == [0, 1] and summary["steps"] == 800
    assert [d["node"] for d in summary["degraded"]] == ["recorder"]
    # gone from the ROS graph, it costs the second start no handshake timeout
    assert any("['recorder'] left the ROS graph: episode 1 runs without them" in e for e in summary["bus_events"])


def test_a_limb_that_dies_in_the_first_realtime_episode_leaves_the_second_to_run_without_it(tmp_path):
    cfg = GraphConfig(policy=policy_dir("full"), out=tmp_path, timing="realtime", commands="scripted",
                      episodes="0-1", steps=300, timeout=120)
    summary = run(cfg, on_start=lambda procs: after_step_0(procs, 2.0, _stop("limb_1", signal.SIGTERM)))
    assert summary["ended"] == "completed" and summary["episodes"] == [0, 1]
    assert [d["node"] for d in summary["degraded"]] == ["limb_1"]
    stats = np.load(tmp_path / "bus_stats.npz")
    up_1 = (stats["sent_mask"][:, 0] >> 1) & 1
    assert up_1[stats["episode"] == 1].sum() == 0  # the second episode ran without it
    assert (stats["episode"] == 1).sum() == 300
