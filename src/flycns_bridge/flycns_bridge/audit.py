"""Audit a recorded bag: recount the bus traffic from the packets and hold it against /bus/stats.

The packets are counted with the bus's own meter (flycns_bridge.metering), so a difference
between the two is a real disagreement between what crossed DDS and what the bus reported,
not a difference of rules. The recount replays each topic in the order it was recorded and the
topics in the order their messages were sent (replay_order): a recorder's own order across
topics need not be the bus's. MACs are checked when the audit has the run's key (given, left in
the bag as bus.key, or in FLYCNS_BUS_KEY(_FILE)); the report says whether it had one
(`mac_checked`): without it a forged packet counts as genuine.

The recount follows the bus's episode as the bus did: it moves on, and every channel's last step
is forgotten, only at a genuine EPISODE_START slot, and a packet of another episode is refused.

A recording may hold only part of the run, and the bag's own slots say which part: one that
began after an episode started (scripts/record joins a running graph) holds no EPISODE_START
of that episode, and one that ended before the run did (Ctrl-C, a killed recorder's torn file,
repaired or not: it is read as it is, never changed) holds no STOP. The steps such a cut left
without their /bus/stats or some of their packets count as truncated (at the start or at the
end), not as mismatches, and are left out of the per-step figures; rejections are compared over
the span of /bus/stats the bag holds. So do the steps that lost messages to a damaged chunk
(bytes changed on disk), as damaged steps; and where one may have held messages of that span,
the bag's refused packets may fall short of the bus's rejections (never exceed them).
"""
from __future__ import annotations

import argparse
import heapq
import math
import os
import pathlib
import struct
import sys
from bisect import bisect_left, bisect_right
from collections import Counter
from dataclasses import dataclass, field
from functools import cached_property
from operator import itemgetter
from typing import TYPE_CHECKING, Any

import numpy as np

from . import auth, wire
from .admission import Window
from .bag import BagError, BagMessage, DamagedChunk, bag_command, read_messages
from .bus_spec import BITS_PER_PACKET, NUM_LIMBS
from .codec import RejectReason
from .metering import BusMeter, StepStats, mean_bits
from .schedule import FUTURE_STEPS
from .topics import ACK_TOPIC, PACKET_CHANNELS, SLOT_TOPICS, STATS_TOPIC

if TYPE_CHECKING:
    from flycns_msgs.msg import BusStats

Key = tuple[int, int]  # (episode, step)
Channel = tuple[int, int]  # (direction, limb)


def audit(bag: str | pathlib.Path, key: bytes | None = None, key_source: str | None = "given") -> dict:
    """The audit report of one bag folder (see module docstring). Packets are checked against
    `key` (from `key_source`), else the finished run's key the launcher left in the bag
    (auth.RUN_KEY_FILE), else FLYCNS_BUS_KEY(_FILE); with none of them the MACs go unchecked,
    and `mac_checked` says so."""
    key, key_source = choose_key(bag, key, key_source)
    contents = read_messages(bag)
    coverage = read_coverage(contents.messages, key, torn=contents.truncated is not None, damaged=contents.damaged)
    count = Recount(key, coverage)
    for i, m in enumerate(replay_order(contents.messages, key)):
        count.add(i, m)
    steps = sorted(set(count.reported) | set(count.meter.open))
    mismatches, cut = classify(steps, count)
    left_out = cut["steps"] | cut["damaged"]
    whole = [k for k in steps if k not in left_out]
    span = rejections_in_span(count)
    last = count.reported[max(count.reported)] if count.reported else None
    report = {
        "bag": str(bag),
        "mac_checked": key is not None,
        "key_source": key_source,
        "bus_authenticated": bool(last.authenticated) if last is not None else None,
        "truncated": contents.truncated,
        "began_after_start_of_episodes": sorted(count.began_late),
        "ended_before_stop": coverage.ended_early,
        "truncated_steps": len(cut["steps"]),
        "truncated_at_start": cut["start"],
        "truncated_at_end": cut["end"],
        "damaged_steps": len(cut["damaged"]),
        "dropped_bytes": contents.dropped_bytes,
        "damaged_chunks": [d.as_dict() for d in contents.damaged],
        "orphaned_messages": contents.orphaned,
        "index_unreadable": contents.index_unreadable,
        "repaired": contents.repaired,
        "steps": len(steps),
        "whole_steps": len(whole),
        "packets": int(count.per_limb.sum()),
        **_per_step_figures([count.meter.stats(*k) for k in whole], last),
        "wire_bytes": int(sum(sum(count.meter.stats(*k).wire_bytes) for k in steps)),
        "rejected": count.rejected,
        "reject_reasons": dict(count.meter.reasons),  # bytes that do not decode are among the malformed
        "forged_slots": coverage.refused,
        "stats_messages": len(count.reported),
        "forged_stats": count.refused_stats,
        "stats_before_mac": count.stats_before_mac,
        "stats_total_rejected": int(last.total_rejected) if last is not None else None,
        "rejected_in_stats_span": span.bag if span else None,
        "stats_rejected_in_span": span.bus if span else None,
        "rejections_lost_to_damage": span.lost_to_damage if span else None,
        "refusals_set_aside_near_damage": span.set_aside if span else None,
        # With no genuine /bus/stats there is nothing to match: a wrong key refuses every packet too.
        "matches_bus_stats": bool(count.reported) and not mismatches and (span is None or span.matches),
        "mismatches": mismatches[:20],
    }
    return report


