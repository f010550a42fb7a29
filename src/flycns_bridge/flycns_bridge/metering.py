"""Metering of the bus traffic: logical bits, packets and wire bytes per step and direction.

The bus node feeds it the raw bytes of every packet it sees on the eight bus topics;
`scripts/audit` feeds it the packets of a recorded bag. Both therefore count with the same rules:
  * a packet is counted only if flycns_bridge.admission admits it (the receivers' own rule);
    every refused one, undecodable bytes included, is counted as rejected, with its reason;
  * logical bits are 1028 per counted packet; wire bytes are the packet's serialized CDR size.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from . import wire
from .admission import ChannelAdmission, Window
from .bus_spec import BITS_PER_PACKET, FULL_BITS_PER_STEP, NUM_LIMBS, Direction
from .codec import RejectReason, Rejection
from .files import atomic_write


@dataclass
class StepStats:
    """The traffic of one control step."""

    episode: int
    step: int
    bits: list[int] = field(default_factory=lambda: [0, 0])  # [ascending, descending]
    packets: list[int] = field(default_factory=lambda: [0, 0])
    wire_bytes: list[int] = field(default_factory=lambda: [0, 0])
    sent_mask: list[int] = field(default_factory=lambda: [0, 0])  # bit i = limb i
    rejected: int = 0
    unauthenticated: int = 0  # of the rejected
    refused_over_budget: int = 0
    missed_deadline: int = 0


@dataclass
class Totals:
    steps: int = 0
    bits: list[int] = field(default_factory=lambda: [0, 0])
    packets: int = 0
    wire_bytes: int = 0
    rejected: int = 0
    unauthenticated: int = 0
    refused_over_budget: int = 0
    missed_deadline: int = 0

    @property
    def mean_bits_per_step(self) -> float:
        return (self.bits[0] + self.bits[1]) / self.steps if self.steps else 0.0


class BusMeter:
    """Counts packets into open steps, keyed by (episode, step), and closes steps into totals."""

    def __init__(self, packet_codec: wire.FlatCodec, key: bytes | None = None) -> None:
        self.open: dict[tuple[int, int], StepStats] = {}
        self.totals = Totals()
        self.reasons: Counter[str] = Counter()
        self.channels = {(d, i): ChannelAdmission(i, d, packet_codec, key) for d in Direction for i in range(NUM_LIMBS)}
        self._unassigned = StepStats(-1, -1)  # refusals that name no open step, billed to the next one closed

    def stats(self, episode: int, step: int) -> StepStats:
        # Not setdefault: that would build a StepStats for every packet of a step already open.
        s = self.open.get((episode, step))
        if s is None:
            s = self.open[episode, step] = StepStats(episode, step)
        return s

    def packet(self, raw: bytes, direction: Direction, limb: int, window: Window,
               late: Callable[[Any], bool] = lambda msg: False) -> tuple[Any, Rejection | None]:
        """Admit and count one packet seen on the topic of (`direction`, `limb`); return it
        (None if undecodable) and why it was refused (None: counted)."""
        msg, rejection = self.channels[(direction, limb)].admit(raw, window)
        if rejection is not None:
            self.reasons[rejection.reason.value] += 1
            # Bill the refusal to its step only if that step is open: a forged step number must
            # not open a step of its own.
            key = (int(msg.episode), int(msg.step)) if msg is not None else None
            s = self.open.get(key, self._unassigned)
            s.rejected += 1
            s.unauthenticated += int(rejection.reason is RejectReason.UNAUTHENTICATED)
            return msg, rejection
        s = self.stats(int(msg.episode), int(msg.step))
        d = int(direction)
        s.bits[d] += BITS_PER_PACKET
        s.packets[d] += 1
        s.wire_bytes[d] += len(raw)
        s.sent_mask[d] |= 1 << limb
        s.missed_deadline += int(late(msg))
        return msg, None

    def close(self, episode: int, step: int) -> StepStats:
        """Remove a step from the open set and add it to the totals."""
        s = self.open.pop((episode, step), None) or StepStats(episode, step)
        s.rejected += self._unassigned.rejected
        s.unauthenticated += self._unassigned.unauthenticated
        self._unassigned = StepStats(-1, -1)
        t = self.totals
        t.steps += 1
        for d in (0, 1):
            t.bits[d] += s.bits[d]
        t.packets += s.packets[0] + s.packets[1]
        t.wire_bytes += s.wire_bytes[0] + s.wire_bytes[1]
        t.rejected += s.rejected
        t.unauthenticated += s.unauthenticated
        t.refused_over_budget += s.refused_over_budget
        t.missed_deadline += s.missed_deadline
        return s

    def new_episode(self) -> None:
        for channel in self.channels.values():
            channel.reset()


@dataclass(frozen=True)
class MeanBits:
    """Logical bits per step, averaged over some steps."""

    total: float
    up: float  # ascending
    down: float  # descending
    fraction_of_full: float  # of FULL_BITS_PER_STEP, every packet of both directions


def mean_bits(bits: Any) -> MeanBits:
    """The MeanBits of steps whose bits are `bits`, one [ascending, descending] row per step
    (the run summary's and the audit's figures, one definition); zeros without a step."""
    bits = np.asarray(bits, dtype=np.int64).reshape(-1, 2)
    n = max(len(bits), 1)
    total = bits.sum() / n
    return MeanBits(float(total), float(bits[:, 0].sum() / n), float(bits[:, 1].sum() / n),
                    float(total / FULL_BITS_PER_STEP))


def stats_fields(s: StepStats, t: Totals, budget_bits_per_step: float, authenticated: bool,
                 foreign_publishers: int) -> dict[str, Any]:
    """The fields of the /bus/stats message of closed step `s`, with the run's totals `t`."""
    return dict(
        episode=s.episode, step=s.step,
        ascending_bits=s.bits[0], descending_bits=s.bits[1],
        ascending_packets=s.packets[0], descending_packets=s.packets[1],
        ascending_wire_bytes=s.wire_bytes[0], descending_wire_bytes=s.wire_bytes[1],
        ascending_sent_mask_limbs=[s.sent_mask[0] >> i & 1 for i in range(NUM_LIMBS)],
        descending_sent_mask_limbs=[s.sent_mask[1] >> i & 1 for i in range(NUM_LIMBS)],
        rejected_packets=s.rejected, unauthenticated_packets=s.unauthenticated,
        refused_over_budget=s.refused_over_budget, missed_deadline=s.missed_deadline,
        total_steps=t.steps, total_ascending_bits=t.bits[0], total_descending_bits=t.bits[1],
        total_packets=t.packets, total_wire_bytes=t.wire_bytes, total_rejected=t.rejected,
        total_unauthenticated=t.unauthenticated,
        total_refused_over_budget=t.refused_over_budget, total_missed_deadline=t.missed_deadline,
        mean_bits_per_step=t.mean_bits_per_step, budget_bits_per_step=budget_bits_per_step,
        authenticated=authenticated, foreign_publishers=foreign_publishers,
    )


def write_history(path: str, history: list[StepStats], reasons: Counter[str], close_times: list[float],
                  events: list[str] = ()) -> None:
    """The bus's per-step statistics file (npz), written atomically: one row per closed step."""
    arrays = {
        "episode": np.array([s.episode for s in history], np.int64),
        "step": np.array([s.step for s in history], np.int64),
        **{name: np.array([getattr(s, name) for s in history], np.int64).reshape(-1, 2)
           for name in ("bits", "packets", "wire_bytes", "sent_mask")},
        **{name: np.array([getattr(s, name) for s in history], np.int64)
           for name in ("rejected", "unauthenticated", "refused_over_budget", "missed_deadline")},
        "reasons": np.array(sorted(f"{k}={v}" for k, v in reasons.items())),
        "close_time": np.array(close_times),  # monotonic s at which each step closed
        "events": np.array(list(events), dtype=str),  # floods and foreign publishers, as logged
    }
    atomic_write(path, lambda f: np.savez(f, **arrays))
