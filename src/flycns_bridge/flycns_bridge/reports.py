"""What a receiver has heard of one phase of the bus, and when it may go on.

A receiver cannot tell "not sent" from "not yet arrived", so every sender reports each step:
by its packet, or by an ack saying it sent none. A receiver goes on with a step once every
sender it waits for has reported, or (realtime) once the bus says the slot's deadline has
passed. The coordinator waits for the four limbs' ascending reports; a limb for the
coordinator's report on its own descending channel. Both keep what they hear per step: in
realtime a sender may report the next step before a lagging receiver is done with this one.
ROS-free, so the rule is tested without a graph.
"""
from __future__ import annotations

from typing import Any, Iterable


class ReportBook:
    """One receiver's reports of one phase, keyed by (sender, step)."""

    def __init__(self, senders: Iterable[int]) -> None:
        self.senders = tuple(senders)
        self.reset()

    def reset(self) -> None:
        """Forget everything (a new episode)."""
        self._packets: dict[tuple[int, int], Any] = {}
        self._silent: set[tuple[int, int]] = set()
        self._closed: set[int] = set()

    def packet(self, sender: int, step: int, packet: Any) -> None:
        self._packets[(sender, step)] = packet

    def silent(self, sender: int, step: int) -> None:
        """`sender` reports it sent nothing at `step` (or was refused by the hard cap)."""
        self._silent.add((sender, step))

    def slot_closed(self, step: int) -> None:
        """The bus closed the slot of `step` at its deadline (realtime)."""
        self._closed.add(step)

    def ready(self, step: int) -> bool:
        """Whether the receiver may go on with `step`: every sender reported, or the slot closed."""
        return step in self._closed or all(
            (s, step) in self._packets or (s, step) in self._silent for s in self.senders)

    def take(self, step: int) -> dict[int, Any]:
        """The packets to use at `step`, by sender, and forget everything up to it.

        A sender's packet of this step, or else its packet of the step before: one that came
        after the receiver had gone on (realtime, a deadline miss) is used now, as a real bus
        would; an older one is stale. Lockstep never has one (its receivers refuse packets
        older than their step)."""
        used = {}
        for sender in self.senders:
            for s in (step, step - 1):
                if (sender, s) in self._packets:
                    used[sender] = self._packets[(sender, s)]
                    break
        self._packets = {k: p for k, p in self._packets.items() if k[1] > step}
        self._silent = {k for k in self._silent if k[1] > step}
        self._closed = {s for s in self._closed if s > step}
        return used
