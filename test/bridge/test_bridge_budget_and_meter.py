"""The hard budget cap and the bus meter."""
from types import SimpleNamespace

import numpy as np

from flycns_bridge import codec
from flycns_bridge.budget import BURST_STEPS, ChannelBudget
from flycns_bridge.bus_spec import BITS_PER_PACKET, Direction
from flycns_bridge.metering import BusMeter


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


def _msg(step, limb=0, direction=Direction.ASCENDING, payload=None):
    blank = lambda: SimpleNamespace(episode=0, step=0, limb=0, direction=0, metadata=0, payload=None)  # noqa: E731
    return codec.encode(blank, np.zeros(32) if payload is None else payload, episode=0, step=step, limb=limb,
                        direction=direction)


def test_meter_counts_logical_bits_and_wire_bytes_per_direction():
    meter = BusMeter()
    for limb in range(4):
        assert meter.packet(_msg(0, limb), Direction.ASCENDING, limb, 160) is None
    assert meter.packet(_msg(0, 2, Direction.DESCENDING), Direction.DESCENDING, 2, 160) is None
    s = meter.close(0, 0)
    assert s.bits == [4 * 1028, 1028] and s.packets == [4, 1] and s.wire_bytes == [640, 160]
    assert s.sent_mask == [0b1111, 0b0100]
    assert meter.totals.mean_bits_per_step == 5 * 1028


def test_meter_refuses_duplicates_stale_and_malformed_packets_with_reasons():
    meter = BusMeter()
    assert meter.packet(_msg(5), Direction.ASCENDING, 0, 160) is None
    assert meter.packet(_msg(5), Direction.ASCENDING, 0, 160).reason.value == "duplicate_step"
    assert meter.packet(_msg(3), Direction.ASCENDING, 0, 160).reason.value == "stale_step"
    assert meter.packet(_msg(6), Direction.ASCENDING, 1, 160).reason.value == "limb_mismatch"
    bad = _msg(6)
    bad.payload = np.full(32, np.inf, np.float32)
    assert meter.packet(bad, Direction.ASCENDING, 0, 160).reason.value == "non_finite_payload"
    s = meter.close(0, 5)
    assert s.bits == [1028, 0]
    assert sum(meter.reasons.values()) == 4 == meter.totals.rejected
