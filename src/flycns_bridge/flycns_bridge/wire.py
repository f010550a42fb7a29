"""The CDR wire format of the control-loop messages, for raw publish and subscribe.

rclpy converts every received message into Python objects field by field, and every sent one
back; taking a BusPacket as raw bytes and unpacking it here costs about 13 us less CPU
(scripts/bench_dds). The control-loop messages are flat (a std_msgs/Header,
then fixed-size fields), so their CDR is a fixed struct layout after the header's frame_id.
This module reads that layout from the generated message class (the .msg stays the one
definition) and packs and unpacks it with `struct`; the bytes on the wire are the ones rclpy
would write, so `ros2 topic echo`, bags and every other reader see ordinary messages.

Encoding: XCDR1 little endian (encapsulation 00 01 00 00), each primitive aligned to its size
(8 at most) counted from the end of the 4-byte encapsulation header, strings as a uint32 length
(with the NUL) and the bytes, fixed arrays without a length. Padding bytes are written as zero.

Messages come out as `types.SimpleNamespace` with the message's field names (arrays as numpy
arrays, header.stamp.sec/.nanosec, header.frame_id), so the codec, the agents and the tests
treat them like the generated classes.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from functools import lru_cache, partial
from types import SimpleNamespace
from typing import Any

import numpy as np

_ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR_LE, no options
_PRIMITIVES = {  # ROS type -> (struct code, numpy dtype)
    "boolean": ("?", np.bool_), "uint8": ("B", np.uint8), "int8": ("b", np.int8), "uint16": ("H", np.uint16),
    "int16": ("h", np.int16), "uint32": ("I", np.uint32), "int32": ("i", np.int32), "uint64": ("Q", np.uint64),
    "int64": ("q", np.int64), "float": ("f", np.float32), "double": ("d", np.float64),
}
_TIME = "builtin_interfaces/Time"  # int32 sec, uint32 nanosec
_STAMP = struct.Struct("<iI")  # header.stamp, after the encapsulation header
_FRAME_LENGTH = struct.Struct("<I")  # header.frame_id's length (its NUL included), after the stamp
# Our nodes send an empty frame_id; a longer one is room for a foreign writer to bloat each message.
MAX_FRAME_ID_BYTES = 64
CDR_PADDING = 4  # a serialized payload may end in up to 3 zero bytes that pad it to a multiple of 4


class WireError(ValueError):
    """Bytes that are not a well-formed message of the expected type."""


@dataclass(frozen=True)
class Layout:
    """Where the fields of one message type lie in its bytes, for one frame_id length: every
    offset counts from the first byte (the encapsulation header)."""

    size: int  # where the fields after the frame_id end: the message's length before any CDR padding
    spans: dict[str, tuple[int, int]]  # each field's (start, end)
    packer: struct.Struct  # every field, from where the fields after the frame_id start (serialize)
    # deserialize: one Struct of the scalars and Times alone (an array's bytes are skipped like
    # padding), and per field (name, at, count, dtypes, is_time): a scalar or Time's values start
    # at index `at` of that Struct's output; an array (count, (wire dtype, dtype)) at offset `at`.
    reader: struct.Struct
    reads: tuple[tuple[str, int, int | None, tuple[np.dtype, np.dtype] | None, bool], ...]


class FlatCodec:
    """(De)serializer of one message type: a std_msgs/Header, then primitives, fixed arrays and Times."""

    def __init__(self, msg_type: Any) -> None:
        fields = list(msg_type.get_fields_and_field_types().items())
        if not fields or fields[0] != ("header", "std_msgs/Header"):
            raise TypeError(f"{msg_type.__name__}: a flat message starts with std_msgs/Header header")
        self.name = msg_type.__name__
        # (name, code, dtype, count or None for a scalar, is_time)
        self._fields: list[tuple[str, str, Any, int | None, bool]] = []
        for name, ros_type in fields[1:]:
            if ros_type == _TIME:
                self._fields.append((name, "iI", None, None, True))
                continue
            base, _, rest = ros_type.partition("[")
            if base not in _PRIMITIVES or (rest and not rest[:-1].isdigit()):
                raise TypeError(f"{self.name}.{name}: {ros_type} is not a primitive or fixed array")
            code, dtype = _PRIMITIVES[base]
            self._fields.append((name, code, dtype, int(rest[:-1]) if rest else None, False))
        self._layouts: dict[int, Layout] = {}
        # Each field's zero for `new`: a scalar's is an immutable Python number, made once; an
        # array or a Time is made afresh for each message.
        self._zeros = [(name, partial(SimpleNamespace, sec=0, nanosec=0) if is_time
                        else dtype(0).item() if count is None else partial(np.zeros, count, dtype))
                       for name, _, dtype, count, is_time in self._fields]

    def layout(self, body: int) -> Layout:
        """The layout of a message whose fields after the frame_id start at `body` (16 + the
        frame_id's length with its NUL: what check_frame returns). Worked out once per length."""
        found = self._layouts.get(body)
        if found is None:
            found = self._layouts[body] = self._layout(body)
        return found

    def _layout(self, body: int) -> Layout:
        packed, scalars, spans, reads = ["<"], ["<"], {}, []
        offset, index = body, 0  # offsets from the start of the bytes; alignment counts from 4
        for name, code, dtype, count, is_time in self._fields:
            item = 8 if is_time else struct.calcsize("<" + code)
            pad = -(offset - 4) % (4 if is_time else item)
            offset += pad
            width = item * (count or 1)
            spans[name] = (offset, offset + width)
            packed.append("x" * pad + (code if is_time else f"{count or 1}{code}"))
            if count is None:
                scalars.append("x" * pad + code)
                reads.append((name, index, None, None, is_time))
                index += 2 if is_time else 1
            else:
                # Bools are read as bytes and converted (any nonzero byte is true, as for struct's '?').
                wire_dtype = np.dtype(np.uint8 if dtype is np.bool_ else dtype).newbyteorder("<")
                scalars.append("x" * (pad + width))
                reads.append((name, offset, count, (wire_dtype, np.dtype(dtype)), False))
            offset += width
        packer, reader = struct.Struct("".join(packed)), struct.Struct("".join(scalars))
        return Layout(body + packer.size, spans, packer, reader, tuple(reads))

    def new(self) -> SimpleNamespace:
        """A message with every field zero (what the generated class's constructor gives)."""
        return SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(sec=0, nanosec=0), frame_id=""),
                               **{name: zero() if callable(zero) else zero for name, zero in self._zeros})

    def serialize(self, msg: Any) -> bytes:
        frame = msg.header.frame_id.encode() + b"\x00"
        values: list[Any] = []
        for name, _, _, count, is_time in self._fields:
            value = getattr(msg, name)
            if is_time:
                values += (value.sec, value.nanosec)
            elif count is None:
                values.append(value)
            else:
                items = np.asarray(value).reshape(-1).tolist()
                if len(items) != count:
                    raise WireError(f"{self.name}.{name}: {len(items)} values, the message has {count}")
                values += items
        head = struct.pack("<iII", msg.header.stamp.sec, msg.header.stamp.nanosec, len(frame))
        try:
            body = self.layout(16 + len(frame)).packer.pack(*values)
        except struct.error as exc:
            raise WireError(f"{self.name}: {exc}") from None
        return _ENCAPSULATION + head + frame + body

    def check_frame(self, raw: bytes) -> int:
        """Raise WireError unless `raw` is exactly one message of this type (a bounded frame_id,
        the full body, nothing but zero CDR padding after it); return where the body starts."""
        if len(raw) < 17 or raw[:2] != _ENCAPSULATION[:2]:
            raise WireError(f"{self.name}: {len(raw)} bytes without a little-endian CDR header")
        end = body_start(raw)
        length = end - 16
        if length > MAX_FRAME_ID_BYTES + 1:
            raise WireError(f"{self.name}: header frame_id of {length - 1} bytes, at most {MAX_FRAME_ID_BYTES}")
        if length == 0 or end > len(raw) or raw[end - 1] != 0:
            raise WireError(f"{self.name}: bad header frame_id (length {length}, {len(raw)} bytes)")
        size = self.layout(end).size
        if len(raw) < size:
            raise WireError(f"{self.name}: {len(raw)} bytes, the message needs {size}")
        extra = raw[size:]
        if len(extra) > -(size - 4) % CDR_PADDING or extra.strip(b"\x00"):
            raise WireError(f"{self.name}: {len(raw)} bytes, {len(extra)} after the message's {size}")
        return end

    def deserialize(self, raw: bytes, end: int | None = None) -> SimpleNamespace:
        """The message in `raw`; `end` is what check_frame returned, if the caller already checked."""
        end = self.check_frame(raw) if end is None else end
        layout = self.layout(end)
        values = layout.reader.unpack_from(raw, end)
        sec, nanosec = _STAMP.unpack_from(raw, 4)
        msg = SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nanosec),
                                                     frame_id=raw[16:end - 1].decode(errors="replace")))
        for name, at, count, dtypes, is_time in layout.reads:
            if dtypes is not None:
                # An array straight from its bytes (a writable copy in native order): a payload
                # never becomes a tuple of Python floats on its way into numpy.
                value: Any = np.frombuffer(raw, dtypes[0], count, at).astype(dtypes[1])
            elif is_time:
                value = SimpleNamespace(sec=values[at], nanosec=values[at + 1])
            else:
                value = values[at]
            setattr(msg, name, value)
        return msg


def body_start(raw: bytes) -> int:
    """Where the fields after the header start in a message's bytes: after its frame_id."""
    return 16 + _FRAME_LENGTH.unpack_from(raw, 12)[0]


@lru_cache(maxsize=None)
def codec(msg_type: Any) -> FlatCodec:
    """The cached codec of a flat message class (flycns_msgs' control-loop messages)."""
    return FlatCodec(msg_type)
