"""The hard budget cap and the bus meter."""
import numpy as np
from packets import PACKETS, packet, raw

from flycns_bridge import auth
from flycns_bridge.admission import Window
from flycns_bridge.budget import BURST_STEPS, ChannelBudget
from flycns_bridge.bus_spec import BITS_PER_PACKET, FULL_BITS_PER_STEP, Direction
from flycns_bridge.metering import BusMeter, MeanBits, mean_bits


def test_no_cap_admits_every_send():
    budget = ChannelBudget(0.0)
    assert all(budget.admit(True) for _ in range(100))
    assert not budget.admit(False)


def test_cap_holds_the_long_run_rate_of_a_greedy_sender():
    total = 2056.0  # 25 % of FULL, shared by 8 channels: 257 bits per channel per step
    budget = ChannelBudget(total)
    sent = sum(budget.admit(True) for _ in range(1000))
    allowed = (total / 8 * 1000 + max(total / 8 * BURST_STEPS, BITS_PER_PACKET)) / BITS_PER_PACKET
    assert sent <= allowed
    assert sent >= 1000 * total / 8 / BITS_PER_PACKET - 1


def _meter(key=None) -> BusMeter:
    return BusMeter(PACKETS, key)


def test_meter_counts_logical_bits_and_wire_bytes_per_direction():
    meter = _meter()
    for limb in range(4):
        assert meter.packet(raw(0, limb), Direction.ASCENDING, limb, Window(0))[1] is None
    assert meter.packet(raw(0, 2, Direction.DESCENDING), Direction.DESCENDING, 2, Window(0))[1] is None
    s = meter.close(0, 0)
    assert s.bits == [4 * 1028, 1028] and s.packets == [4, 1] and s.wire_bytes == [4 * 168, 168]
    assert s.sent_mask == [0b1111, 0b0100]
    assert meter.totals.mean_bits_per_step == 5 * 1028


def test_meter_refuses_duplicates_stale_and_malformed_packets_with_reasons():
    meter = _meter()
    up = Direction.ASCENDING
    assert meter.packet(raw(5), up, 0, Window(0))[1] is None
    assert meter.packet(raw(5), up, 0, Window(0))[1].reason.value == "duplicate_step"
    assert meter.packet(raw(3), up, 0, Window(0))[1].reason.value == "stale_step"
    assert meter.packet(raw(6, limb=1), up, 0, Window(0))[1].reason.value == "limb_mismatch"
    bad = packet(6)
    bad.payload[:] = np.inf
    assert meter.packet(PACKETS.serialize(bad), up, 0, Window(0))[1].reason.value == "non_finite_payload"
    assert meter.packet(raw(6)[:-40], up, 0, Window(0))[1].reason.value == "malformed"
    assert meter.packet(raw(6, episode=3), up, 0, Window(0))[1].reason.value == "wrong_episode"
    s = meter.close(0, 5)
    assert s.bits == [1028, 0]
    assert sum(meter.reasons.values()) == 6 == meter.totals.rejected


def test_a_packet_from_the_future_is_refused_and_leaves_the_channel_as_it_was():
    meter = _meter()
    up = Direction.ASCENDING
    assert meter.packet(raw(55), up, 0, Window(0, 4, 7))[1].reason.value == "future_step"
    assert meter.packet(raw(5), up, 0, Window(0, 4, 7))[1] is None  # the genuine packet still counts
    assert meter.close(0, 5).packets == [1, 0]


def test_with_a_key_only_packets_signed_with_it_count():
    key, other = auth.new_key(), auth.new_key()
    meter = _meter(key)
    up = Direction.ASCENDING
    assert meter.packet(raw(0, key=other), up, 0, Window(0))[1].reason.value == "unauthenticated"
    assert meter.packet(raw(0), up, 0, Window(0))[1].reason.value == "unauthenticated"  # no MAC at all
    assert meter.packet(raw(0, key=key), up, 0, Window(0))[1] is None  # not displaced by the forgeries
    s = meter.close(0, 0)
    assert s.packets == [1, 0] and s.rejected == 2 and s.unauthenticated == 2


def test_mean_bits_per_step_are_averaged_in_all_per_direction_and_as_a_fraction_of_the_full_bus():
    bits = mean_bits(np.array([[BITS_PER_PACKET, 3 * BITS_PER_PACKET], [0, 4 * BITS_PER_PACKET]]))
    assert (bits.total, bits.up, bits.down) == (4 * BITS_PER_PACKET, BITS_PER_PACKET / 2, 3.5 * BITS_PER_PACKET)
    assert bits.fraction_of_full == 4 * BITS_PER_PACKET / FULL_BITS_PER_STEP == 0.5
    assert mean_bits([]) == MeanBits(0.0, 0.0, 0.0, 0.0)  # no step: zeros, not NaN
