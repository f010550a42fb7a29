"""The bus's schedule, without ROS: which steps are open, which slots have closed, when a step's
statistics are final, and when an episode or the run ends.

The bus node feeds it what it hears (acks by role name, packets) with the time, and carries out
the actions it returns: publish a slot, publish a closed step's statistics, start the realtime
ticks, stop the run. Its only clock is the `now` (monotonic seconds) it is handed.

Senders' reports are unordered across writers: a limb's packet of step s may arrive before the
sim's report that step s began, so reports are kept until their step has begun.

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

import math
from dataclasses import dataclass

from .bus_spec import ALL_LIMBS, NUM_LIMBS, Direction, Phase
from . import wire
from .admission import Window
from .codec import Rejection
from .metering import BusMeter, StepStats
from .topics import LIMBS

# Lockstep: a step whose reports are not all counted is closed anyway after this long without
# progress (a packet lost on a best-effort topic must not hold the run).
INCOMPLETE_CLOSE_S = 2.0
STALE_DEADLINE_STEPS = 3  # realtime: deadlines older than this many steps are forgotten
FUTURE_STEPS = 2  # how far ahead of the sim's last report a packet may be (reports of writers are unordered)
# The bus's realtime timing (its parameters' defaults): the control rate, and where in each period
# the ascending and the descending slots close, as fractions of the period.
RATE_HZ, DESCEND_OFFSET, ACT_OFFSET = 50.0, 0.3, 0.6


def realtime_timing(rate_hz: float | str = RATE_HZ, descend_offset: float | str = DESCEND_OFFSET,
                    act_offset: float | str = ACT_OFFSET) -> tuple[float, float, float]:
    """(period s, descend offset, act offset) of the bus's realtime parameters; ValueError naming
    the parameter the bus cannot run with (the bus node and start_graph both check here)."""
    try:
        rate, descend, act = float(rate_hz), float(descend_offset), float(act_offset)
    except ValueError as exc:
        raise ValueError(f"bus parameters rate_hz={rate_hz!r}, descend_offset={descend_offset!r}, "
                         f"act_offset={act_offset!r}: {exc}") from None
    if not 0 < rate < math.inf:  # 0 would divide by zero, infinity give a period of 0
        raise ValueError(f"bus rate_hz {rate}: must be positive")
    if not 0 < descend < act < 1:
        raise ValueError(f"bus descend_offset {descend}, act_offset {act}: "
                         "need 0 < descend < act < 1 (fractions of the period)")
    return 1.0 / rate, descend, act


@dataclass(frozen=True)
class PublishSlot:
    phase: Phase
    step: int
    mask: int = 0


@dataclass(frozen=True)
class PublishStats:
    stats: StepStats


@dataclass(frozen=True)
class StartTicks:
    """Realtime: every node has answered; the 50 Hz ticks of the episode begin."""


@dataclass(frozen=True)
class WakeTicks:
    """Realtime: a slot the ticking thread waits on may now close."""


@dataclass(frozen=True)
class StopRun:
    """The last episode is over, or (`error` set) the run cannot go on."""

    error: str = ""


@dataclass(frozen=True)
class Note:
    """Something the run's log and statistics file should say (a degraded episode)."""

    text: str


Action = PublishSlot | PublishStats | StartTicks | WakeTicks | StopRun | Note

# Nodes an episode may run without once they stop answering: a recorder (it only observes) and,
# in realtime after the first episode, a limb or the coordinator (the others act on their caches,
# the sim holds the leg's last command). Never the sim or the central node.
PASSIVE = frozenset({"recorder"})
DEGRADABLE = frozenset({*LIMBS, "coordinator"})


def sent_mask(reports: dict[int, bool]) -> int:
    """The sent mask (bit i = limb i) of one slot's reports, keyed by limb."""
    return sum(int(sent) << limb for limb, sent in reports.items())


