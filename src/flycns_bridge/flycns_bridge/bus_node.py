"""Bus node: the ROS side of the FlyCNS bus schedule (flycns_bridge.schedule, which explains the
lockstep and realtime timing), its meter and its statistics.

It publishes the slots, hears the nodes' acks, watches the eight packet topics as raw CDR
(admitted by flycns_bridge.admission, counted by flycns_bridge.metering), publishes /bus/stats
once per closed step while anyone listens (every step also goes to the `stats_path` file), and
keeps watch over foreign publishers and floods (flycns_bridge.watch). It runs the realtime ticks.
"""
from __future__ import annotations

import os
import threading
import time

from flycns_msgs.msg import BusPacket, SlotAck
from rclpy.node import Node

from . import schedule, topics, wire
from .bus_spec import FULL_BITS_PER_STEP, NUM_LIMBS, Direction, Phase
from .metering import StepStats, stats_fields, write_history
from .node_common import Wiring, param, spin
from .schedule import ACT_OFFSET, DESCEND_OFFSET, RATE_HZ, BusSchedule, parse_episodes, realtime_timing
from .watch import WATCH_PERIOD_S, BusWatch

_ROLE_NAMES = {SlotAck.ROLE_SIM: "sim", SlotAck.ROLE_COORDINATOR: "coordinator",
               SlotAck.ROLE_CENTRAL: "central", SlotAck.ROLE_RECORDER: "recorder"}
HANDSHAKE_REPEAT_S = 1.0  # EPISODE_START goes out again this often until every node has answered


