"""Bus node: the schedule of the FlyCNS bus, its meter and its statistics.

It owns the step schedule (/bus/slot, /bus/slot_sense, /bus/slot_descend, /bus/slot_act), hears the nodes'
acknowledgements (/bus/ack, /bus/ack_ascend, /bus/ack_descend), watches the eight packet topics as
raw CDR (logical bits by the codec's rules, real wire bytes), and publishes /bus/stats once per
closed step while anyone listens (every step also goes to the `stats_path` file).

A sender's packet is its report that it finished its phase: a node acks only what the packets
cannot say (it sent nothing, or not to every limb, or was refused by the cap). The receivers of a
phase hear its acks too, so each closes its own slot as soon as every sender has reported.

  lockstep  a step's slots close when every sender has reported; deterministic, as fast as the
            machine allows. The bus meters and closes the steps but publishes no per-step slot:
            the receivers already hold every report it would relay.
  realtime  50 Hz on the wall clock; slots close at fixed offsets into the period, and a packet
            sent after its slot's deadline, by its header stamp, counts as a deadline miss (the
            receiver uses it next step). The slot goes out at its deadline, with the mask of what
            the bus held by then, for a receiver still missing a report.
"""
from __future__ import annotations

import os
import threading
import time

import numpy as np
from flycns_msgs.msg import BusPacket, BusSlot, BusStats, SlotAck
from rclpy.node import Node

from . import wire
from .files import atomic_write
from .bus_spec import ALL_LIMBS, FULL_BITS_PER_STEP, NUM_LIMBS, Direction
from .metering import BusMeter, StepStats
from .node_common import (
    ACK_TOPIC,
    ACK_TOPICS,
    ASCEND_ACK_TOPIC,
    DESCEND_ACK_TOPIC,
    SLOT_TOPIC,
    SLOT_TOPICS,
    STATS_TOPIC,
    FlatPublisher,
    QosChooser,
    control_qos,
    limb_topic,
    param,
    slot_topic,
    spin,
    subscribe_flat,
)

ARCHITECTURES = ("modular", "central")
_TOPIC_LEAF = {Direction.ASCENDING: "ascending", Direction.DESCENDING: "descending"}


def parse_episodes(text: str) -> list[int]:
    """Episode ids from "0-7", "3" or "0,2,5"."""
    out: list[int] = []
    for part in filter(None, (p.strip() for p in str(text).split(","))):
        lo, sep, hi = part.partition("-")
        out.extend(range(int(lo), int(hi) + 1) if sep else [int(lo)])
    if not out:
        raise ValueError(f"no episodes in {text!r}")
    if len(set(out)) != len(out):  # nodes tell episodes apart by id (and a rerun would be identical)
        raise ValueError(f"episode ids in {text!r} repeat")
    return out


def _sent_mask(reports: dict[int, bool]) -> int:
    """The sent mask (bit i = limb i) of one slot's reports, keyed by limb."""
    return sum(int(sent) << limb for limb, sent in reports.items())