def parse_episodes(text: str) -> list[int]:
    """Episode ids from "0-7", "3" or "0,2,5"."""
    out: list[int] = []
    for part in filter(None, (p.strip() for p in str(text).split(","))):
        lo, sep, hi = part.partition("-")
        where = "" if part == str(text).strip() else f" in {text!r}"
        try:
            ids = range(int(lo), int(hi) + 1) if sep else [int(lo)]
        except ValueError:
            raise ValueError(f"{part!r}{where} is neither an episode id nor a range lo-hi") from None
        if not ids:  # "7-0" would otherwise drop out of "0,7-0" unnoticed
            raise ValueError(f"range {part!r}{where} runs backwards")
        out.extend(ids)
    if not out:
        raise ValueError(f"no episodes in {text!r}")
    if len(set(out)) != len(out):  # nodes tell episodes apart by id (and a rerun would be identical)
        raise ValueError(f"episode ids in {text!r} repeat")
    return out


@dataclass(frozen=True)
class _Closing:
    episode: int
    step: int
    episode_over: bool
    not_before: float  # monotonic s


class BusSchedule:
    """The steps of a run of `episodes`, in lockstep or realtime, for a modular or central graph
    whose nodes (by role name) are `expected`."""

    def __init__(self, episodes: list[int], expected: set[str], *, modular: bool, realtime: bool,
                 period: float, packet_codec: wire.FlatCodec, key: bytes | None) -> None:
        self.episodes, self.expected = list(episodes), set(expected)
        self.modular, self.realtime, self.period = modular, realtime, period
        self.meter = BusMeter(packet_codec, key)
        self.history: list[StepStats] = []
        self.close_times: list[float] = []  # monotonic s at which each step closed
        self.episode_index = 0
        self.episode: int | None = None
        self.last_progress = self.handshake_began = 0.0
        self._new_episode_state()

    def _new_episode_state(self) -> None:
        self.step = -1  # the step the sim has begun
        self.started: set[str] = set()
        self.excused: set[str] = set()  # nodes this episode runs without (realtime, degraded)
        self.ascended: dict[int, dict[int, bool]] = {}  # step -> limb -> sent, from packets and acks
        self.descended: dict[int, int] = {}  # step -> descending sent mask
        self.ascend_closed = self.descend_closed = -1  # the last step whose slot closed, per direction
        self.acked_masks: dict[int, list[int]] = {}  # step -> [ascending, descending] mask at slot close
        self.to_close: list[_Closing] = []
        self.last_closed = -1  # the last step of this episode whose statistics are out
        self.deadlines: dict[tuple[int, int, Phase], int] = {}  # (episode, step, phase) -> wall clock ns

    @property
    def handshaking(self) -> bool:
        return not (self.started | self.excused) >= self.expected

    def excuse(self, names: set[str], now: float) -> list[Action]:
        """Realtime: run this episode without `names`, nodes that did not answer its start (a
        dead limb or coordinator; the others act on their caches). A node that answers later
        this episode is not taken back until the next one."""
        self.excused |= set(names) - self.started
        return self._maybe_begin(now)

    def _maybe_begin(self, now: float) -> list[Action]:
        if self.handshaking or self.step >= 0:
            return []
        self.step = 0
        self.last_progress = now
        return [PublishSlot(Phase.SENSE, 0)] + ([StartTicks()] if self.realtime else [])

    def start_episode(self, now: float) -> list[Action]:
        self.episode = self.episodes[self.episode_index]
        self._new_episode_state()
        self.meter.new_episode()
        self.last_progress = self.handshake_began = now
        return [PublishSlot(Phase.EPISODE_START, 0)]

    def progressed(self, now: float) -> None:
        """A slot went out: the run is moving."""
        self.last_progress = now

    # -- reports ---------------------------------------------------------------------------------
    def on_ack(self, name: str, *, step: int, phase: int, sent_mask: int = 0, refused_mask: int = 0,
               episode_over: bool = False, limb: int = 0, now: float) -> list[Action]:
        """An ack of this run's current episode from the node called `name`."""
        actions: list[Action] = []
        if refused_mask:
            self.meter.stats(self.episode, step).refused_over_budget += bin(refused_mask).count("1")
        if phase == Phase.EPISODE_START:
            if name not in self.excused:
                self.started.add(name)
            actions += self._maybe_begin(now)
        elif phase == Phase.SENSE and name == "sim":
            if not self.realtime:
                if step > 0 or episode_over:
                    self.to_close.append(_Closing(self.episode, step - 1, episode_over, 0.0))
            else:
                # A packet may still land a period late: close each step one step later, and the
                # episode's last step after a grace of two periods.
                if step >= 2:
                    self.to_close.append(_Closing(self.episode, step - 2, False, 0.0))
                if episode_over:
                    self.to_close.append(_Closing(self.episode, step - 1, True, now + 2 * self.period))
            self.step = step
            self.last_progress = now
            if not episode_over:
                self._maybe_descend()
        elif phase == Phase.ASCEND:
            actions += self._ascended(step, limb, bool(sent_mask >> limb & 1))
        elif phase == Phase.DESCEND:
            actions += self._descended(step, sent_mask)
        return actions + self.try_close(now)

    def on_packet(self, raw: bytes, direction: Direction, limb: int, now: float) -> tuple[Rejection | None, list[Action]]:
        """Meter the bytes of a packet seen on the topic of (`direction`, `limb`); return why it
        was refused (or None) and what follows from it."""
        closes = Phase.DESCEND if direction == Direction.ASCENDING else Phase.ACT

        def late(msg) -> bool:
            # Late means sent after the slot closed, by the sender's stamp: when the bus gets to
            # read a packet is its own scheduling, not the packet's timing.
            deadline = self.deadlines.get((int(msg.episode), int(msg.step), closes))
            return deadline is not None and msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec > deadline

        msg, rejection = self.meter.packet(raw, direction, limb, self.window(), late)
        actions: list[Action] = []
        if rejection is None:
            step = int(msg.step)
            if direction == Direction.ASCENDING:
                actions += self._ascended(step, limb, True)
            elif self.meter.stats(self.episode, step).sent_mask[1] == ALL_LIMBS:
                actions += self._descended(step, ALL_LIMBS)
        return rejection, actions + self.try_close(now)

    def window(self) -> Window:
        """The packets the bus takes now: this episode's, from one step behind the current step
        to a little ahead of the sim. Realtime: the tick is the current step. Lockstep: the bus may
        read a step's packets after the sim has moved on, so the current step is the one after
        the last step closed (whose packets are all in), and a sender may be ahead of the sim's
        report that reached the bus."""
        current = self.step if self.realtime else self.last_closed + 1
        return Window(self.episode, current - 1, max(self.step, 0) + FUTURE_STEPS)

    def _ascended(self, step: int, limb: int, sent: bool) -> list[Action]:
        if step <= self.ascend_closed:
            return []
        reports = self.ascended.setdefault(step, {})
        reports[limb] = sent
        self._maybe_descend()
        return [WakeTicks()] if len(reports) == NUM_LIMBS else []

    def _descended(self, step: int, mask: int) -> list[Action]:
        if step <= self.descend_closed:
            return []
        self.descended[step] = mask
        self._maybe_act()
        return [WakeTicks()]

    def _maybe_descend(self) -> None:
        """Lockstep: close every begun ascending slot whose four reports are in, oldest first."""
        if self.realtime or not self.modular:
            return
        while self.ascend_closed < self.step and len(self.ascended.get(self.ascend_closed + 1, {})) == NUM_LIMBS:
            step = self.ascend_closed + 1
            self.acked_masks[step] = [sent_mask(self.ascended.pop(step)), 0]
            self.ascend_closed = step
            self._maybe_act()

    def _maybe_act(self) -> None:
        """Lockstep: close every descending slot whose report is in, oldest first."""
        if self.realtime:
            return
        while self.descend_closed < self.ascend_closed and self.descend_closed + 1 in self.descended:
            step = self.descend_closed + 1
            self.acked_masks[step][1] = self.descended.pop(step)
            self.descend_closed = step

    # -- realtime slots --------------------------------------------------------------------------
    def set_deadlines(self, step: int, ascending_ns: int, descending_ns: int) -> None:
        """Realtime: the wall-clock deadlines of step `step`'s two slots."""
        for phase in (Phase.DESCEND, Phase.ACT):  # a packet this late is stale anyway
            self.deadlines.pop((self.episode, step - STALE_DEADLINE_STEPS, phase), None)
        self.deadlines[(self.episode, step, Phase.DESCEND)] = ascending_ns
        self.deadlines[(self.episode, step, Phase.ACT)] = descending_ns

    def deadline(self, step: int, phase: Phase) -> int | None:
        return self.deadlines.get((self.episode, step, phase))

    def ascending_complete(self, step: int) -> bool:
        return len(self.ascended.get(step, {})) == NUM_LIMBS

    def descending_reported(self, step: int) -> bool:
        return step in self.descended

    def close_ascending(self, step: int) -> int:
        """Realtime: close the ascending slot of `step`; the sent mask of what the bus holds."""
        self.ascend_closed = step
        return sent_mask(self.ascended.pop(step, {}))

    def close_descending(self, step: int) -> int:
        """Realtime: close the descending slot of `step`. Without the coordinator's ack (it acks
        only if it skipped a limb), the mask of the packets seen."""
        self.descend_closed = step
        return self.descended.pop(step, self.meter.stats(self.episode, step).sent_mask[1])

    # -- closing steps ---------------------------------------------------------------------------
    def try_close(self, now: float) -> list[Action]:
        """Close the steps that are due, in order; the actions that follow."""
        actions: list[Action] = []
        while self.to_close:
            c = self.to_close[0]
            if now < c.not_before:
                break
            if c.step >= 0:
                if not self.realtime and self.modular:
                    # The sim may move on before the bus has read the step's reports: close the
                    # step once its slots are closed and every packet they name is counted.
                    acked = self.acked_masks.get(c.step)
                    complete = (self.descend_closed >= c.step and acked is not None
                                and self.meter.stats(c.episode, c.step).sent_mask == acked)
                    if not complete and now - self.last_progress < INCOMPLETE_CLOSE_S:
                        break
                stats = self.meter.close(c.episode, c.step)
                self.history.append(stats)
                self.close_times.append(now)
                actions.append(PublishStats(stats))
                self.acked_masks.pop(c.step, None)
                self.last_closed = c.step
            self.to_close.pop(0)
            if c.episode_over:
                self.episode_index += 1
                if self.episode_index < len(self.episodes):
                    actions += self.start_episode(now)
                else:
                    actions.append(StopRun())
                break
        return actions

    def watchdog(self, now: float, handshake_timeout: float, step_timeout: float,
                 gone: frozenset[str] = frozenset()) -> list[Action]:
        """What a stalled run does: an episode whose start some nodes do not answer runs without
        them if they may be missed (PASSIVE, DEGRADABLE), else the run stops; so does a lockstep
        run with no progress (realtime keeps its own time). `gone`: the graph's nodes the ROS graph
        no longer lists. A later episode runs at once without missable nodes that are all gone
        (a dead recorder would otherwise cost the timeout at every start); a node that is listed,
        such as one restarted to rejoin, gets the timeout to answer."""
        if self.episode is None:
            return []
        if self.handshaking:
            missing = set(self.missing())
            excusable = PASSIVE | (DEGRADABLE if self.realtime and self.episode_index > 0 else set())
            if self.episode_index > 0 and missing <= excusable & gone:
                return ([Note(f"{sorted(missing)} left the ROS graph: episode {self.episode} runs without them")]
                        + self.excuse(missing, now))
            if now - self.handshake_began <= handshake_timeout:
                return []
            late = f"{sorted(missing)} did not answer episode {self.episode}'s start within {handshake_timeout:.0f} s"
            if missing <= excusable:
                return [Note(f"{late}: it runs without them")] + self.excuse(missing, now)
            return [StopRun(late)]
        if not self.realtime and now - self.last_progress > step_timeout:
            return [StopRun(f"no progress for {step_timeout:.0f} s at episode {self.episode} step {self.step}: "
                            f"waiting for {self.missing()}")]
        return []

    def missing(self) -> list[str]:
        """Whose report the run waits for."""
        if self.handshaking:
            return sorted(self.expected - self.started - self.excused)
        if self.modular and self.ascend_closed < self.step:
            step = self.ascend_closed + 1
            reports = self.ascended.get(step, {})
            return [f"limb_{i} ascend of step {step}" for i in range(NUM_LIMBS) if i not in reports]
        if self.modular and self.descend_closed < self.ascend_closed:
            return [f"coordinator descend of step {self.descend_closed + 1}"]
        return ["the sim's next step (it waits for the four commands)"]
