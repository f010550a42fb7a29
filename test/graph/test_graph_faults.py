"""Failures the graph must survive or report: bad packets, a killed node, Ctrl-C, a bad policy."""
import json
import os
import signal
import subprocess
import sys
import threading
import time
from typing import Callable

import numpy as np
import pytest
import rclpy
from flycns_msgs.msg import BodyState, BusPacket, BusSlot, LimbCommand, LimbState, SlotAck
from rclpy.executors import SingleThreadedExecutor

from conftest import REPO, after_step_0, kill, policy_dir
from flycns_bridge import auth, codec, wire
from flycns_bridge.bus_spec import Direction
from flycns_bridge.topics import ASCEND_ACK_TOPIC, PACKET_TOPICS, SLOT_TOPIC, limb_topic
from flycns_bringup.launcher import GraphConfig, run
from flycns_bridge.policy import load_policy
from flycns_bridge.qos import qos_profile
from flycns_sim.evaluation import evaluate
from flycns_sim.policy_controller import PolicyController

STEPS = 300
INJECT_AT = {60: "nan", 120: "wrong_limb", 180: "high_metadata", 240: "stale"}
PACKETS = wire.codec(BusPacket)
FORGED_COMMAND, FORGED_STATE = limb_topic(1, "command"), limb_topic(3, "state")


class Injector:
    """A foreign node that publishes raw bytes onto bus topics as the run's steps go by:
    `plan(body)` gives the (topic, bytes) to send when the sim reports a step."""

    def __init__(self, plan: Callable[[BodyState], list[tuple[str, bytes]]]) -> None:
        rclpy.init()
        self.node = rclpy.create_node("flycns_test_injector")
        self.plan = plan
        reliable = qos_profile("reliable")
        self.pubs = {t: self.node.create_publisher(BusPacket, t, reliable) for t in PACKET_TOPICS}
        self.pubs[SLOT_TOPIC] = self.node.create_publisher(BusSlot, SLOT_TOPIC, reliable)
        self.pubs[ASCEND_ACK_TOPIC] = self.node.create_publisher(SlotAck, ASCEND_ACK_TOPIC, reliable)
        self.pubs[FORGED_COMMAND] = self.node.create_publisher(LimbCommand, FORGED_COMMAND, reliable)
        self.pubs[FORGED_STATE] = self.node.create_publisher(LimbState, FORGED_STATE, reliable)
        self.bus_id = 0  # what anyone on the domain reads off the bus's slots
        self.node.create_subscription(BusSlot, SLOT_TOPIC, lambda slot: setattr(self, "bus_id", slot.bus_id), reliable)
        self.node.create_subscription(BodyState, "/body/state", self.on_body, reliable)
        self.sent: list[str] = []  # topics, one entry per packet sent
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def on_body(self, body: BodyState) -> None:
        for topic, data in self.plan(body):
            self.pubs[topic].publish(data)
            self.sent.append(topic)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown()


def _packet(body: BodyState, step: int, limb: int, direction: Direction, payload=None):
    return codec.encode(PACKETS.new, np.ones(32) if payload is None else payload, episode=int(body.episode),
                        step=step, limb=limb, direction=direction)


def _signed(msg, key: bytes) -> bytes:
    """A packet's bytes as a node holding `key` sends them."""
    return auth.sign_packet(PACKETS, PACKETS.serialize(msg), key)


def _clean_reference(policy):
    return evaluate(PolicyController(load_policy(policy)), "scripted", num_resets=1, steps=STEPS, seed=0)


def _assert_unharmed(out, ref) -> None:
    """The receivers refused every injected packet: the actions are those of the clean in-process run."""
    trace = np.load(out / "sim_trace.npz")
    np.testing.assert_allclose(trace["episode_0/action"], ref.trajectory["action"][0], atol=1e-5, rtol=0)


def _reasons(summary) -> dict[str, int]:
    return {k: int(v) for k, v in (r.split("=") for r in summary["reject_reasons"])}