class BusNode(Node):
    def __init__(self) -> None:
        super().__init__("bus")
        self.realtime = param(self, "timing", "lockstep", "lockstep | realtime") == "realtime"
        architecture = param(self, "architecture", "modular", "modular | central")
        episodes = parse_episodes(param(self, "episodes", "0", "episode ids to run, e.g. 0-7"))
        self.steps = int(param(self, "steps", 1000, "control steps per episode (realtime ticks)"))
        self.budget = float(param(self, "budget_fraction", 0.0, "nominal budget as a fraction of 8224 (stats only)"))
        self.period, self.descend_at, self.act_at = realtime_timing(
            param(self, "rate_hz", RATE_HZ, "realtime control rate"),
            param(self, "descend_offset", DESCEND_OFFSET, "realtime: ascending slot closes at this fraction"),
            param(self, "act_offset", ACT_OFFSET, "realtime: descending slot closes at this fraction"))
        self.timeout = float(param(self, "step_timeout", 10.0, "lockstep: seconds without progress before giving up"))
        self.handshake_timeout = float(param(self, "handshake_timeout", 10.0,
                                             "seconds an episode waits for its nodes to answer; then realtime "
                                             "runs it without them (from the second episode), lockstep gives up"))
        self.stats_path = param(self, "stats_path", "", "npz file of per-step bus statistics")
        wiring = self.wiring = Wiring(self, "bus", architecture)  # also checks both names
        self.modular = architecture == "modular"
        self.pub_slot = {t: wiring.publisher(t) for t in topics.SLOT_TOPICS}
        self.pub_stats = wiring.publisher(topics.STATS_TOPIC)
        for topic in topics.ACK_TOPICS:
            wiring.subscribe(topic, self.on_ack)
        for d in Direction:
            for i in range(NUM_LIMBS):
                wiring.subscribe(topics.packet_topic(d, i), lambda raw, d=d, i=i: self.on_packet(d, i, raw), raw=True)
        # Names this run of the bus in its slots; nodes echo it, so acks of another graph's nodes
        # on the same domain are not taken for this graph's.
        self.bus_id = int.from_bytes(os.urandom(4), "little") or 1
        expected = set(topics.graph_nodes(architecture)) | ({"recorder"} if wiring.recorder != "none" else set())
        self.key = self.wiring.key
        self.schedule = BusSchedule(episodes, expected, modular=self.modular, realtime=self.realtime,
                                    period=self.period, packet_codec=wire.codec(BusPacket), key=self.key)
        self.watchdog = BusWatch(architecture)
        self.create_timer(WATCH_PERIOD_S, self.on_watch)
        self.lock = threading.RLock()
        self.changed = threading.Condition(self.lock)
        self.finished = self.stopping = False
        self.exit_code = 0
        self.create_timer(0.02, self.on_timer)
        self.get_logger().info(f"bus: {'realtime' if self.realtime else 'lockstep'}, {architecture}, "
                               f"episodes {episodes}, waiting for {sorted(expected)}")

    # -- carrying out the schedule ---------------------------------------------------------------
    def _do(self, actions: list) -> None:
        for action in actions:
            if isinstance(action, schedule.PublishSlot):
                self._slot(action.phase, action.step, action.mask)
                if action.phase == Phase.SENSE and action.step == 0:
                    self.get_logger().info(f"episode {self.schedule.episode}: step 0 begins")
            elif isinstance(action, schedule.PublishStats):
                self._publish_stats(action.stats)
            elif isinstance(action, schedule.WakeTicks):
                self.changed.notify_all()
            elif isinstance(action, schedule.StartTicks):
                threading.Thread(target=self._realtime_loop, daemon=True).start()
            elif isinstance(action, schedule.Note):
                self.get_logger().warning(action.text)
                self.watchdog.events.append(action.text)
            elif isinstance(action, schedule.StopRun):
                if action.error:
                    self.get_logger().error(f"{action.error}; stopping the run")
                    self.exit_code = 1
                self._stop()

    def _slot(self, phase: Phase, step: int, mask: int = 0) -> None:
        """Publish a slot, with its deadline if the realtime schedule set one (it bounds the receivers' wait)."""
        pub = self.pub_slot[topics.slot_topic(phase)]
        slot = pub.new(bus_id=self.bus_id, episode=self.schedule.episode, step=step, phase=int(phase), sent_mask=mask)
        deadline = self.schedule.deadline(step, phase)
        if deadline is not None:
            slot.deadline.sec, slot.deadline.nanosec = divmod(deadline, 1_000_000_000)
        pub.publish(slot)
        self.schedule.progressed(time.monotonic())

    def on_timer(self) -> None:
        if self.stopping:
            return
        s = self.schedule
        # A bus that finds another one before its own nodes have answered gives way (two that
        # start together both do). Discovery is not ordered: this bus may hear another graph's
        # nodes before that graph's bus, so it keeps looking until its own nodes have answered,
        # which takes them longer than discovery.
        if s.handshaking and s.episode_index == 0 and self._other_buses():
            domain = os.environ.get("ROS_DOMAIN_ID", "0")
            self.get_logger().error(f"another bus publishes {topics.SLOT_TOPIC} on ROS_DOMAIN_ID={domain}: two "
                                    "graphs on one domain would mix their traffic; use another ROS_DOMAIN_ID")
            self.exit_code = 3
            self.finished = True
            return
        now = time.monotonic()
        with self.lock:
            if s.episode is None:
                # Discovery: start once every node listens to its slots and this bus hears every
                # writer it meters or counts on (a slot published before that is lost).
                if self.wiring.ready():
                    self._do(s.start_episode(now))
                return
            if not s.handshaking:
                self._do(s.try_close(now))
            elif now - s.last_progress > HANDSHAKE_REPEAT_S:
                self._slot(Phase.EPISODE_START, 0)  # a node that joined late hears it again
                self.get_logger().info(f"episode {s.episode}: waiting for {s.missing()} to answer",
                                       throttle_duration_sec=self.timeout)
            # who has left the ROS graph matters only while an episode's start is unanswered
            gone = self.wiring.gone() if s.handshaking and s.episode_index > 0 else frozenset()
            self._do(s.watchdog(now, self.handshake_timeout, self.timeout, gone))

    def _other_buses(self) -> bool:
        """Another graph's bus on this domain: a second publisher of /bus/slot from a node named as
        this one (any other writer there is a stranger, which the watch reports)."""
        me = self.get_name()
        return sum(p.node_name == me for p in self.get_publishers_info_by_topic(topics.SLOT_TOPIC)) > 1

    def on_ack(self, ack: SlotAck) -> None:
        if ack.episode != self.schedule.episode or ack.bus_id != self.bus_id:
            return
        name = _ROLE_NAMES.get(ack.role, f"limb_{ack.limb}")
        with self.lock:
            self._do(self.schedule.on_ack(name, step=int(ack.step), phase=int(ack.phase), sent_mask=int(ack.sent_mask),
                                          refused_mask=int(ack.refused_mask), episode_over=bool(ack.episode_over),
                                          limb=int(ack.limb), now=time.monotonic()))

    def on_packet(self, direction: Direction, limb: int, raw: bytes) -> None:
        with self.lock:
            rejection, actions = self.schedule.on_packet(raw, direction, limb, time.monotonic())
            if rejection is not None:
                topic = topics.packet_topic(direction, limb)
                self.watchdog.refused(topic)
                self.wiring.log.warn(topic, f"bus refused a packet on {topic}: {rejection}")
            self._do(actions)

    def on_watch(self) -> None:
        """Who publishes on the bus topics, and whether refused traffic has become a flood."""
        publishers = {t: [(p.node_name, bytes(p.endpoint_gid).hex()[:16]) for p in self.get_publishers_info_by_topic(t)]
                      for t in BusWatch.WATCHED}
        for line in self.watchdog.review(publishers, time.monotonic()):
            self.get_logger().warning(line)

    # -- realtime ticks --------------------------------------------------------------------------
    def _realtime_loop(self) -> None:
        # Tick k opens step k (the sim steps with the newest commands of step k-1); the last tick
        # only applies the final step's commands. Each slot goes out at its deadline (schedule.py).
        s = self.schedule
        t0 = time.perf_counter()
        for step in range(self.steps + 1):
            if self.finished or s.episode is None:
                return
            base = t0 + step * self.period
            if step > 0:
                delay = base - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
                with self.lock:
                    self._slot(Phase.SENSE, step)
            if not self.modular or step >= self.steps:
                continue
            up_deadline = base + self.descend_at * self.period
            down_deadline = base + self.act_at * self.period
            due: list[tuple[float, Phase, int]] = []  # (perf_counter s, phase, mask) of deferred slots
            with self.lock:
                to_wall = self.get_clock().now().nanoseconds - time.perf_counter() * 1e9
                s.set_deadlines(step, int(to_wall + up_deadline * 1e9), int(to_wall + down_deadline * 1e9))
                self._wait(lambda: s.ascending_complete(step), up_deadline, due, step)
                self._close_slot(Phase.DESCEND, step, s.close_ascending(step), up_deadline, due)
                self._wait(lambda: s.descending_reported(step), down_deadline, due, step)
                self._close_slot(Phase.ACT, step, s.close_descending(step), down_deadline, due)
                self._wait(lambda: not due, max([t for t, _, _ in due], default=0.0), due, step)

    def _close_slot(self, phase: Phase, step: int, mask: int, deadline: float, due: list) -> None:
        if time.perf_counter() < deadline:
            due.append((deadline, phase, mask))
        else:
            self._slot(phase, step, mask)

    def _wait(self, done, deadline: float, due: list, step: int) -> None:
        """Wait (holding the lock) until `done()` or `deadline`, publishing deferred slots as they fall due."""
        while True:
            now = time.perf_counter()
            for item in [d for d in due if d[0] <= now]:
                due.remove(item)
                self._slot(item[1], step, item[2])
            if done() or now >= deadline:
                return
            self.changed.wait(timeout=min([deadline] + [t for t, _, _ in due]) - now)

    # -- statistics ------------------------------------------------------------------------------
    def _publish_stats(self, s: StepStats) -> None:
        if not self.pub_stats.get_subscription_count():
            return  # nobody listens: skip building the message (the history file has every step)
        fields = stats_fields(s, self.schedule.meter.totals, self.budget * FULL_BITS_PER_STEP,
                              authenticated=self.key is not None, foreign_publishers=self.watchdog.foreign_count)
        self.pub_stats.publish(self.pub_stats.new(**fields))

    def _stop(self) -> None:
        if self.finished or self.stopping:
            return
        self.stopping = True
        s = self.schedule
        if s.episode is None:
            s.episode = 0
        self._slot(Phase.STOP, max(s.step, 0))
        self._write_history()
        t = s.meter.totals
        self.get_logger().info(f"bus done: {t.steps} steps, {t.mean_bits_per_step:.0f} bits/step "
                               f"(up {t.bits[0] / max(t.steps, 1):.0f}, down {t.bits[1] / max(t.steps, 1):.0f}), "
                               f"{t.rejected} rejected, {t.refused_over_budget} refused, "
                               f"{t.missed_deadline} late; reasons {dict(s.meter.reasons)}")
        # Give the STOP slot time to reach everyone before this process exits.
        self.create_timer(0.3, self._exit)

    def _exit(self) -> None:
        self.finished = True

    def _write_history(self) -> None:
        s = self.schedule
        if self.stats_path:
            write_history(self.stats_path, s.history, s.meter.reasons, s.close_times, self.watchdog.events)

    def close(self) -> None:
        """Stopped from outside (SIGINT): the steps closed so far still go to the statistics file."""
        if not self.finished:
            self._write_history()


def main(args: list[str] | None = None) -> int:
    return spin(BusNode, args, "bus")


if __name__ == "__main__":
    raise SystemExit(main())