def classify(steps: list[Key], count: Recount) -> tuple[list[dict], dict]:
    """The steps whose count differs from the bus's: real mismatches, and the ones the
    recording explains ({"steps": those a cut explains, "start": how many its start cut, "end":
    its end, "damaged": the steps a damaged chunk explains})."""
    mismatches, cut = [], {"start": 0, "end": 0, "steps": set(), "damaged": set()}
    for step in steps:
        mine, theirs = count.meter.stats(*step), count.reported.get(step)
        mismatch = _mismatch(step, mine, theirs)
        if mismatch is None:
            continue
        why = _explained(step, mine, theirs, count)
        if why is None:
            mismatches.append(mismatch)
        elif "damaged" in why:  # whatever else it lost, it is not whole: one count
            cut["damaged"].add(step)
        else:
            cut["steps"].add(step)
            for end in why:  # a step cut at both ends counts at both
                cut[end] += 1
    return mismatches, cut


def choose_key(bag: str | pathlib.Path, key: bytes | None, source: str | None) -> tuple[bytes | None, str | None]:
    """The key to check MACs with and where it came from (None, None: the MACs go unchecked)."""
    if key is not None:
        return key, source
    try:
        if (found := auth.finished_run_key(bag)) is not None:
            return found, str(pathlib.Path(bag) / auth.RUN_KEY_FILE)
        if (found := auth.key_from_env()) is not None:
            env = os.environ
            return found, auth.KEY_ENV if env.get(auth.KEY_ENV) else f"{auth.KEY_FILE_ENV}={env[auth.KEY_FILE_ENV]}"
    except (ValueError, OSError) as exc:  # a key meant for this audit that cannot be used: never audit without it
        raise BagError(f"{exc}; fix it, or give the run's key with --key-file") from None
    return None, None


@dataclass
class Coverage:
    """Which part of the run a bag holds, as its genuine slots and its damaged chunks say."""

    realtime: bool = False
    began: set[int] = field(default_factory=set)  # episodes the recording heard begin
    ended_early: bool = True  # no STOP (or a torn file): the recording may end before the run did
    refused: int = 0  # slots that are not one BusSlot or whose MAC fails: evidence of nothing
    damaged: list[tuple[int, int]] = field(default_factory=list)  # log-time ranges of the damaged chunks
    damaged_anywhere: bool = False  # a damaged chunk's range is unknown: it may have held messages of any time

    def damaged_between(self, after_ns: float, before_ns: float) -> bool:
        """Whether a damaged chunk held messages logged between these two times."""
        return any(start <= before_ns and end >= after_ns for start, end in self.damaged)