def test_bad_packets_are_rejected_counted_and_the_robot_keeps_walking(tmp_path, monkeypatch):
    """A node holding the run's key but sending bad packets (a bug, not a forger): each is refused
    by the receiver and by the bus's meter, for the same reason."""
    key = auth.new_key()
    monkeypatch.setenv(auth.KEY_ENV, key.hex())
    sent_kinds = []

    def bad(body: BodyState) -> list[tuple[str, bytes]]:
        kind = INJECT_AT.get(int(body.step))
        if kind is None or kind in sent_kinds:
            return []
        sent_kinds.append(kind)
        msg = _packet(body, int(body.step) - 5 if kind == "stale" else int(body.step), 2, Direction.DESCENDING)
        if kind == "nan":
            msg.payload[3] = np.nan
        elif kind == "wrong_limb":
            msg.limb = 1
        elif kind == "high_metadata":
            msg.metadata |= 0x30
        return [("/limb_2/descending", _signed(msg, key))]

    policy = policy_dir("flycns_b025")
    ref = _clean_reference(policy)
    injector = Injector(bad)
    try:
        summary = run(GraphConfig(policy=policy, out=tmp_path, commands="scripted", steps=STEPS, timeout=300))
    finally:
        injector.close()
    assert sorted(sent_kinds) == sorted(INJECT_AT.values())
    assert _reasons(summary) == {"non_finite_payload": 1, "limb_mismatch": 1, "metadata_high_bits": 1, "stale_step": 1}
    assert summary["rejected"] == 4
    _assert_unharmed(tmp_path, ref)
    assert summary["falls"] == int(ref.summary()["completion"] < 1)
    assert "descending packet refused" in (tmp_path / "logs" / "limb_2.log").read_text()


def _forger(body: BodyState) -> list[tuple[str, bytes]]:
    """What an outsider can send without the key: well-formed packets of the step just sensed
    on a descending and an ascending topic, with a payload of its choosing."""
    step, five = int(body.step), np.full(32, 5.0)
    return [("/limb_1/descending", PACKETS.serialize(_packet(body, step, 1, Direction.DESCENDING, five))),
            ("/limb_2/ascending", PACKETS.serialize(_packet(body, step, 2, Direction.ASCENDING, five)))]


@pytest.mark.parametrize("authenticate", [True, False])
def test_forged_packets_steer_nothing_when_packets_carry_a_mac(tmp_path, authenticate):
    policy = policy_dir("full")
    ref = _clean_reference(policy)
    injector = Injector(_forger)
    try:
        summary = run(GraphConfig(policy=policy, out=tmp_path, commands="scripted", steps=STEPS, timeout=300,
                                  authenticate=authenticate))
    finally:
        injector.close()
    assert len(injector.sent) >= STEPS  # two per step, from the first step the injector heard on
    if not authenticate:  # the comparison: without the MAC the forgeries are taken
        with pytest.raises(AssertionError):
            _assert_unharmed(tmp_path, ref)
        return
    _assert_unharmed(tmp_path, ref)
    assert _reasons(summary) == {"unauthenticated": len(injector.sent)}
    assert summary["bits_per_step"] == pytest.approx(8224)  # FULL's own traffic, nothing billed for the forger
    assert "publishers not of this graph" in (tmp_path / "logs" / "bus.log").read_text()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_a_killed_node_stops_the_whole_graph_with_its_name(tmp_path):
    with pytest.raises(RuntimeError, match="limb_1"):
        run(GraphConfig(policy=policy_dir("full"), out=tmp_path, steps=100000, timeout=120),
            on_start=lambda procs: after_step_0(procs, 1.0, kill("limb_1")))
    pids = json.loads((tmp_path / "pids.json").read_text())
    assert not [name for name, pid in pids.items() if _alive(pid)]
    # Lockstep waits for every report, so the run ends, but it says what it completed and why.
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["ended"].startswith("node limb_1 died")
    assert summary["partial_episodes"] == [0] and summary["steps"] > 0


