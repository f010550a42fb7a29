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
from functools import lru_cache
from typing import Any, Mapping

from . import wire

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


def _tag(key: bytes, data: bytes) -> bytes:
    """The truncated HMAC-SHA256 of `data`. Callers join the slices of a message a MAC covers
    first: one join in C costs less than a Python-level update per slice."""
    h = _keyed(key).copy()
    h.update(data)
    return h.digest()[:MAC_BYTES]


@lru_cache(maxsize=256)
def _whole_spans(codec: wire.FlatCodec, body: int) -> tuple[slice, slice, slice]:
    """Where a control or data message's bytes before its tag, its tag and the bytes after it
    lie, for the layout whose body starts at `body`."""
    layout = codec.layout(body)
    a, b = layout.spans["mac"]
    return slice(4, a), slice(a, b), slice(b, layout.size)


def _whole_mac(codec: wire.FlatCodec, raw: bytes, body: int, key: bytes) -> tuple[bytes, slice]:
    """The MAC of a control or data message and where its tag goes. It covers every byte but
    the encapsulation header and any trailing padding (the transport may rewrite both: Fast DDS
    pads a payload to a multiple of 4 and says so in the header's options), the tag read as
    zeros, so a forged or edited slot, ack, state or command fails it."""
    before, tag, after = _whole_spans(codec, body)
    return _tag(key, raw[before] + _NO_MAC + raw[after]), tag


_PACKET_HEAD = ("episode", "step", "limb", "direction", "metadata")  # the freshness a packet's MAC binds


@lru_cache(maxsize=256)
def _packet_spans(codec: wire.FlatCodec, body: int) -> tuple[slice, slice, slice]:
    """Where a packet's freshness fields (contiguous in CDR), its payload and its tag lie."""
    spans = codec.layout(body).spans
    head = [spans[name] for name in _PACKET_HEAD]
    if any(left[1] != right[0] for left, right in zip(head, head[1:])):
        raise TypeError(f"{codec.name}: the fields {_PACKET_HEAD} are not contiguous")
    return slice(head[0][0], head[-1][1]), slice(*spans["payload"]), slice(*spans["mac"])


def _packet_mac(codec: wire.FlatCodec, raw: bytes, body: int, key: bytes) -> tuple[bytes, slice]:
    """The MAC of a packet and where its tag goes. It covers the packet's freshness and logical
    content as little-endian bytes, as they lie in its CDR: episode and step (uint32), limb,
    direction and metadata (uint8), then the 32 float32 of its payload."""
    head, payload, tag = _packet_spans(codec, body)
    return _tag(key, raw[head] + raw[payload]), tag


def sign_raw(codec: wire.FlatCodec, raw: bytes, key: bytes | None) -> bytes:
    """A serialized control or data message (slot, ack, state, command) with its `mac` set
    (unchanged without a key)."""
    if key is None:
        return raw
    mac, at = _whole_mac(codec, raw, wire.body_start(raw), key)
    return raw[:at.start] + mac + raw[at.stop:]


def verify_raw(codec: wire.FlatCodec, raw: bytes, key: bytes) -> bool:
    """Whether a control or data message's `mac` verifies (`raw` passed check_frame)."""
    mac, at = _whole_mac(codec, raw, wire.body_start(raw), key)
    return hmac.compare_digest(mac, raw[at])


class MacMismatch(ValueError):
    """A control or data message whose MAC does not verify under the run's key."""


def open_signed(codec: wire.FlatCodec, raw: bytes, key: bytes | None) -> Any:
    """The control or data message in `raw`, taken as every reader takes one (the nodes'
    subscriptions, the recorder's slots, the audit): exactly one message of the codec's type,
    else wire.WireError, and with `key`, one whose MAC verifies, else MacMismatch."""
    end = codec.check_frame(raw)
    if key is not None and not verify_raw(codec, raw, key):
        raise MacMismatch("its MAC does not verify")
    return codec.deserialize(raw, end)


def sign_packet(codec: wire.FlatCodec, raw: bytes, key: bytes | None) -> bytes:
    """A serialized BusPacket with its `mac` set (unchanged without a key): signed on its bytes,
    as a receiver checks it."""
    if key is None:
        return raw
    mac, at = _packet_mac(codec, raw, wire.body_start(raw), key)
    return raw[:at.start] + mac + raw[at.stop:]


def verify_packet(codec: wire.FlatCodec, raw: bytes, body: int, key: bytes) -> bool:
    """Whether a BusPacket's `mac` verifies (`raw` passed check_frame, which returned `body`)."""
    mac, at = _packet_mac(codec, raw, body, key)
    return hmac.compare_digest(mac, raw[at])


def packet_carries_mac(codec: wire.FlatCodec, raw: bytes, body: int) -> bool:
    """Whether a packet's sender set a MAC at all (to tell a keyless node from a forger)."""
    return raw[_packet_spans(codec, body)[2]] != _NO_MAC