def read_coverage(messages: list[BagMessage], key: bytes | None, torn: bool = False,
                  damaged: list[DamagedChunk] = ()) -> Coverage:
    """The Coverage of a bag's messages (`torn`: of a file cut short; `damaged`: its damaged
    chunks). An episode's EPISODE_START slot in the bag means the recording heard all of that
    episode; the STOP slot, that it lasted to the run's end. A recorder's ack of EPISODE_START is
    no such evidence: it names no recorder, and a bag holds every recorder's (start_graph's
    beside a late scripts/record); a recorder acts on the slots it records, so its own ack comes
    with the slot in its bag. With `key`, a slot counts only if its MAC verifies, as the nodes
    take them (auth.open_signed)."""
    from flycns_msgs.msg import BusSlot

    slots = wire.codec(BusSlot)
    cov = Coverage(damaged=[(d.start_ns, d.end_ns) for d in damaged if d.start_ns is not None],
                   damaged_anywhere=any(d.start_ns is None for d in damaged))
    for m in messages:
        if m.topic not in SLOT_TOPICS:
            continue
        slot = _genuine(slots, m.data, key)
        if slot is None:
            cov.refused += 1
            continue
        cov.realtime |= slot.deadline.sec > 0
        if slot.phase == BusSlot.PHASE_EPISODE_START:
            cov.began.add(int(slot.episode))
        elif slot.phase == BusSlot.PHASE_STOP:
            cov.ended_early = False
    cov.ended_early |= torn
    return cov


def replay_order(messages: list[BagMessage], key: bytes | None) -> list[BagMessage]:
    """The messages the recount reads (packets, slots, acks, stats) in the order the bus most likely
    got them: each topic's as they reached the recorder (one writer, reliable: as they were
    sent), the topics merged by their senders' stamps. The recorder's own order across topics is
    not the bus's: one that lags, as one joining a running graph does while it starts, drains
    each topic's queue in turn (stats of later steps then come before packets of earlier ones).
    The stamps are on one clock on one host; across hosts, theirs must agree to well under a
    control step.

    A slot, ack or /bus/stats message the nodes refuse under `key` (_genuine) is evidence of
    nothing, its stamp included: left in its topic's queue, one stamped ahead would hold back the
    genuine ones behind it past packets of their steps. These are replayed apart, in the order
    they were logged, and counted as before. Refused packets stay on their topics: the bus billed
    each to the step open when it came in, and rejections_in_span counts them in that order."""
    from flycns_msgs.msg import BusSlot, BusStats, SlotAck

    checked = ({topic: wire.codec(BusSlot) for topic in SLOT_TOPICS}
               | {ACK_TOPIC: wire.codec(SlotAck), STATS_TOPIC: wire.codec(BusStats)})
    by_topic: dict[str, list[tuple[int, BagMessage]]] = {}
    refused: list[tuple[int, BagMessage]] = []
    for m in messages:
        if (codec := checked.get(m.topic)) is not None and _genuine(codec, m.data, key) is None:
            refused.append((m.log_time_ns, m))
        elif m.topic in PACKET_CHANNELS or m.topic in checked:
            by_topic.setdefault(m.topic, []).append((_sent_ns(m), m))
    refused.sort(key=itemgetter(0))
    # heapq.merge takes the earliest of the streams' next messages, so a message out of stamp
    # order on its topic (held by a faulty link, or a forged packet) moves no other topic's.
    return [m for _, m in heapq.merge(*by_topic.values(), refused, key=itemgetter(0))]


def _sent_ns(m: BagMessage) -> int:
    """When a message was sent: its header stamp (bytes 4-12 of the CDR of every message this
    audit reads), capped at when the recorder logged it (nothing arrives before it is sent);
    unstamped, when it was logged."""
    if len(m.data) < 12:
        return m.log_time_ns
    sec, nanosec = struct.unpack_from("<iI", m.data, 4)
    stamp = sec * 1_000_000_000 + nanosec
    return min(stamp, m.log_time_ns) if stamp > 0 else m.log_time_ns


def _before_mac(codec: wire.FlatCodec, raw: bytes) -> bool:
    """Whether `raw` has the length of a message without its trailing MAC_BYTES `mac` field (the
    layout BusStats had before it carried one), CDR padding included."""
    if len(raw) < 17:
        return False
    size = codec.layout(wire.body_start(raw)).size - auth.MAC_BYTES
    return size <= len(raw) <= size + -(size - 4) % wire.CDR_PADDING


