"""Packet authentication in the manner of AUTOSAR SecOC on CAN: each packet carries a MAC over
its logical content and its freshness, truncated to MAC_BYTES, keyed by a per-run secret.

DDS Security is not in the pip-installed ROS wheels; on a full ROS install SROS2 (signed
participants, encrypted topics) is the standard answer and can sit underneath this. The MAC binds
a packet to its episode, step, limb and direction, so a forged packet, or a genuine one replayed on
another channel or at another step, fails it. It is transport, like the header: it counts no
logical bits, and it adds MAC_BYTES to each packet on the wire.

The key never goes on a topic or a parameter (both are visible to any ROS tool): a node reads it
from its environment, FLYCNS_BUS_KEY (hex) or FLYCNS_BUS_KEY_FILE (a file holding the hex). The
launcher draws a fresh key per run and hands it to its child processes that way.
"""
from __future__ import annotations

import hashlib
import hmac
import os
import pathlib
import secrets
import struct
from functools import lru_cache
from typing import Any, Mapping

import numpy as np

MAC_BYTES = 8  # 64 bits: SecOC's usual truncation for CAN FD
KEY_BYTES = 32
KEY_ENV = "FLYCNS_BUS_KEY"
KEY_FILE_ENV = "FLYCNS_BUS_KEY_FILE"
# A finished run's key is no secret any more (the next run draws a new one), and an audit needs it
# to tell genuine packets from forged ones: the launcher leaves it beside the run's bag.
RUN_KEY_FILE = "bus.key"
_NO_MAC = bytes(MAC_BYTES)


def new_key() -> bytes:
    return secrets.token_bytes(KEY_BYTES)


def parse_key(text: str, source: str) -> bytes:
    try:
        key = bytes.fromhex(text.strip())
    except ValueError:
        raise ValueError(f"{source}: the bus key is not hex") from None
    if len(key) < 16:
        raise ValueError(f"{source}: the bus key has {len(key)} bytes; use at least 16 (new_key gives {KEY_BYTES})")
    return key


def key_from_env(env: Mapping[str, str] = os.environ) -> bytes | None:
    """The run's key from FLYCNS_BUS_KEY or FLYCNS_BUS_KEY_FILE; None when neither is set."""
    if env.get(KEY_ENV):
        return parse_key(env[KEY_ENV], KEY_ENV)
    if env.get(KEY_FILE_ENV):
        path = pathlib.Path(env[KEY_FILE_ENV])
        try:
            text = path.read_text()
        except OSError as exc:
            raise ValueError(f"{KEY_FILE_ENV}={path}: {exc.strerror}") from None
        return parse_key(text, str(path))
    return None


def finished_run_key(folder: str | pathlib.Path) -> bytes | None:
    """The key a finished run left in `folder` (a bag or run folder), if any."""
    path = pathlib.Path(folder) / RUN_KEY_FILE
    return parse_key(path.read_text(), str(path)) if path.is_file() else None


@lru_cache(maxsize=8)
def _keyed(key: bytes) -> hmac.HMAC:
    """HMAC-SHA256 with `key` already absorbed. Every MAC of a run is under one key, so each one
    copies this state instead of building a fresh HMAC (hmac.new fetches the digest and hashes
    both key pads again each time): the tag is the same, bit for bit, for less work per message
    on the control loop's path (several MACs per node per step)."""
    return hmac.new(key, digestmod=hashlib.sha256)


def _tag(key: bytes, *parts: Any) -> bytes:
    """The truncated HMAC-SHA256 of the concatenation of `parts` (bytes or memoryviews: fed one
    after the other, so a caller need not join slices of a message into a new bytes object)."""
    h = _keyed(key).copy()
    for part in parts:
        h.update(part)
    return h.digest()[:MAC_BYTES]


def mac_of_bytes(key: bytes, head: Any, payload: Any) -> bytes:
    """The truncated MAC of a packet's freshness and content as little-endian bytes: `head` is
    episode and step (uint32), limb, direction and metadata (uint8), `payload` the 32 float32.
    These are the packet's CDR bytes, so a receiver checks a MAC without decoding the packet
    (either may be a memoryview into the received bytes)."""
    return _tag(key, head, payload)


def mac(key: bytes, episode: int, step: int, limb: int, direction: int, metadata: int, payload: Any) -> bytes:
    """The truncated MAC of one packet's logical content and freshness."""
    head = struct.pack("<IIBBB", episode, step, limb, direction, metadata)
    return mac_of_bytes(key, head, np.ascontiguousarray(payload, dtype="<f4").tobytes())


def _packet_mac(key: bytes, msg: Any) -> bytes:
    return mac(key, int(msg.episode), int(msg.step), int(msg.limb), int(msg.direction), int(msg.metadata),
               msg.payload)


def sign(msg: Any, key: bytes | None) -> Any:
    """Set the MAC of a filled packet (left zero when the bus runs without a key)."""
    if key is not None:
        msg.mac = np.frombuffer(_packet_mac(key, msg), np.uint8).copy()
    return msg


def _signed_parts(codec: Any, raw: bytes) -> tuple[tuple[Any, bytes, Any], int, int]:
    """The bytes a control message's MAC covers, in three parts (before the tag, the tag zeroed,
    after it), and where the tag sits. Not the 4-byte encapsulation header nor trailing padding:
    the transport may rewrite both (Fast DDS pads a payload to a multiple of 4 and says so in the
    header's options). The parts are views into `raw`, hashed in turn (as their concatenation)."""
    end = 16 + struct.unpack_from("<I", raw, 12)[0]  # the body starts after the frame_id
    phase = (end - 4) % 8
    start, stop = codec._spans(phase)["mac"]
    size = end + codec._body(phase).size
    a, b = end + start, end + stop
    view = memoryview(raw)
    return (view[4:a], _NO_MAC, view[b:size]), a, b


def sign_raw(codec: Any, raw: bytes, key: bytes | None) -> bytes:
    """A control message (slot, ack) with its `mac` field set to the MAC of all its other bytes,
    stamp included, so a forged or edited slot or ack fails it."""
    if key is None:
        return raw
    parts, a, b = _signed_parts(codec, raw)
    return raw[:a] + _tag(key, *parts) + raw[b:]


def verify_raw(codec: Any, raw: bytes, key: bytes) -> bool:
    """Whether a control message's `mac` is the MAC of its other bytes (`raw` passed check_frame)."""
    parts, a, b = _signed_parts(codec, raw)
    return hmac.compare_digest(_tag(key, *parts), raw[a:b])


def verify_bytes(key: bytes, head: bytes, payload: bytes, tag: bytes) -> bool:
    return hmac.compare_digest(mac_of_bytes(key, head, payload), tag)


def carries_mac(tag: bytes) -> bool:
    """Whether a packet's sender set a MAC at all (to tell a keyless node from a forger)."""
    return tag != _NO_MAC