def test_a_node_that_crashes_in_native_code_leaves_its_python_stack_in_the_report(tmp_path):
    def segfault(procs):
        next(p for p in procs if p.name == "limb_2").popen.send_signal(signal.SIGSEGV)

    with pytest.raises(RuntimeError, match="(?s)limb_2 died.*Segmentation fault.*node_common.py"):
        run(GraphConfig(policy=policy_dir("full"), out=tmp_path, steps=100000, timeout=120),
            on_start=lambda procs: after_step_0(procs, 1.0, segfault))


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


def _control_forger(injector_ref: list) -> Callable[[BodyState], list[tuple[str, bytes]]]:
    """An outsider who read the bus_id: at every step an ack that limb 2 sent nothing (the
    coordinator would go on without its packet), a full-stroke command for limb 1 and a state
    for limb 3 with its joints bent, and from step 150 on a STOP slot at every step (not one alone:
    on a quiet machine the lockstep graph reaches step 150 within a second, and a single forgery
    could go out before the injector had matched the slot topic or read the bus_id)."""
    slots, acks = wire.codec(BusSlot), wire.codec(SlotAck)
    commands, states = wire.codec(LimbCommand), wire.codec(LimbState)

    def plan(body: BodyState) -> list[tuple[str, bytes]]:
        bus_id, episode, step = injector_ref[0].bus_id, int(body.episode), int(body.step)
        ack = acks.new()
        ack.bus_id, ack.role, ack.limb, ack.episode, ack.step = bus_id, SlotAck.ROLE_LIMB, 2, episode, step
        ack.phase = BusSlot.PHASE_ASCEND
        command = commands.new()
        command.episode, command.step, command.limb, command.action = episode, step, 1, np.ones(3, np.float32)
        state = states.new()
        state.episode, state.step, state.limb, state.joint_pos = episode, step, 3, np.full(3, 0.5, np.float32)
        out = [(ASCEND_ACK_TOPIC, acks.serialize(ack)), (FORGED_COMMAND, commands.serialize(command)),
               (FORGED_STATE, states.serialize(state))]
        if step >= 150:
            stop = slots.new()
            stop.bus_id, stop.episode, stop.step, stop.phase = bus_id, episode, step, BusSlot.PHASE_STOP
            out.append((SLOT_TOPIC, slots.serialize(stop)))
        return out

    return plan


@pytest.mark.parametrize("authenticate", [True, False])
def test_forged_slots_acks_states_and_commands_are_refused_when_they_carry_no_valid_mac(tmp_path, authenticate):
    policy = policy_dir("full")
    ref = _clean_reference(policy)
    holder: list = []
    injector = Injector(_control_forger(holder))
    holder.append(injector)
    try:
        if not authenticate:  # the comparison: without MACs the forgeries steer or stop the run
            try:
                summary = run(GraphConfig(policy=policy, out=tmp_path, commands="scripted", steps=STEPS,
                                          timeout=120, authenticate=False))
            except RuntimeError:
                return  # the forged STOP ended the run for the nodes that took it; the rest timed out
            # every node took the STOP (a clean, early end), or the forged commands moved the legs
            actions = np.load(tmp_path / "sim_trace.npz")["episode_0/action"]
            assert summary["steps"] < STEPS or not np.allclose(actions, ref.trajectory["action"][0], atol=1e-5)
            return
        summary = run(GraphConfig(policy=policy, out=tmp_path, commands="scripted", steps=STEPS, timeout=300))
    finally:
        injector.close()
    assert summary["steps"] == STEPS and injector.bus_id != 0
    _assert_unharmed(tmp_path, ref)
    logs = tmp_path / "logs"
    assert "unauthenticated message on /bus/ack_ascend" in (logs / "coordinator.log").read_text()
    assert f"unauthenticated message on {FORGED_COMMAND}" in (logs / "sim.log").read_text()
    assert f"unauthenticated message on {FORGED_STATE}" in (logs / "limb_3.log").read_text()