def _genuine(codec: wire.FlatCodec, raw: bytes, key: bytes | None) -> Any:
    """The control message in `raw` if the nodes would take it (auth.open_signed), else None."""
    try:
        return auth.open_signed(codec, raw, key)
    except (wire.WireError, auth.MacMismatch):
        return None


@dataclass
class TopicRecord:
    """What a topic's recording holds: the (episode, step) of each message and when it was
    logged, in order of step. One writer on a reliable topic sends in that order and the
    recorder logs in the order it hears, so the log times are in that order too."""

    keys: list[Key] = field(default_factory=list)
    logged_ns: list[int] = field(default_factory=list)

    def before_first(self, key: Key) -> bool:
        return not self.keys or key < self.keys[0]

    def after_last(self, key: Key) -> bool:
        return not self.keys or key > self.keys[-1]

    def gap(self, key: Key) -> tuple[float, float]:
        """When a message of step `key` missing from the topic would have been logged: between
        its recorded neighbours (unbounded where it has none)."""
        below, above = bisect_left(self.keys, key), bisect_right(self.keys, key)
        return (self.logged_ns[below - 1] if below else -math.inf,
                self.logged_ns[above] if above < len(self.keys) else math.inf)


class Recount:
    """The bag's messages recounted in replay order, as the bus metered them when they crossed DDS."""

    def __init__(self, key: bytes | None, coverage: Coverage) -> None:
        from flycns_msgs.msg import BusPacket, BusSlot, BusStats, SlotAck

        self.key, self.coverage = key, coverage
        self.packets, self.acks, self.stats_codec = wire.codec(BusPacket), wire.codec(SlotAck), wire.codec(BusStats)
        self.slots = wire.codec(BusSlot)
        self.refused_stats = 0  # /bus/stats messages that are not one BusStats or whose MAC fails
        self.stats_before_mac = 0  # of those, ones of the length BusStats had before it carried a MAC
        self.meter = BusMeter(self.packets, key)
        self.reported: dict[Key, BusStats] = {}
        self.stats_at: list[tuple[int, BagMessage, BusStats]] = []  # (index in the replay, message, stats) in order
        self.rejected_at: list[tuple[int, RejectReason]] = []  # (index in the replay, why) of each refused packet
        self.per_limb = np.zeros((2, NUM_LIMBS), dtype=np.int64)
        self.episode: int | None = None  # the bus's episode (None: not yet known, see _follow)
        self.followed: set[int] = set()  # every episode it has been
        self.episodes: set[int] = set()  # of the packets counted
        self.current: dict[int, int] = {}  # episode -> the current step as the bus knew it
        self.sensed: dict[int, int] = {}  # episode -> the sim's last reported step
        # (episode, step) and log time of each packet recorded per channel (counted or refused: it
        # came in), and of each genuine /bus/stats, in replay order
        self._logged: dict[Channel | str, list[tuple[Key, int]]] = {}

    @property
    def rejected(self) -> int:
        return len(self.rejected_at)

    @cached_property
    def began_late(self) -> set[int]:
        """The episodes the bag holds counted packets or genuine stats of but did not hear begin
        (read once every message is added)."""
        return (self.episodes | {k[0] for k in self.reported}) - self.coverage.began

    @cached_property
    def recorded(self) -> dict[Channel | str, TopicRecord]:
        """Per channel (and STATS_TOPIC), what its recording holds (read once every message is added)."""
        records = {}
        for topic, entries in self._logged.items():
            entries = sorted(entries)
            records[topic] = TopicRecord([k for k, _ in entries], [t for _, t in entries])
        return records

    def add(self, i: int, m: BagMessage) -> None:
        if (where := PACKET_CHANNELS.get(m.topic)) is not None:
            self._packet(i, m, where)
        elif m.topic in SLOT_TOPICS:
            self._slot(m.data)
        elif m.topic == ACK_TOPIC:
            self._ack(m.data)
        elif m.topic == STATS_TOPIC:
            self._stats(i, m)

    def _follow(self, episode: int, starts: bool = False) -> None:
        """The bus's episode, from its genuine control messages: it moves on, and every channel's
        last step is forgotten, only at an EPISODE_START of another episode (as at
        schedule.BusSchedule.start_episode: its repeats reset nothing). A bag that joined an
        episode late holds no EPISODE_START of it: the first genuine slot, sim report or
        /bus/stats it holds names it. So does one that lost a later EPISODE_START (to a damaged
        chunk, or a slot reader that matched late): a genuine message of an episode it never
        followed before starts that one (a straggler of an earlier episode moves nothing)."""
        if not starts and self.episode is not None and episode not in self.followed:
            starts = True
        if starts and episode != self.episode:
            self.meter.new_episode()
        if starts or self.episode is None:
            self.episode = episode
            self.followed.add(episode)

    def _slot(self, raw: bytes) -> None:
        from flycns_msgs.msg import BusSlot

        if (slot := _genuine(self.slots, raw, self.key)) is not None:
            self._follow(int(slot.episode), starts=slot.phase == BusSlot.PHASE_EPISODE_START)

    def _ack(self, raw: bytes) -> None:
        from flycns_msgs.msg import BusSlot, SlotAck

        ack = _genuine(self.acks, raw, self.key)  # the bus takes only these
        if ack is not None and ack.role == SlotAck.ROLE_SIM and ack.phase == BusSlot.PHASE_SENSE:
            episode = int(ack.episode)
            self._follow(episode)
            self.sensed[episode] = max(self.sensed.get(episode, 0), int(ack.step))
            if self.coverage.realtime:
                self.current[episode] = self.sensed[episode]

    def _stats(self, i: int, m: BagMessage) -> None:
        stats = _genuine(self.stats_codec, m.data, self.key)
        if stats is None:  # the bus's own statistics verify; these are evidence of nothing
            self.refused_stats += 1
            self.stats_before_mac += _before_mac(self.stats_codec, m.data)
            return
        key = (int(stats.episode), int(stats.step))
        self._follow(key[0])
        self.reported[key] = stats
        self.stats_at.append((i, m, stats))
        self._logged.setdefault(STATS_TOPIC, []).append((key, m.log_time_ns))
        if not self.coverage.realtime:
            self.current[key[0]] = key[1] + 1

    def _packet(self, i: int, m: BagMessage, where: tuple[Any, int]) -> None:
        try:
            claimed = self.packets.deserialize(m.data)
        except wire.WireError:  # the meter counts it as malformed, once, as the bus did
            claimed = None
        msg, rejection = self.meter.packet(m.data, where[0], where[1], self._window())
        if claimed is not None:
            # Counted or refused (a forged MAC included), it came in: its topic was not cut before
            # or after the step it names. A forger's step numbers only narrow what a cut explains.
            at = (int(claimed.episode), int(claimed.step))
            self._logged.setdefault((int(where[0]), where[1]), []).append((at, m.log_time_ns))
        if rejection is None:
            self.per_limb[int(where[0]), where[1]] += 1
            self.episodes.add(int(msg.episode))
        else:
            self.rejected_at.append((i, rejection.reason))

    def _window(self) -> Window:
        """The bus's window (schedule.BusSchedule.window), rebuilt from what the bag holds. The
        bus starts an episode at step 0; of an episode the recording joined late, the sim's step
        is unknown until its first report is in, and so is how far ahead a packet may be (and
        until the bag names the bus's episode, which episode a packet may be of)."""
        now = self.current.get(self.episode)
        sensed = self.sensed.get(self.episode, 0 if self.episode in self.coverage.began else None)
        return Window(self.episode, None if now is None else now - 1,
                      None if sensed is None else sensed + FUTURE_STEPS)


