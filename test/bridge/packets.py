"""BusPackets as raw CDR without ROS: a codec read from the .msg file itself, and packet bytes."""
import pathlib
from types import SimpleNamespace

import numpy as np

from flycns_bridge import auth, codec, wire
from flycns_bridge.bus_spec import Direction

MSG = pathlib.Path(__file__).resolve().parents[2] / "src" / "flycns_msgs" / "msg" / "BusPacket.msg"


class _BusPacketFields:
    """What the generated BusPacket class tells wire.FlatCodec, read from BusPacket.msg."""

    __name__ = "BusPacket"

    @staticmethod
    def get_fields_and_field_types() -> dict[str, str]:
        fields = {}
        for line in MSG.read_text().splitlines():
            words = line.split("#")[0].split()
            if len(words) == 2 and "=" not in words[1]:  # "type name", not a constant
                ros_type = {"std_msgs/Header": "std_msgs/Header", "float32": "float"}.get(words[0], words[0])
                fields[words[1]] = ros_type.replace("float32[", "float[")
        return fields


PACKETS = wire.FlatCodec(_BusPacketFields)


def packet(step: int, limb: int = 0, direction: Direction = Direction.ASCENDING, episode: int = 0,
           payload=None, key: bytes | None = None, stamp_ns: int = 0) -> SimpleNamespace:
    """A packet as a message; with `key`, carrying the MAC a node's publisher gives it (auth.sign_packet)."""
    msg = codec.encode(PACKETS.new, np.zeros(32) if payload is None else payload, episode=episode, step=step,
                       limb=limb, direction=direction)
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    return msg if key is None else PACKETS.deserialize(auth.sign_packet(PACKETS, PACKETS.serialize(msg), key))


def raw(step: int, limb: int = 0, direction: Direction = Direction.ASCENDING, **kw) -> bytes:
    return PACKETS.serialize(packet(step, limb, direction, **kw))