FUZZ_STEPS = 1000


def _fuzz_plan(key: bytes):
    """Eleven bad packets per step, each on another of the eight packet topics, every kind of
    refusal: malformed bytes, forgeries without the key, and keyed packets that break one rule."""
    kinds: dict[str, int] = {}

    def keyed(body, at, limb, direction, **fields) -> bytes:
        msg = _packet(body, at, limb, direction)
        for name, value in fields.items():
            setattr(msg, name, value)
        msg.metadata = fields.get("metadata", int(msg.step) % 16)
        if fields.get("nan"):
            msg.payload[5] = np.nan
        return _signed(msg, key)

    def framed(body, step, limb, direction, frame_id: str) -> bytes:
        msg = _packet(body, step, limb, direction)
        msg.header.frame_id = frame_id
        return _signed(msg, key)

    def wrong_mac(body, step, limb, direction) -> bytes:
        raw = bytearray(_signed(_packet(body, step, limb, direction), key))
        raw[-1] ^= 0xFF
        return bytes(raw)

    builders = [  # (reason, frame of (body, step, limb, direction))
        ("malformed", lambda *a: framed(*a, "")[:-4]),
        ("malformed", lambda *a: framed(*a, "") + b"\0\0\0\0"),
        ("malformed", lambda *a: framed(*a, "")[:20]),
        ("malformed", lambda *a: framed(*a, "x" * 1000)),
        ("unauthenticated", lambda b, s, lb, d: PACKETS.serialize(_packet(b, s, lb, d))),
        ("unauthenticated", wrong_mac),
        ("non_finite_payload", lambda *a: keyed(*a, nan=True)),
        ("metadata_high_bits", lambda b, s, lb, d: keyed(b, s, lb, d, metadata=(s % 16) | 0x40)),
        ("future_step", lambda b, s, lb, d: keyed(b, s, lb, d, step=s + 500)),  # stays future if the injector lags
        ("wrong_episode", lambda b, s, lb, d: keyed(b, s, lb, d, episode=int(b.episode) + 1)),
        ("stale_step", lambda b, s, lb, d: keyed(b, s, lb, d, step=s - 5)),
    ]

    def plan(body: BodyState) -> list[tuple[str, bytes]]:
        step = int(body.step)
        if step < 5 or step >= FUZZ_STEPS - 20:  # let the last ones land before the bus closes the run
            return []
        out = []
        for j, (reason, build) in enumerate(builders):
            topic = PACKET_TOPICS[(step + j) % len(PACKET_TOPICS)]
            limb, direction = int(topic[6]), Direction.DESCENDING if topic.endswith("descending") else Direction.ASCENDING
            out.append((topic, build(body, step, limb, direction)))
            kinds[reason] = kinds.get(reason, 0) + 1
        return out

    return plan, kinds


def test_ten_thousand_malformed_and_forged_packets_are_each_counted_and_harm_nothing(tmp_path, monkeypatch):
    key = auth.new_key()
    monkeypatch.setenv(auth.KEY_ENV, key.hex())
    policy = policy_dir("full")
    ref = evaluate(PolicyController(load_policy(policy)), "scripted", num_resets=1, steps=FUZZ_STEPS, seed=0)
    plan, kinds = _fuzz_plan(key)
    injector = Injector(plan)
    try:
        summary = run(GraphConfig(policy=policy, out=tmp_path, commands="scripted", steps=FUZZ_STEPS, timeout=600))
    finally:
        injector.close()
    assert len(injector.sent) >= 10_000
    assert _reasons(summary) == kinds  # every one reached the bus and was refused for its reason
    assert summary["bits_per_step"] == pytest.approx(8224)  # and none was billed as traffic
    trace = np.load(tmp_path / "sim_trace.npz")
    np.testing.assert_allclose(trace["episode_0/action"], ref.trajectory["action"][0], atol=1e-5, rtol=0)