def _mismatch(key: tuple[int, int], mine: StepStats, theirs: BusStats | None) -> dict | None:
    """How the bag's count of one step differs from the bus's /bus/stats, or None if it does not."""
    if theirs is None:
        return {"episode": key[0], "step": key[1], "why": "packets but no /bus/stats"}
    theirs_bits = [int(theirs.ascending_bits), int(theirs.descending_bits)]
    theirs_wire = [int(theirs.ascending_wire_bytes), int(theirs.descending_wire_bytes)]
    if mine.bits == theirs_bits and mine.wire_bytes == theirs_wire:
        return None
    return {"episode": key[0], "step": key[1], "bag_bits": mine.bits, "stats_bits": theirs_bits,
            "bag_wire_bytes": mine.wire_bytes, "stats_wire_bytes": theirs_wire}


def _explained(key: Key, mine: StepStats, theirs: BusStats | None, count: Recount) -> set[str] | None:
    """What explains a step's disagreement: the ends of a cut recording ("start", "end") or a
    damaged chunk ("damaged"); None if nothing does (a real mismatch).

    Each topic reaches the recorder in order (one writer, reliable), so a recording that began
    late lacks a prefix of every topic, and one that ended early a suffix: the /bus/stats of the
    steps before the first (after the last) one recorded, and the packets on a topic before its
    first (after its last) recorded one. A damaged chunk takes what was logged while it was
    filled: a message is missing for that if a damaged chunk's time range falls between its
    topic's recorded neighbours of it. Anything else (a packet the bus did not count, a lost
    packet with earlier and later ones on its topic, other wire bytes for the same packets) is a
    real mismatch; so is anything missing from an episode the recording heard begin, at its start."""
    start = key[0] in count.began_late
    end = count.coverage.ended_early
    why: set[str] = set()

    def explained(topic: Channel | str) -> bool:
        record = count.recorded.get(topic, TopicRecord())
        if start and record.before_first(key):
            why.add("start")
        elif end and record.after_last(key):
            why.add("end")
        elif count.coverage.damaged_between(*record.gap(key)):
            why.add("damaged")
        else:
            return False
        return True

    if theirs is None:
        return why if explained(STATS_TOPIC) else None
    masks = (theirs.ascending_sent_mask_limbs, theirs.descending_sent_mask_limbs)
    wire_bytes = (int(theirs.ascending_wire_bytes), int(theirs.descending_wire_bytes))
    for d in (0, 1):
        sent = {i for i in range(NUM_LIMBS) if masks[d][i]}
        got = {i for i in range(NUM_LIMBS) if mine.sent_mask[d] >> i & 1}
        bytes_fit = mine.wire_bytes[d] == wire_bytes[d] if got == sent else mine.wire_bytes[d] < wire_bytes[d]
        if not got <= sent or not bytes_fit:
            return None
        if not all(explained((d, i)) for i in sent - got):
            return None
    return why


