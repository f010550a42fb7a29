"""The bus's optional hard budget cap, as a token bucket per sending channel.

The soft budget of the paper is learned (the Lagrangian keeps the mean under B); the hard
cap is what a real bus with a fixed bandwidth would impose on top. Each of the 8 channels
(4 limbs x 2 directions) accrues an equal share B/8 of the per-step budget every step, up to
a burst of `BURST_STEPS` steps' worth; a send needs a full packet's worth of tokens.
Every sender applies it to itself, so no central arbiter sits in the control loop.
"""
from __future__ import annotations

from .bus_spec import BITS_PER_PACKET, NUM_LIMBS

CHANNELS = 2 * NUM_LIMBS
BURST_STEPS = 8


class ChannelBudget:
    """Admission of one channel's sends; `total_bits_per_step` <= 0 means no cap."""

    def __init__(self, total_bits_per_step: float, channels: int = CHANNELS) -> None:
        self.share = total_bits_per_step / channels
        self.reset()

    @property
    def enabled(self) -> bool:
        return self.share > 0

    def reset(self) -> None:
        # Start full, so an episode can open with its first packets.
        self.tokens = max(self.share * BURST_STEPS, BITS_PER_PACKET) if self.enabled else 0.0

    def admit(self, wants_to_send: bool) -> bool:
        """Advance one step; True if the channel may send this step."""
        if not self.enabled:
            return wants_to_send
        self.tokens = min(self.tokens + self.share, max(self.share * BURST_STEPS, BITS_PER_PACKET))
        if wants_to_send and self.tokens >= BITS_PER_PACKET:
            self.tokens -= BITS_PER_PACKET
            return True
        return False
