"""Failures the graph must survive or report: bad packets, a killed node, Ctrl-C, a bad policy."""
import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import rclpy
from flycns_msgs.msg import BodyState, BusPacket
from rclpy.executors import SingleThreadedExecutor

from conftest import REPO, policy_dir
from flycns_bridge import codec
from flycns_bridge.bus_spec import Direction
from flycns_bringup.launcher import GraphConfig, run
from flycns_bridge.policy import load_policy
from flycns_bridge.qos import qos_profile
from flycns_sim.evaluation import evaluate
from flycns_sim.policy_controller import PolicyController

STEPS = 300
INJECT_AT = {60: "nan", 120: "wrong_limb", 180: "high_metadata", 240: "stale"}


class Injector:
    """A foreign publisher on /limb_2/descending that sends one bad packet at chosen steps."""

    def __init__(self) -> None:
        rclpy.init()
        self.node = rclpy.create_node("flycns_test_injector")
        self.pub = self.node.create_publisher(BusPacket, "/limb_2/descending", qos_profile("reliable"))
        self.node.create_subscription(BodyState, "/body/state", self.on_body, qos_profile("reliable"))
        self.sent: list[str] = []
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def on_body(self, body: BodyState) -> None:
        kind = INJECT_AT.get(int(body.step))
        if kind is None or kind in self.sent:
            return
        step = int(body.step) - 5 if kind == "stale" else int(body.step)
        msg = codec.encode(BusPacket, np.ones(32), episode=int(body.episode), step=step, limb=2,
                           direction=Direction.DESCENDING)
        if kind == "nan":
            msg.payload[3] = np.nan
        elif kind == "wrong_limb":
            msg.limb = 1
        elif kind == "high_metadata":
            msg.metadata |= 0x30
        self.pub.publish(msg)
        self.sent.append(kind)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown()


def test_bad_packets_are_rejected_counted_and_the_robot_keeps_walking(tmp_path):
    policy = policy_dir("flycns_b025")
    ref = evaluate(PolicyController(load_policy(policy)), "scripted", num_resets=1, steps=STEPS, seed=0)
    injector = Injector()
    try:
        summary = run(GraphConfig(policy=policy, out=tmp_path, commands="scripted", steps=STEPS, timeout=300))
    finally:
        injector.close()
    assert sorted(injector.sent) == sorted(INJECT_AT.values())
    reasons = dict(r.split("=") for r in summary["reject_reasons"])
    assert {k: int(v) for k, v in reasons.items()} == {
        "non_finite_payload": 1, "limb_mismatch": 1, "metadata_high_bits": 1, "stale_step": 1}
    assert summary["rejected"] == 4
    # The limb refused them too: its actions are exactly those of the clean in-process run.
    trace = np.load(tmp_path / "sim_trace.npz")
    np.testing.assert_allclose(trace["episode_0/action"], ref.trajectory["action"][0], atol=1e-5, rtol=0)
    assert summary["falls"] == int(ref.summary()["completion"] < 1)
    limb_log = (tmp_path / "logs" / "limb_2.log").read_text()
    assert "descending packet refused" in limb_log


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_a_killed_node_stops_the_whole_graph_with_its_name(tmp_path):
    def kill_limb(procs):
        def later():
            time.sleep(4.0)
            next(p for p in procs if p.name == "limb_1").popen.kill()
        threading.Thread(target=later, daemon=True).start()

    with pytest.raises(RuntimeError, match="limb_1"):
        run(GraphConfig(policy=policy_dir("full"), out=tmp_path, steps=100000, timeout=120), on_start=kill_limb)
    pids = json.loads((tmp_path / "pids.json").read_text())
    assert not [name for name, pid in pids.items() if _alive(pid)]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_or_sigterm_stops_every_process(tmp_path, sig):
    env = dict(os.environ)
    launcher = subprocess.Popen([sys.executable, "-m", "flycns_bringup.launcher", "--policy", str(policy_dir("full")),
                                 "--steps", "100000", "--out", str(tmp_path)], env=env, cwd=REPO,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (tmp_path / "pids.json").exists():
        time.sleep(0.1)
    time.sleep(3.0)
    launcher.send_signal(sig)
    _, err = launcher.communicate(timeout=30)
    assert launcher.returncode == 130, err.decode()
    assert b"every node was stopped" in err
    pids = json.loads((tmp_path / "pids.json").read_text())
    assert not [name for name, pid in pids.items() if _alive(pid)]


def _children(pid: int) -> list[int]:
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout
    return [int(p) for p in out.split()]


def test_sigterm_to_a_benchmark_stops_its_graph_too():
    bench = subprocess.Popen([sys.executable, str(REPO / "scripts" / "bench_graph"), "--policy", str(policy_dir("full")),
                              "--lockstep-steps", "100000", "--realtime-s", "0"], env=dict(os.environ), cwd=REPO,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and len(_children(bench.pid)) < 7:  # sim, bus, 4 limbs, coordinator
        time.sleep(0.1)
    nodes = _children(bench.pid)
    assert len(nodes) == 7
    time.sleep(3.0)
    bench.send_signal(signal.SIGTERM)
    bench.wait(timeout=30)
    assert not [pid for pid in nodes if _alive(pid)]


def test_a_second_graph_on_the_same_domain_is_refused(tmp_path):
    first = threading.Thread(target=lambda: pytest.raises(RuntimeError, run, GraphConfig(
        policy=policy_dir("full"), out=tmp_path / "first", steps=100000, timeout=25)), daemon=True)
    first.start()
    time.sleep(8.0)
    with pytest.raises(RuntimeError, match="(?s)exit 3.*another bus"):
        run(GraphConfig(policy=policy_dir("full"), out=tmp_path / "second", steps=10, timeout=60))
    first.join()


def test_a_corrupt_policy_is_refused_with_the_reason(tmp_path):
    bad = tmp_path / "policy"
    bad.mkdir()
    source = policy_dir("full")
    (bad / "manifest.json").write_text((source / "manifest.json").read_text())
    (bad / "limb.pt").write_bytes((source / "limb.pt").read_bytes()[:1000])  # truncated
    (bad / "coordinator.pt").write_bytes((source / "coordinator.pt").read_bytes())
    with pytest.raises(RuntimeError, match=r"(?s)limb_\d died.*not a loadable TorchScript artifact"):
        run(GraphConfig(policy=bad, out=tmp_path / "run", steps=10, timeout=60))