@dataclass(frozen=True)
class RejectionSpan:
    """The refused packets the bag holds and the rejections the bus reported, over the span of
    /bus/stats the bag holds; how many of the bus's a damaged chunk may have held (`excusable`),
    and how many of the recount's own refusals near one it set aside (`set_aside`)."""

    bag: int
    bus: int
    excusable: int = 0
    set_aside: int = 0

    @property
    def lost_to_damage(self) -> int:
        """How many of the bus's rejections the bag lacks that damaged chunks may have held: no
        more than the bus counted around them, and nothing explains one more in the bag than the
        bus counted."""
        return min(max(self.bus - self.bag, 0), self.excusable)

    @property
    def matches(self) -> bool:
        return self.bag + self.lost_to_damage == self.bus


DAMAGE_SLACK_STATS = 2  # stats either side of a damaged chunk's range: a refusal the recorder logged
# in it reaches the bus about when the recorder got it, but the step it is billed to may close a
# step or two later under load
# Refusals that follow from the window the recount rebuilds: the sim reports, slots and packets a
# damaged chunk took move it, so near one the recount may refuse what the bus took.
WINDOW_REASONS = frozenset({RejectReason.FUTURE_STEP, RejectReason.STALE_STEP, RejectReason.WRONG_EPISODE})


