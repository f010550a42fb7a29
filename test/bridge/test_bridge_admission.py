"""The one definition of a valid packet: every reason a reader refuses one, in the order that
keeps a flood cheap, and that a refused packet never moves the reader's view of its channel."""
import hashlib
import hmac
import struct

import numpy as np
import pytest
from packets import PACKETS, packet, raw

from flycns_bridge import auth, wire
from flycns_bridge.admission import ChannelAdmission, Window, receiver_window
from flycns_bridge.bus_spec import Direction
from flycns_bridge.codec import RejectReason

DOWN = Direction.DESCENDING


def _channel(key=None) -> ChannelAdmission:
    return ChannelAdmission(2, DOWN, PACKETS, key)


def _reason(channel, data: bytes, window=Window(1)):
    rejection = channel.admit(data, window)[1]
    return None if rejection is None else rejection.reason


def test_a_receiver_admits_each_good_packet_once_and_refuses_the_future():
    ch = _channel()
    window = receiver_window(1, 37, late_steps=1)
    assert _reason(ch, raw(37, 2, DOWN, episode=1), window) is None
    assert _reason(ch, raw(37, 2, DOWN, episode=1), window) is RejectReason.DUPLICATE_STEP
    assert _reason(ch, raw(39, 2, DOWN, episode=1), window) is RejectReason.FUTURE_STEP
    assert _reason(ch, raw(35, 2, DOWN, episode=1), window) is RejectReason.STALE_STEP
    assert _reason(ch, raw(38, 1, DOWN, episode=1), window) is RejectReason.LIMB_MISMATCH
    assert _reason(ch, raw(38, 2, Direction.ASCENDING, episode=1), window) is RejectReason.DIRECTION_MISMATCH
    assert _reason(ch, raw(38, 2, DOWN, episode=4), window) is RejectReason.WRONG_EPISODE
    assert _reason(ch, raw(38, 2, DOWN, episode=1), window) is None


def test_in_lockstep_a_packet_a_step_late_is_stale():
    ch = _channel()
    assert _reason(ch, raw(99, 2, DOWN, episode=1), receiver_window(1, 100, late_steps=0)) is RejectReason.STALE_STEP
    assert _reason(ch, raw(99, 2, DOWN, episode=1), receiver_window(1, 100, late_steps=1)) is None


def test_a_refused_packet_never_moves_the_channel():
    ch = _channel()
    assert _reason(ch, raw(90, 2, DOWN, episode=1), Window(1, 0, 10)) is RejectReason.FUTURE_STEP
    assert _reason(ch, raw(5, 2, DOWN, episode=1), Window(1, 0, 10)) is None
    bad = packet(6, 2, DOWN, episode=1)
    bad.payload[0] = np.nan
    assert _reason(ch, PACKETS.serialize(bad)) is RejectReason.NON_FINITE
    assert _reason(ch, raw(6, 2, DOWN, episode=1)) is None


@pytest.mark.parametrize("mangle, why", [
    (lambda b: b[:-4], "needs"),  # 31 floats' worth
    (lambda b: b[:8], "without a little-endian CDR header"),
    (lambda b: b + b"\0\0\0\0", "after the message"),  # a 33rd float
    (lambda b: b + b"\x01", "after the message"),
])
def test_bytes_that_are_not_exactly_one_packet_are_malformed(mangle, why):
    msg, rejection = _channel().admit(mangle(raw(3, 2, DOWN, episode=1)), Window(1))
    assert msg is None and rejection.reason is RejectReason.MALFORMED and why in rejection.detail


def test_a_long_frame_id_is_malformed():
    msg = packet(3, 2, DOWN, episode=1)
    msg.header.frame_id = "x" * (wire.MAX_FRAME_ID_BYTES + 1)
    assert _reason(_channel(), PACKETS.serialize(msg)) is RejectReason.MALFORMED
    msg.header.frame_id = "x" * wire.MAX_FRAME_ID_BYTES
    assert _reason(_channel(), PACKETS.serialize(msg)) is None


def test_the_mac_binds_content_and_freshness_to_the_key():
    key = auth.new_key()
    ch = _channel(key)
    assert _reason(ch, raw(3, 2, DOWN, episode=1, key=key)) is None
    replayed = packet(3, 2, DOWN, episode=1, key=key)
    replayed.step, replayed.metadata = 4, 4  # a genuine packet moved to another step
    assert _reason(ch, PACKETS.serialize(replayed)) is RejectReason.UNAUTHENTICATED
    tampered = packet(5, 2, DOWN, episode=1, key=key)
    tampered.payload[7] += 1.0
    assert _reason(ch, PACKETS.serialize(tampered)) is RejectReason.UNAUTHENTICATED
    assert _reason(ch, raw(6, 2, DOWN, episode=1, key=auth.new_key())) is RejectReason.UNAUTHENTICATED
    unsigned = ch.admit(raw(6, 2, DOWN, episode=1), Window(1))[1]
    assert "no MAC" in unsigned.detail
    assert _reason(ch, raw(6, 2, DOWN, episode=1, key=key)) is None  # the genuine one is still taken