class BusNode(Node):
    def __init__(self) -> None:
        super().__init__("bus")
        self.realtime = param(self, "timing", "lockstep", "lockstep | realtime") == "realtime"
        self.architecture = param(self, "architecture", "modular", "modular | central")
        if self.architecture not in ARCHITECTURES:
            raise ValueError(f"architecture {self.architecture!r} is not one of {ARCHITECTURES}")
        self.episodes = parse_episodes(param(self, "episodes", "0", "episode ids to run, e.g. 0-7"))
        self.steps = int(param(self, "steps", 1000, "control steps per episode (realtime ticks)"))
        self.budget = float(param(self, "budget_fraction", 0.0, "nominal budget as a fraction of 8224 (stats only)"))
        self.period = 1.0 / float(param(self, "rate_hz", 50.0, "realtime control rate"))
        self.descend_at = float(param(self, "descend_offset", 0.3, "realtime: ascending slot closes at this fraction"))
        self.act_at = float(param(self, "act_offset", 0.6, "realtime: descending slot closes at this fraction"))
        self.timeout = float(param(self, "step_timeout", 10.0, "lockstep: seconds without progress before giving up"))
        self.stats_path = param(self, "stats_path", "", "npz file of per-step bus statistics")
        qos = QosChooser(self)
        self.pub_slot = {topic: FlatPublisher(self, BusSlot, topic, control_qos()) for topic in SLOT_TOPICS}
        self.pub_stats = FlatPublisher(self, BusStats, STATS_TOPIC, 100)
        self._packet_codec = wire.codec(BusPacket)
        self.ack_subs = {topic: subscribe_flat(self, SlotAck, topic, self.on_ack, control_qos(),
                                               lambda why: self.get_logger().warning(why, throttle_duration_sec=1.0))
                         for topic in ACK_TOPICS}
        self.watch = []
        for d in Direction:
            for i in range(NUM_LIMBS):
                topic = limb_topic(i, _TOPIC_LEAF[d])
                self.watch.append(self.create_subscription(
                    BusPacket, topic, lambda raw, d=d, i=i: self.on_packet(d, i, raw), qos(topic), raw=True))
        # Names this run of the bus in its slots; nodes echo it, so acks of another graph's nodes
        # on the same domain are not taken for this graph's.
        self.bus_id = int.from_bytes(os.urandom(4), "little") or 1
        self.meter = BusMeter()
        self.history: list[StepStats] = []
        self.close_times: list[float] = []
        self.lock = threading.RLock()
        self.expected = {"sim"} | ({"coordinator"} | {f"limb{i}" for i in range(NUM_LIMBS)}
                                   if self.architecture == "modular" else {"central"})
        if param(self, "recorder", False, "a recorder joins the start handshake"):
            self.expected.add("recorder")
        self.episode_index = 0
        self.episode: int | None = None
        self.step = -1
        self.started: set[str] = set()
        self.ascended: dict[int, dict[int, bool]] = {}  # step -> limb -> sent, from packets and acks
        self.descended: dict[int, int] = {}  # step -> descending sent mask, from packets or the coordinator's ack
        self.ascend_closed = self.descend_closed = -1  # the last step whose slot closed, per direction
        # Steps waiting to be closed: (episode, step, episode_over, not before this monotonic time).
        self.to_close: list[tuple[int, int, bool, float]] = []
        self.acked_masks: dict[int, list[int]] = {}
        self.last_closed = -1  # the last step of this episode whose statistics are out
        self.deadlines: dict[tuple[int, int, int], int] = {}  # (episode, step, phase) -> wall clock ns
        self.changed = threading.Condition(self.lock)
        self.last_progress = time.monotonic()
        self.finished = False
        self.exit_code = 0
        self.create_timer(0.02, self.on_timer)
        self.get_logger().info(f"bus: {'realtime' if self.realtime else 'lockstep'}, {self.architecture}, "
                               f"episodes {self.episodes}, waiting for {sorted(self.expected)}")

    # -- schedule ------------------------------------------------------------------------------
    def _slot(self, phase: int, step: int, mask: int = 0) -> None:
        """Publish a slot, with its deadline if the realtime schedule set one (it bounds the receivers' wait)."""
        pub = self.pub_slot[slot_topic(phase)]
        slot = pub.new(bus_id=self.bus_id, episode=self.episode, step=step, phase=phase, sent_mask=mask)
        deadline = self.deadlines.get((self.episode, step, phase))
        if deadline is not None:
            slot.deadline.sec, slot.deadline.nanosec = divmod(deadline, 1_000_000_000)
        pub.publish(slot)
        self.last_progress = time.monotonic()

    def _start_episode(self) -> None:
        self.episode = self.episodes[self.episode_index]
        self.step, self.started, self.ascended, self.descended = -1, set(), {}, {}
        self.ascend_closed = self.descend_closed = -1
        self.acked_masks, self.deadlines, self.last_closed = {}, {}, -1
        self.meter.new_episode()
        self._slot(BusSlot.PHASE_EPISODE_START, 0)

    def on_timer(self) -> None:
        handshaking = not self.started >= self.expected
        # A bus that finds another one before its own nodes have answered gives way (two that
        # start together both do). Discovery is not ordered: this bus may hear another graph's
        # nodes before that graph's bus, so it keeps looking until its own nodes have answered,
        # which takes them longer than discovery.
        if handshaking and self.episode_index == 0 and self.count_publishers(SLOT_TOPIC) > 1:
            domain = os.environ.get("ROS_DOMAIN_ID", "0")
            self.get_logger().error(f"another bus publishes {SLOT_TOPIC} on ROS_DOMAIN_ID={domain}: two graphs "
                                    "on one domain would mix their traffic; use another ROS_DOMAIN_ID")
            self.exit_code = 3
            self.finished = True
            return
        if self.episode is None:
            # Discovery: start once every node listens to the slots and this bus hears them all.
            if self._all_listening() and self._hearing():
                self._start_episode()
            return
        if handshaking:
            if time.monotonic() - self.last_progress > 1.0:
                self._slot(BusSlot.PHASE_EPISODE_START, 0)  # a node that joined late hears it again
                self.get_logger().info(f"episode {self.episode}: waiting for {self._missing()} to answer",
                                       throttle_duration_sec=self.timeout)
            return
        with self.lock:
            self._try_close()
        if not self.realtime and time.monotonic() - self.last_progress > self.timeout:
            missing = self._missing()
            self.get_logger().error(f"no progress for {self.timeout:.0f} s at episode {self.episode} step "
                                    f"{self.step}: waiting for {missing}; stopping the run")
            self.exit_code = 1
            self._stop()

    def _all_listening(self) -> bool:
        """Every node hears the slots meant for it (a slot published before that is lost)."""
        modular = self.architecture == "modular"
        recorder = int("recorder" in self.expected)  # it reads every slot topic
        wanted = {SLOT_TOPIC: len(self.expected), slot_topic(BusSlot.PHASE_SENSE): 1 + recorder,
                  slot_topic(BusSlot.PHASE_DESCEND): (1 if modular else 0) + recorder,
                  slot_topic(BusSlot.PHASE_ACT): (NUM_LIMBS if modular else 0) + recorder}
        return all(self.pub_slot[t].get_subscription_count() >= n for t, n in wanted.items())

    def _hearing(self) -> bool:
        """This bus has matched every writer it meters or counts on: each node's acks and, in a
        modular graph, the eight packet topics and the limbs' and coordinator's step acks."""
        wanted = [(self.ack_subs[ACK_TOPIC], len(self.expected))]
        if self.architecture == "modular":
            wanted += [(sub, 1) for sub in self.watch]
            wanted += [(self.ack_subs[ASCEND_ACK_TOPIC], NUM_LIMBS), (self.ack_subs[DESCEND_ACK_TOPIC], 1)]
        return all(sub.get_publisher_count() >= n for sub, n in wanted)

    def _missing(self) -> list[str]:
        if not self.started >= self.expected:
            return sorted(self.expected - self.started)
        if self.architecture == "modular" and self.ascend_closed < self.step:
            step = self.ascend_closed + 1
            reports = self.ascended.get(step, {})
            return [f"limb{i} ascend of step {step}" for i in range(NUM_LIMBS) if i not in reports]
        if self.architecture == "modular" and self.descend_closed < self.ascend_closed:
            return [f"coordinator descend of step {self.descend_closed + 1}"]
        return ["the sim's next step (it waits for the four commands)"]

    def on_ack(self, ack: SlotAck) -> None:
        if ack.episode != self.episode or ack.bus_id != self.bus_id:
            return
        name = {SlotAck.ROLE_SIM: "sim", SlotAck.ROLE_COORDINATOR: "coordinator",
                SlotAck.ROLE_CENTRAL: "central", SlotAck.ROLE_RECORDER: "recorder"}.get(ack.role, f"limb{ack.limb}")
        with self.lock:
            if ack.refused_mask:
                self.meter.stats(self.episode, int(ack.step)).refused_over_budget += bin(ack.refused_mask).count("1")
            if ack.phase == BusSlot.PHASE_EPISODE_START:
                self.started.add(name)
                if self.started >= self.expected and self.step < 0:
                    self.step = 0
                    self._slot(BusSlot.PHASE_SENSE, 0)
                    if self.realtime:
                        threading.Thread(target=self._realtime_loop, daemon=True).start()
            elif ack.phase == BusSlot.PHASE_SENSE and ack.role == SlotAck.ROLE_SIM:
                step, over = int(ack.step), bool(ack.episode_over)
                if not self.realtime:
                    if step > 0 or over:
                        self.to_close.append((self.episode, step - 1, over, 0.0))
                else:
                    # A packet may still land a period late: close each step one step later,
                    # and the episode's last step after a grace of two periods.
                    if step >= 2:
                        self.to_close.append((self.episode, step - 2, False, 0.0))
                    if over:
                        self.to_close.append((self.episode, step - 1, True, time.monotonic() + 2 * self.period))
                self.step = step
                self.last_progress = time.monotonic()
                if not ack.episode_over:
                    self._maybe_descend()
            elif ack.phase == BusSlot.PHASE_ASCEND:
                self._ascended(int(ack.step), int(ack.limb), bool(ack.sent_mask >> ack.limb & 1))
            elif ack.phase == BusSlot.PHASE_DESCEND:
                self._descended(int(ack.step), int(ack.sent_mask))
            self._try_close()

    def _ascended(self, step: int, limb: int, sent: bool) -> None:
        # Reports of different writers are unordered: a limb's packet of step s may come before
        # the sim's report that step s began, so keep it until then.
        if step > self.ascend_closed:
            reports = self.ascended.setdefault(step, {})
            reports[limb] = sent
            if len(reports) == NUM_LIMBS:
                self.changed.notify_all()  # wake the realtime schedule only when its slot can close
            self._maybe_descend()

    def _descended(self, step: int, mask: int) -> None:
        if step > self.descend_closed:
            self.descended[step] = mask
            self.changed.notify_all()
            self._maybe_act()

    def _maybe_descend(self) -> None:
        """Lockstep: close every begun ascending slot whose four reports are in, oldest first.

        Nobody waits for the bus (the coordinator hears the same reports), so the sim may already
        be a step ahead when this process reads the last reports of the one before."""
        if self.realtime or self.architecture != "modular":
            return
        while self.ascend_closed < self.step and len(self.ascended.get(self.ascend_closed + 1, {})) == NUM_LIMBS:
            step = self.ascend_closed + 1
            mask = _sent_mask(self.ascended.pop(step))
            self.acked_masks[step] = [mask, 0]
            self.ascend_closed = step
            self._maybe_act()

    def _maybe_act(self) -> None:
        """Lockstep: close every descending slot whose report is in, oldest first."""
        if self.realtime:
            return
        while self.descend_closed < self.ascend_closed and self.descend_closed + 1 in self.descended:
            step = self.descend_closed + 1
            mask = self.descended.pop(step)
            self.acked_masks[step][1] = mask
            self.descend_closed = step

    # -- realtime ------------------------------------------------------------------------------
    def _realtime_loop(self) -> None:
        # Tick k opens step k (the sim steps with the newest commands of step k-1); the last
        # tick only lets the sim apply the commands of the final step. A slot closes as soon as
        # every sender has reported, or at its deadline; a packet sent later than it is a
        # deadline miss. Receivers hear the reports themselves and go on as soon as they have
        # all of theirs, so the slot goes out at its deadline: it releases a receiver still
        # waiting for a late or lost report, with the mask of what the bus held by then.
        t0 = time.perf_counter()
        for step in range(self.steps + 1):
            if self.finished or self.episode is None:
                return
            base = t0 + step * self.period
            if step > 0:
                self._sleep_until(base)
                with self.lock:
                    self._slot(BusSlot.PHASE_SENSE, step)
            if self.architecture != "modular" or step >= self.steps:
                continue
            up_deadline = base + self.descend_at * self.period
            down_deadline = base + self.act_at * self.period
            due: list[tuple[float, int, int]] = []  # (perf_counter s, phase, mask) of deferred slots
            with self.lock:
                for phase in (BusSlot.PHASE_DESCEND, BusSlot.PHASE_ACT):  # a packet this late is stale
                    self.deadlines.pop((self.episode, step - 3, phase), None)
                to_wall = self.get_clock().now().nanoseconds - time.perf_counter() * 1e9
                self.deadlines[(self.episode, step, BusSlot.PHASE_DESCEND)] = int(to_wall + up_deadline * 1e9)
                self.deadlines[(self.episode, step, BusSlot.PHASE_ACT)] = int(to_wall + down_deadline * 1e9)
                self._wait(lambda: len(self.ascended.get(step, {})) == NUM_LIMBS, up_deadline, due, step)
                mask = _sent_mask(self.ascended.pop(step, {}))
                self.ascend_closed = step
                self._close_slot(BusSlot.PHASE_DESCEND, step, mask, up_deadline, due)
                self._wait(lambda: step in self.descended, down_deadline, due, step)
                self.descend_closed = step
                # Without the coordinator's ack (it acks only if it skipped a limb), the packets seen.
                mask = self.descended.pop(step, self.meter.stats(self.episode, step).sent_mask[1])
                self._close_slot(BusSlot.PHASE_ACT, step, mask, down_deadline, due)
                self._wait(lambda: not due, max([t for t, _, _ in due], default=0.0), due, step)

    def _close_slot(self, phase: int, step: int, mask: int, deadline: float, due: list) -> None:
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

    @staticmethod
    def _sleep_until(deadline: float) -> None:
        delay = deadline - time.perf_counter()
        if delay > 0:
            time.sleep(delay)

    # -- metering ------------------------------------------------------------------------------
    def on_packet(self, direction: Direction, limb: int, raw: bytes) -> None:
        try:
            msg = self._packet_codec.deserialize(raw)
        except wire.WireError as exc:  # a foreign writer on our topic: refuse, never crash the bus
            self.get_logger().warning(f"undecodable packet on limb {limb} {direction.name.lower()}: {exc}")
            return
        with self.lock:
            closes = BusSlot.PHASE_DESCEND if direction == Direction.ASCENDING else BusSlot.PHASE_ACT
            deadline = self.deadlines.get((int(msg.episode), int(msg.step), closes))
            # Late means sent after the slot closed, by the sender's stamp: when this process
            # gets to read a packet is its own scheduling, not the packet's timing.
            sent_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            late = deadline is not None and sent_ns > deadline
            # A packet two steps behind the current step is stale. Realtime: the tick is the clock.
            # Lockstep: this process may read a step's packets after the sim has moved on, so the
            # current step is the one after the last step it closed (whose packets are all in).
            current = self.step if self.realtime else self.last_closed + 1
            if int(msg.episode) != self.episode or current < 0:
                current = None
            rejection = self.meter.packet(msg, direction, limb, len(raw), late=late, current_step=current)
            if rejection is not None:
                self.get_logger().warning(f"bus refused a packet on {limb_topic(limb, _TOPIC_LEAF[direction])}: "
                                          f"{rejection}", throttle_duration_sec=1.0)
            elif int(msg.episode) == self.episode:
                step = int(msg.step)
                if direction == Direction.ASCENDING:
                    self._ascended(step, limb, True)
                elif self.meter.stats(self.episode, step).sent_mask[1] == ALL_LIMBS:
                    self._descended(step, ALL_LIMBS)
            self._try_close()

    def _try_close(self) -> None:
        while self.to_close:
            episode, step, over, not_before = self.to_close[0]
            if time.monotonic() < not_before:
                return
            if step >= 0:
                if not self.realtime and self.architecture == "modular":
                    # The sim may move on before this process has read the step's reports: close
                    # the step once its slots are closed and every packet they name is counted.
                    acked = self.acked_masks.get(step)
                    complete = (self.descend_closed >= step and acked is not None
                                and self.meter.stats(episode, step).sent_mask == acked)
                    if not complete and time.monotonic() - self.last_progress < 2.0:
                        return
                self._publish_stats(self.meter.close(episode, step))
                self.acked_masks.pop(step, None)
                self.last_closed = step
            self.to_close.pop(0)
            if over:
                self.episode_index += 1
                if self.episode_index < len(self.episodes):
                    self._start_episode()
                else:
                    self._stop()
                return

    def _publish_stats(self, s: StepStats) -> None:
        self.history.append(s)
        self.close_times.append(time.monotonic())
        if not self.pub_stats.get_subscription_count():
            return  # nobody listens: skip building the message (the history file has every step)
        t = self.meter.totals
        msg = self.pub_stats.new(
            episode=s.episode, step=s.step,
            ascending_bits=s.bits[0], descending_bits=s.bits[1],
            ascending_packets=s.packets[0], descending_packets=s.packets[1],
            ascending_wire_bytes=s.wire_bytes[0], descending_wire_bytes=s.wire_bytes[1],
            ascending_sent_mask_limbs=[s.sent_mask[0] >> i & 1 for i in range(NUM_LIMBS)],
            descending_sent_mask_limbs=[s.sent_mask[1] >> i & 1 for i in range(NUM_LIMBS)],
            rejected_packets=s.rejected, refused_over_budget=s.refused_over_budget,
            missed_deadline=s.missed_deadline,
            total_steps=t.steps, total_ascending_bits=t.bits[0], total_descending_bits=t.bits[1],
            total_packets=t.packets, total_wire_bytes=t.wire_bytes, total_rejected=t.rejected,
            total_refused_over_budget=t.refused_over_budget, total_missed_deadline=t.missed_deadline,
            mean_bits_per_step=t.mean_bits_per_step,
            budget_bits_per_step=self.budget * FULL_BITS_PER_STEP,
        )
        self.pub_stats.publish(msg)

    def _stop(self) -> None:
        if self.finished:
            return
        self.episode = self.episode if self.episode is not None else 0
        self._slot(BusSlot.PHASE_STOP, max(self.step, 0))
        self._write_history()
        t = self.meter.totals
        self.get_logger().info(f"bus done: {t.steps} steps, {t.mean_bits_per_step:.0f} bits/step "
                               f"(up {t.bits[0] / max(t.steps, 1):.0f}, down {t.bits[1] / max(t.steps, 1):.0f}), "
                               f"{t.rejected} rejected, {t.refused_over_budget} refused, "
                               f"{t.missed_deadline} late; reasons {dict(self.meter.reasons)}")
        # Give the STOP slot time to reach everyone before this process exits.
        self.create_timer(0.3, self._exit)

    def _exit(self) -> None:
        self.finished = True

    def _write_history(self) -> None:
        if not self.stats_path:
            return
        h = self.history
        arrays = {
            "episode": np.array([s.episode for s in h], np.int64),
            "step": np.array([s.step for s in h], np.int64),
            "bits": np.array([s.bits for s in h], np.int64).reshape(-1, 2),
            "packets": np.array([s.packets for s in h], np.int64).reshape(-1, 2),
            "wire_bytes": np.array([s.wire_bytes for s in h], np.int64).reshape(-1, 2),
            "sent_mask": np.array([s.sent_mask for s in h], np.int64).reshape(-1, 2),
            "rejected": np.array([s.rejected for s in h], np.int64),
            "refused_over_budget": np.array([s.refused_over_budget for s in h], np.int64),
            "missed_deadline": np.array([s.missed_deadline for s in h], np.int64),
            "reasons": np.array(sorted(f"{k}={v}" for k, v in self.meter.reasons.items())),
            "close_time": np.array(self.close_times),  # monotonic s at which each step closed
        }
        atomic_write(self.stats_path, lambda f: np.savez(f, **arrays))


def main(args: list[str] | None = None) -> int:
    return spin(BusNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