def rejections_in_span(count: Recount) -> RejectionSpan | None:
    """The RejectionSpan of the bag's /bus/stats; None without any. The bus bills each refusal to
    a step it has not yet closed, so the ones its stats report are those it received up to its
    last recorded stats and, of a recording that began late, after its first (whose total counts
    refusals the recording never saw: the bus's totals run from its start). The recorder hears
    each in about that order. A damaged chunk held what was logged in its time range, so the
    refusals it may have held are among those the bus reported from the last stats logged
    before that range to the first after it (DAMAGE_SLACK_STATS more each side), less the ones
    the bag holds there; a chunk of unknown range may have held any of the span's. There, the
    recount's refusals for its window (WINDOW_REASONS) are set aside: what the chunk took may
    have moved that window."""
    if not count.stats_at:
        return None
    (first_at, _, first), (last_at, _, last) = count.stats_at[0], count.stats_at[-1]
    began_late = int(first.episode) in count.began_late
    refused = [(i, why) for i, why in count.rejected_at if (not began_late or i > first_at) and i < last_at]
    start = int(first.total_rejected) - (0 if began_late else int(first.rejected_packets))
    bus = int(last.total_rejected) - start
    cov = count.coverage
    if cov.damaged_anywhere:
        kept = [i for i, why in refused if why not in WINDOW_REASONS]
        return RejectionSpan(len(kept), bus, bus, len(refused) - len(kept))
    logged = [m.log_time_ns for _, m, _ in count.stats_at]
    totals = [start, *(int(stats.total_rejected) for _, _, stats in count.stats_at)]  # totals[k + 1]: stats k's
    windows = []  # (lo, hi): the bus's rejections from totals[lo] to totals[hi] are near a damaged chunk
    for chunk_start, chunk_end in cov.damaged:
        # totals[b] is the last stats logged before the chunk's range, totals[a + 1] the first after it
        b, a = bisect_left(logged, chunk_start), bisect_right(logged, chunk_end)
        windows.append((max(b - DAMAGE_SLACK_STATS, 0), min(a + 1 + DAMAGE_SLACK_STATS, len(logged))))
    # the replay index each totals[k] was reported at (before the first: the span's own start)
    edges = [first_at if began_late else -1, *(i for i, _, _ in count.stats_at)]
    excusable, set_aside, reach = 0, 0, 0
    for lo, hi in sorted(windows):  # overlapping windows counted once
        lo = max(lo, reach)
        if hi > lo:
            near = [why for i, why in refused if edges[lo] < i < edges[hi]]
            doubtful = sum(why in WINDOW_REASONS for why in near)
            set_aside += doubtful
            excusable += max(totals[hi] - totals[lo] - (len(near) - doubtful), 0)  # what the bag lacks there, only there
            reach = hi
    return RejectionSpan(len(refused) - set_aside, bus, excusable, set_aside)


def _per_step_figures(steps: list[StepStats], last: BusStats | None) -> dict:
    """Bits per step (in all, per direction, per limb), their histogram and the budget check,
    over the steps the bag holds whole."""
    n = max(len(steps), 1)
    bits = mean_bits([s.bits for s in steps])
    sent = np.array([[[s.sent_mask[d] >> i & 1 for i in range(NUM_LIMBS)] for d in (0, 1)] for s in steps],
                    dtype=np.int64).reshape(-1, 2, NUM_LIMBS).sum(axis=0)
    budget = float(last.budget_bits_per_step) if last is not None else 0.0
    histogram = Counter(sum(s.bits) // BITS_PER_PACKET for s in steps)
    return {
        "bits_per_step": bits.total,
        "bits_up_per_step": bits.up,
        "bits_down_per_step": bits.down,
        "fraction_of_full": bits.fraction_of_full,
        "bits_per_step_per_limb": {
            "ascending": (sent[0] * BITS_PER_PACKET / n).round(2).tolist(),
            "descending": (sent[1] * BITS_PER_PACKET / n).round(2).tolist(),
        },
        "packets_per_step_histogram": {str(k): histogram[k] for k in sorted(histogram)},
        "budget_bits_per_step": budget,
        "within_budget": bool(budget <= 0 or bits.total <= budget),
    }


def _key_file(value: str) -> tuple[bytes, str]:
    try:
        return auth.parse_key(pathlib.Path(value).read_text(), value), value
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"{value}: {exc.strerror}") from None
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _options(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--key-file", type=_key_file, default=(None, None),
                    help="the run's bus key (hex) to check MACs with; default: BAG/bus.key, else "
                         "FLYCNS_BUS_KEY(_FILE)")


