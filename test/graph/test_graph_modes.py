"""Realtime timing, the /cmd_vel command source, a recorder killed mid-run or joining late, SCHED_FIFO nodes."""
import os
import pathlib
import signal
import subprocess
import threading
import time

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import Twist
from rclpy.executors import SingleThreadedExecutor

from conftest import after_step_0, policy_dir
from flycns_bridge import auth
from flycns_bridge.audit import audit
from flycns_bridge.audit import main as audit_main
from flycns_bridge.bag import read_messages, repair
from flycns_bridge.bus_spec import NUM_LIMBS
from flycns_bringup.launcher import GraphConfig, check_rt_priority, run
from flycns_bringup.plot_run import plot_run


@pytest.mark.parametrize("name", ["full", "flycns_b025"])
def test_realtime_runs_at_50_hz_and_reports_latency_and_misses(tmp_path, name):
    s = run(GraphConfig(policy=policy_dir(name), out=tmp_path, timing="realtime", steps=250, commands="scripted",
                        timeout=120))
    assert s["steps"] == 250
    assert 45 < s["steps_per_s"] < 55
    assert 0 < s["latency_ms_p50"] <= s["latency_ms_p99"] <= s["latency_ms_max"] < 100
    assert s["missed_deadline"] >= 0 and s["missed_commands"] >= 0
    assert s["falls"] == 0
    assert s["missed_commands"] < 0.1 * NUM_LIMBS * 250  # the loop closes in time nearly always
    if name == "flycns_b025":  # gated: its acks and deadline slots carry the step, at about its budget
        assert 0.1 < s["bits_fraction_of_full"] < 0.4
    cpu = s["cpu_ms_per_step"]  # sampled from /proc while the graph ran
    assert set(cpu) == {"sim", "bus", "coordinator", "limb_0", "limb_1", "limb_2", "limb_3", "total"}
    assert all(0 < v < 20 for k, v in cpu.items() if k != "total")  # 20 ms = one whole 50 Hz period
    png = plot_run(tmp_path)
    assert png.stat().st_size > 10_000


class TwistSender:
    def __init__(self, twist: Twist) -> None:
        rclpy.init()
        self.node = rclpy.create_node("flycns_test_teleop")
        pub = self.node.create_publisher(Twist, "/cmd_vel", 10)
        self.node.create_timer(0.02, lambda: pub.publish(twist))
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        threading.Thread(target=self.executor.spin, daemon=True).start()

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown()


def test_cmd_vel_drives_the_command_clamped_to_the_trained_range(tmp_path):
    twist = Twist()
    twist.linear.x, twist.linear.y, twist.angular.z = 3.0, -0.2, 0.5
    sender = TwistSender(twist)
    try:
        run(GraphConfig(policy=policy_dir("full"), out=tmp_path, commands="cmd_vel", steps=300, timeout=120))
    finally:
        sender.close()
    commands = np.load(tmp_path / "sim_trace.npz")["episode_0/command"]
    np.testing.assert_allclose(commands[-1], [1.5, -0.2, 0.5])  # vx clamped to +-1.5
    assert "outside the trained range" in (tmp_path / "logs" / "sim.log").read_text()


def test_a_killed_recorder_leaves_a_bag_that_audits_as_truncated_and_repairs(tmp_path):
    """SIGKILL the recorder mid-run: the bag reads and audits (exit 0) as a truncated recording,
    only rosbags refuses it; repaired, rosbags and mcap read every message and it still audits."""
    bag = tmp_path / "bag"

    def kill_recorder(procs):
        def later():
            # Kill it once a few 64 KiB chunks are on disk, however long the graph took to start.
            deadline = time.monotonic() + 90
            while time.monotonic() < deadline and sum(f.stat().st_size for f in bag.glob("*.mcap")) < 4 * 64 * 1024:
                time.sleep(0.1)
            next(p for p in procs if p.name == "recorder").popen.send_signal(signal.SIGKILL)
        threading.Thread(target=later, daemon=True).start()

    # A passive recorder's death never stops control: the run goes on to its end.
    summary = run(GraphConfig(policy=policy_dir("full"), out=tmp_path / "run", steps=3000, record=bag, timeout=120),
                  on_start=kill_recorder)
    assert summary["ended"] == "completed" and summary["steps"] == 3000
    assert [d["node"] for d in summary["degraded"]] == ["recorder"]
    torn = read_messages(bag)
    assert torn.truncated is not None and len(torn.messages) > 100
    with pytest.raises(Exception, match="magic"):
        _read_with_rosbags(bag)
    assert audit_main([str(bag)]) == 0
    before = audit(bag)
    assert before["truncated"] and before["packets"] > 0 and before["steps"] > 10

    fixed = repair(bag)
    assert fixed["repaired"] and fixed["messages"] == len(torn.messages)
    assert (bag / fixed["kept_original"]).stat().st_size == fixed["original_bytes"]
    in_file_order = [(m.topic, m.data) for m in torn.messages]
    assert _read_with_mcap(bag) == in_file_order
    assert sorted(_read_with_rosbags(bag)) == sorted(in_file_order)  # rosbags yields them by log time
    assert audit_main([str(bag)]) == 0
    after = audit(bag)
    assert after["truncated"].startswith(f"{bag.name}_0.mcap: repaired")
    assert {k: after[k] for k in ("steps", "packets", "truncated_steps", "mismatches")} == \
        {k: before[k] for k in ("steps", "packets", "truncated_steps", "mismatches")}


