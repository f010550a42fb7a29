"""The raw CDR codec without ROS (test/ros/test_ros_wire.py compares it with rclpy): what a
decoded message's arrays are, and fresh zeros from `new`."""
import numpy as np
import pytest
from packets import PACKETS, packet

from flycns_bridge.bus_spec import Direction


@pytest.mark.parametrize("frame_len", range(9))  # every alignment phase of the fields after frame_id
def test_arrays_decode_to_writable_copies_of_their_exact_bytes(frame_len):
    msg = packet(9, 1, Direction.DESCENDING, episode=2)
    msg.header.frame_id = "f" * frame_len
    raw = bytearray(PACKETS.serialize(msg))
    start, stop = PACKETS.layout(PACKETS.check_frame(bytes(raw))).spans["payload"]
    payload = np.linspace(-3, 3, 32).astype("<f4").tobytes()
    raw[start:stop] = payload[:20] + b"\x01\x00\x81\x7f" + payload[24:]  # a signalling NaN's bits survive too
    received = bytes(raw)
    out = PACKETS.deserialize(received)
    assert out.payload.dtype == np.float32 and out.mac.dtype == np.uint8
    assert out.payload.astype("<f4").tobytes() == bytes(raw[start:stop])
    assert (out.episode, out.step, out.limb, out.direction, out.metadata) == (2, 9, 1, 1, 9)
    for array in (out.payload, out.mac):  # copies: writing one leaves the received bytes as they came
        assert array.flags.writeable and not np.shares_memory(array, np.frombuffer(received, np.uint8))


def test_each_new_message_has_arrays_of_its_own():
    a, b = PACKETS.new(), PACKETS.new()
    a.payload[0], a.mac[0] = 1.0, 1
    assert b.payload[0] == 0.0 and b.mac[0] == 0
    assert a.payload.dtype == np.float32 and (a.episode, a.metadata) == (0, 0)
