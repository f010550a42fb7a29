"""The packet codec: flycns_msgs/BusPacket <-> payload vectors, validation and bit counting.

Pure Python: it reads and writes message fields by name, so it imports without ROS and the
tests drive it with any object that has the fields. The ROS nodes pass the real message class.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Any, Callable, Sequence

import numpy as np

from .bus_spec import (
    BITS_PER_PACKET,
    METADATA_BITS,
    NUM_LIMBS,
    PAYLOAD_FLOATS,
    Direction,
    sequence_bits,
)


class RejectReason(str, Enum):
    """Why the bus refused a packet; the value is the counter name in logs and statistics."""

    PAYLOAD_LENGTH = "payload_length"
    NON_FINITE = "non_finite_payload"
    METADATA_HIGH_BITS = "metadata_high_bits"
    LIMB_OUT_OF_RANGE = "limb_out_of_range"
    LIMB_MISMATCH = "limb_mismatch"
    DIRECTION_MISMATCH = "direction_mismatch"
    SEQUENCE_MISMATCH = "sequence_mismatch"
    STALE_STEP = "stale_step"
    DUPLICATE_STEP = "duplicate_step"
    FUTURE_STEP = "future_step"
    WRONG_EPISODE = "wrong_episode"
    MALFORMED = "malformed"  # bytes that are not exactly one BusPacket
    UNAUTHENTICATED = "unauthenticated"  # the MAC does not verify under the run's key


@dataclass(frozen=True)
class Rejection:
    reason: RejectReason
    detail: str

    def __str__(self) -> str:
        return f"{self.reason.value}: {self.detail}"


@dataclass(frozen=True)
class Packet:
    """A decoded packet: transport fields plus the logical payload and metadata."""

    episode: int
    step: int
    limb: int
    direction: Direction
    metadata: int
    payload: np.ndarray  # float32, shape (32,)


def logical_bits(num_packets: int | np.ndarray) -> int | np.ndarray:
    """Budgeted bits of `num_packets` packets (1028 each); headers are transport, not counted."""
    return num_packets * BITS_PER_PACKET


def encode(
    msg_factory: Callable[[], Any],
    payload: Sequence[float] | np.ndarray,
    *,
    episode: int,
    step: int,
    limb: int,
    direction: Direction,
) -> Any:
    """Fill a new BusPacket (made by `msg_factory`) with a 32-float payload.

    The metadata nibble is the step's 4-bit sequence number (bus_spec.sequence_bits).
    Raises ValueError for a payload that `validate` would reject, so a sender never emits one.
    """
    vec = np.asarray(_to_numpy(payload), dtype=np.float32).reshape(-1)
    problem = _check_payload(vec)
    if problem is not None:
        raise ValueError(f"refusing to encode packet: {problem}")
    if not 0 <= limb < NUM_LIMBS:
        raise ValueError(f"refusing to encode packet: limb {limb} outside 0..{NUM_LIMBS - 1}")
    msg = msg_factory()
    msg.episode = int(episode)
    msg.step = int(step)
    msg.limb = int(limb)
    msg.direction = int(direction)
    msg.metadata = sequence_bits(int(step))
    msg.payload = vec  # rosidl float32[32] fields accept a float32 numpy array as is
    return msg


def decode(msg: Any) -> Packet:
    """Read a packet's fields; call `validate` first, decode does not check them."""
    return Packet(
        episode=int(msg.episode),
        step=int(msg.step),
        limb=int(msg.limb),
        direction=Direction(int(msg.direction)),
        metadata=int(msg.metadata),
        payload=np.asarray(msg.payload, dtype=np.float32).reshape(-1).copy(),
    )


def validate(
    msg: Any,
    *,
    expected_limb: int | None = None,
    expected_direction: Direction | None = None,
) -> Rejection | None:
    """Check a received packet; return why it must be refused, or None if it is well formed.

    Checks, in order: payload length, finite payload, metadata high bits, limb range, limb and
    direction against the topic the packet came in on, and the sequence nibble against the step.
    Freshness (episode, stale, future or duplicate step) needs the receiver's view: see
    flycns_bridge.admission, the one place both checks are made.
    """
    vec = np.asarray(msg.payload, dtype=np.float32).reshape(-1)
    problem = _check_payload(vec)
    if problem is not None:
        return problem
    metadata = int(msg.metadata)
    if metadata >> METADATA_BITS:
        return Rejection(
            RejectReason.METADATA_HIGH_BITS,
            f"metadata 0x{metadata:02x} uses bits above the low {METADATA_BITS}",
        )
    limb = int(msg.limb)
    if not 0 <= limb < NUM_LIMBS:
        return Rejection(RejectReason.LIMB_OUT_OF_RANGE, f"limb {limb} outside 0..{NUM_LIMBS - 1}")
    if expected_limb is not None and limb != expected_limb:
        return Rejection(
            RejectReason.LIMB_MISMATCH, f"limb {limb} on the topic of limb {expected_limb}"
        )
    direction = int(msg.direction)
    if expected_direction is not None and direction != int(expected_direction):
        return Rejection(
            RejectReason.DIRECTION_MISMATCH,
            f"direction {direction} on a {Direction(int(expected_direction)).name.lower()} topic",
        )
    if metadata != sequence_bits(int(msg.step)):
        return Rejection(
            RejectReason.SEQUENCE_MISMATCH,
            f"sequence nibble {metadata} does not match step {int(msg.step)}",
        )
    return None


def _check_payload(vec: np.ndarray) -> Rejection | None:
    if vec.size != PAYLOAD_FLOATS:
        return Rejection(
            RejectReason.PAYLOAD_LENGTH, f"payload has {vec.size} floats, expected {PAYLOAD_FLOATS}"
        )
    if not np.isfinite(vec).all():
        bad = ~np.isfinite(vec)
        first = int(np.flatnonzero(bad)[0])
        return Rejection(
            RejectReason.NON_FINITE,
            f"{int(bad.sum())} non-finite value(s), first at index {first} ({vec[first]})",
        )
    return None


def _to_numpy(payload: Any) -> np.ndarray:
    if hasattr(payload, "detach"):  # a torch tensor, without importing torch here
        payload = payload.detach().cpu().numpy()
    return np.asarray(payload)