def test_a_recorder_that_cannot_start_ends_the_run_with_the_end_of_its_log(tmp_path):
    """A recorder that dies before the first step (here: no bag folder given) would leave the
    first episode waiting for it until --timeout: the run ends at once, quoting its log."""
    cfg = GraphConfig(policy=policy_dir("full"), out=tmp_path / "run", steps=100, record=tmp_path / "bag",
                      extra_params={"recorder": {"bag": ""}}, timeout=120)
    started = time.monotonic()
    with pytest.raises(RuntimeError, match=r"(?s)node recorder died \(exit 2\).*parameter 'bag'"):
        run(cfg)
    assert time.monotonic() - started < 60


def _read_with_rosbags(bag: pathlib.Path) -> list[tuple[str, bytes]]:
    from rosbags.rosbag2 import Reader

    with Reader(bag) as reader:
        messages = [(c.topic, bytes(raw)) for c, _, raw in reader.messages()]
        assert len(messages) == reader.message_count
    return messages


def _read_with_mcap(bag: pathlib.Path) -> list[tuple[str, bytes]]:
    from mcap.reader import make_reader

    with open(next(bag.glob("*.mcap")), "rb") as f:
        return [(c.topic, m.data) for _, c, m in make_reader(f).iter_messages(log_time_order=False)]


def test_scripts_record_joins_a_running_graph_and_its_bag_audits_as_begun_late(tmp_path, monkeypatch):
    """scripts/record started after the episode began (it hears no EPISODE_START) follows the
    graph's bus, exits on its STOP with a complete bag, and, given the run's key file as the
    graph was, acts on genuine slots and audits (exit 0): what the late start cut from its first
    steps counts as truncated, rejections compare over the span it holds, MACs are checked."""
    bag, recorder = tmp_path / "bag", []
    script = pathlib.Path(__file__).resolve().parents[2] / "scripts" / "record"
    key_file = tmp_path / "bus.key"
    key_file.write_text(auth.new_key().hex())
    monkeypatch.setenv(auth.KEY_FILE_ENV, str(key_file))  # the graph's key: the launcher takes it
    monkeypatch.delenv(auth.KEY_ENV, raising=False)
    env = {k: v for k, v in os.environ.items() if k != auth.KEY_FILE_ENV}  # the recorder's only by --key-file

    def start_recorder(procs):
        recorder.append(subprocess.Popen(["bash", str(script), str(bag), "--key-file", str(key_file)], env=env,
                                         stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT))

    try:
        run(GraphConfig(policy=policy_dir("full"), out=tmp_path / "run", steps=3000, timeout=120),
            on_start=lambda procs: after_step_0(procs, 1.0, start_recorder))
        assert recorder and recorder[0].wait(timeout=30) == 0  # it stopped by itself, without a signal
    finally:
        for p in recorder:
            p.kill()  # never leave a recorder behind on the test domain
    contents = read_messages(bag)
    assert contents.truncated is None
    topics = {m.topic for m in contents.messages}
    assert {"/limb_2/ascending", "/limb_2/descending", "/bus/slot"} <= topics
    assert audit_main([str(bag), "--key-file", str(key_file)]) == 0
    report = audit(bag, auth.parse_key(key_file.read_text(), str(key_file)))
    assert report["mac_checked"] and report["matches_bus_stats"], report["mismatches"]
    assert report["began_after_start_of_episodes"] == [0] and not report["ended_before_stop"]
    assert report["truncated_at_end"] == 0 and report["whole_steps"] > 100
    assert report["forged_slots"] == 0 and report["forged_stats"] == 0 and report["rejected"] == 0  # the bus signs its stats


def test_rt_priority_puts_every_node_under_sched_fifo_or_refuses_before_starting(tmp_path):
    with pytest.raises(ValueError, match="outside"):
        check_rt_priority(500)
    try:
        check_rt_priority(10)
    except ValueError as exc:  # an unprivileged machine: the refusal must say why
        assert "permission" in str(exc)
        return
    policies = {}
    s = run(GraphConfig(policy=policy_dir("full"), out=tmp_path, steps=100, rt_priority=10),
            on_start=lambda procs: policies.update({p.name: os.sched_getscheduler(p.popen.pid) for p in procs}))
    assert s["steps"] == 100 and s["falls"] == 0
    assert len(policies) == 7 and set(policies.values()) == {os.SCHED_FIFO}
    assert os.sched_getscheduler(0) != os.SCHED_FIFO  # the launcher itself is left as it was
