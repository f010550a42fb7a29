"""The one definition of a valid packet, shared by the receivers (limb, coordinator), the bus
meter and the audit.

A packet on channel (limb, direction) is admitted only if, in this order (the cheapest refusals
first, so a flood of garbage costs each reader little):
  1. its bytes are exactly one BusPacket: exact size, no trailing bytes, a bounded frame_id
     (flycns_bridge.wire)                                                        -> malformed
  2. its MAC verifies under the run's key, when the graph has one (flycns_bridge.auth)
                                                                                 -> unauthenticated
  3. its logical content is valid (codec.validate): 32 finite floats, metadata, limb and
     direction of the topic, sequence nibble                                     -> their reasons
  4. it is fresh: the reader's episode, no older than `oldest`, no newer than `newest`, and
     after the last packet admitted on the channel              -> wrong_episode, stale, future, duplicate
Only an admitted packet moves the channel's last step, so a refused one, a forged packet from
the future included, never shifts the reader's view of the channel.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from . import auth, codec, wire
from .bus_spec import Direction
from .codec import RejectReason, Rejection


@dataclass(frozen=True)
class Window:
    """Which packets a reader takes now: its episode (None: any) and the steps it accepts."""

    episode: int | None
    oldest: int | None = None
    newest: int | None = None


def receiver_window(episode: int | None, step: int | None, late_steps: int) -> Window:
    """A receiver at `step` takes that step's packet, one step ahead (its sender may be a step
    ahead of it) and, in realtime, `late_steps` behind (a packet that missed its slot)."""
    if step is None:
        return Window(episode)
    return Window(episode, step - late_steps, step + 1)


class ChannelAdmission:
    """Admits the packets of one channel for one reader, remembering the last one admitted."""

    def __init__(self, limb: int, direction: Direction, packet_codec: wire.FlatCodec, key: bytes | None) -> None:
        self.limb, self.direction, self.codec, self.key = limb, direction, packet_codec, key
        self._last: tuple[int, int] | None = None

    def reset(self) -> None:
        self._last = None

    def admit(self, raw: bytes, window: Window) -> tuple[Any, Rejection | None]:
        """The decoded packet (None if refused before decoding) and why it was refused (None: admitted)."""
        try:
            end = self.codec.check_frame(raw)
        except wire.WireError as exc:
            return None, Rejection(RejectReason.MALFORMED, str(exc))
        # On the raw bytes: a forgery is refused without the cost of decoding it.
        if self.key is not None and not auth.verify_packet(self.codec, raw, end, self.key):
            why = "its MAC does not verify" if auth.packet_carries_mac(self.codec, raw, end) \
                else "it carries no MAC (a node without the run's key?)"
            return None, Rejection(RejectReason.UNAUTHENTICATED, why)
        msg = self.codec.deserialize(raw, end)
        rejection = self._check(msg, window)
        if rejection is None:
            self._last = (int(msg.episode), int(msg.step))
        return msg, rejection

    def _check(self, msg: Any, window: Window) -> Rejection | None:
        rejection = codec.validate(msg, expected_limb=self.limb, expected_direction=self.direction)
        if rejection is not None:
            return rejection
        episode, step = int(msg.episode), int(msg.step)
        if window.episode is not None and episode != window.episode:
            return Rejection(RejectReason.WRONG_EPISODE, f"episode {episode} while running {window.episode}")
        if window.oldest is not None and step < window.oldest:
            return Rejection(RejectReason.STALE_STEP, f"step {step}, the oldest taken now is {window.oldest}")
        if window.newest is not None and step > window.newest:
            return Rejection(RejectReason.FUTURE_STEP, f"step {step}, the newest taken now is {window.newest}")
        if self._last is not None and self._last[0] == episode:
            if step == self._last[1]:
                return Rejection(RejectReason.DUPLICATE_STEP, f"step {step} already received")
            if step < self._last[1]:
                return Rejection(RejectReason.STALE_STEP, f"step {step} after step {self._last[1]}")
        return None