def summary_lines(report: dict, bag: pathlib.Path) -> list[str]:
    """What a person needs to know beside the JSON: whether MACs were checked, and what part
    of the run the bag holds."""
    if report["mac_checked"]:
        lines = [f"MACs checked with the key from {report['key_source']}"]
    else:
        why = " (the bus checked MACs: this audit cannot)" if report["bus_authenticated"] else ""
        lines = [f"warning: MACs NOT checked{why}: no key given (--key-file), none in {bag}/{auth.RUN_KEY_FILE}, "
                 f"none in {auth.KEY_ENV} or {auth.KEY_FILE_ENV}; a forged packet counts as genuine"]
    if report["truncated"]:
        how = "" if report["repaired"] else f" (read as it is; scripts/record --repair {bag} makes the file complete)"
        lines.append(f"warning: the recording is truncated ({report['truncated']}){how}")
    if report["index_unreadable"]:
        lines.append(f"warning: {report['index_unreadable']}: the MCAP reader cannot read this file's index, "
                     f"so it was read record by record (scripts/record --repair {bag} rebuilds it)")
    for d in report["damaged_chunks"]:
        lines.append(f"warning: {d['file']}: the chunk at byte {d['offset']} ({d['bytes']} bytes) {d['why']}: "
                     "its messages are missing from this audit")
    if report["orphaned_messages"]:
        lines.append(f"warning: {report['orphaned_messages']} later messages on channels defined only in a "
                     "damaged chunk are missing from this audit")
    if report["damaged_steps"]:
        lines.append(f"{report['damaged_steps']} steps that lost messages to a damaged chunk count as damaged, "
                     "not as mismatches, and are left out of the per-step figures")
    if report["rejections_lost_to_damage"]:
        lines.append(f"{report['rejections_lost_to_damage']} of the {report['stats_rejected_in_span']} rejections "
                     "/bus/stats reports over the span the bag holds are not in it: a damaged chunk in that span "
                     "may have held their packets, so the bag's count may fall short of the bus's (never exceed it)")
    if report["refusals_set_aside_near_damage"]:
        lines.append(f"{report['refusals_set_aside_near_damage']} packets this audit refused for their step or "
                     "episode near a damaged chunk are set aside: what the chunk took moves the window it rebuilds")
    if report["stats_before_mac"]:
        lines.append(f"error: {report['stats_before_mac']} /bus/stats messages have the layout BusStats had "
                     "before it carried a MAC: a bag recorded by an older version, which this audit cannot read")
    if report["forged_stats"] > report["stats_before_mac"]:
        how = "malformed or fail their MAC" if report["mac_checked"] else "malformed"
        lines.append(f"warning: {report['forged_stats'] - report['stats_before_mac']} /bus/stats messages are "
                     f"{how}: left out of the audit")
    if not report["stats_messages"]:
        lines.append("error: the bag holds no genuine /bus/stats: nothing to hold its packets against"
                     + (" (the wrong key?)" if report["mac_checked"] else ""))
    cut = []
    if report["began_after_start_of_episodes"]:
        cut.append(f"began after episode {', '.join(map(str, report['began_after_start_of_episodes']))} started")
    if report["ended_before_stop"]:
        cut.append("ended before the bus's STOP")
    if cut:
        lines.append(f"the recording {' and '.join(cut)}: {report['truncated_steps']} steps cut short by it "
                     f"({report['truncated_at_start']} at its start, {report['truncated_at_end']} at its end) "
                     "count as truncated, not as mismatches, and are left out of the per-step figures")
    return lines


def main(argv: list[str] | None = None) -> int:
    done = bag_command("audit", __doc__, lambda bag, args: audit(bag, *args.key_file), argv, _options)
    if done is None:
        return 2
    bag, report = done
    for line in summary_lines(report, bag):
        print(f"[audit] {line}", file=sys.stderr)
    return 0 if report["matches_bus_stats"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