def test_a_refused_forgery_says_whether_it_carried_a_mac_at_all():
    key = auth.new_key()
    assert str(_channel(key).admit(raw(6, 2, DOWN, episode=1, key=auth.new_key()), Window(1))[1]) == \
        "unauthenticated: its MAC does not verify"
    assert str(_channel(key).admit(raw(6, 2, DOWN, episode=1), Window(1))[1]) == \
        "unauthenticated: it carries no MAC (a node without the run's key?)"


KEYS = [bytes(range(size)) for size in (16, 32, 64, 65, 100)]  # HMAC hashes a key longer than a block first


@pytest.mark.parametrize("frame_len", range(9))  # every alignment phase of the fields after frame_id
def test_packet_tags_are_truncated_hmac_sha256_of_freshness_and_payload(frame_len):
    """Packets are signed on their bytes (auth.sign_packet): the tag must still be the standard
    HMAC-SHA256 of the packet's freshness and content (bags and audits from before, other readers)."""
    for key in KEYS:
        msg = packet(37, 2, DOWN, episode=1, payload=np.linspace(-1, 1, 32))
        msg.header.frame_id = "f" * frame_len
        signed = auth.sign_packet(PACKETS, PACKETS.serialize(msg), key)
        head = struct.pack("<IIBBB", 1, 37, 2, int(DOWN), 37 % 16)
        want = hmac.new(key, head + np.linspace(-1, 1, 32).astype("<f4").tobytes(), hashlib.sha256).digest()[:8]
        assert PACKETS.deserialize(signed).mac.tobytes() == want
        assert ChannelAdmission(2, DOWN, PACKETS, key).admit(signed, Window(1))[1] is None


class _AckFields:
    """A flat control message (SlotAck's shape) for the codec, without ROS."""

    __name__ = "Ack"

    @staticmethod
    def get_fields_and_field_types() -> dict[str, str]:
        return {"header": "std_msgs/Header", "bus_id": "uint32", "role": "uint8", "step": "uint32",
                "episode_over": "boolean", "mac": "uint8[8]"}


@pytest.mark.parametrize("frame_len", range(9))
def test_control_message_tags_are_truncated_hmac_sha256_of_their_other_bytes(frame_len):
    acks = wire.FlatCodec(_AckFields)
    msg = acks.new()
    msg.header.frame_id, msg.bus_id, msg.role, msg.step, msg.episode_over = "f" * frame_len, 0xABCD, 2, 42, True
    unsigned = acks.serialize(msg)
    a, b = acks.layout(acks.check_frame(unsigned)).spans["mac"]
    for key in KEYS:
        signed = auth.sign_raw(acks, unsigned, key)
        want = hmac.new(key, unsigned[4:a] + bytes(8) + unsigned[b:], hashlib.sha256).digest()[:8]
        assert signed == unsigned[:a] + want + unsigned[b:]
        assert auth.verify_raw(acks, signed, key) and not auth.verify_raw(acks, unsigned, key)


def test_every_reader_opens_a_control_message_by_one_rule_frame_then_mac():
    acks = wire.FlatCodec(_AckFields)
    msg = acks.new()
    msg.step = 42
    unsigned = acks.serialize(msg)
    signed = auth.sign_raw(acks, unsigned, KEYS[0])
    assert auth.open_signed(acks, signed, KEYS[0]).step == 42
    assert auth.open_signed(acks, unsigned, None).step == 42  # without the run's key no MAC is checked
    with pytest.raises(auth.MacMismatch, match="its MAC does not verify"):
        auth.open_signed(acks, unsigned, KEYS[0])
    with pytest.raises(wire.WireError):  # the frame first: bytes that are no message never reach the MAC
        auth.open_signed(acks, signed + bytes(8), KEYS[0])


def test_keys_come_from_the_environment_or_a_file(tmp_path):
    key = auth.new_key()
    assert auth.key_from_env({auth.KEY_ENV: key.hex()}) == key
    (tmp_path / "bus.key").write_text(key.hex() + "\n")
    assert auth.key_from_env({auth.KEY_FILE_ENV: str(tmp_path / "bus.key")}) == key
    assert auth.key_from_env({}) is None
    with pytest.raises(ValueError, match="not hex"):
        auth.key_from_env({auth.KEY_ENV: "zz"})
    with pytest.raises(ValueError, match="at least 16"):
        auth.key_from_env({auth.KEY_ENV: "abcd"})
    with pytest.raises(ValueError, match="No such file"):
        auth.key_from_env({auth.KEY_FILE_ENV: str(tmp_path / "missing")})
