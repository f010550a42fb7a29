"""The lockstep schedule of the bus node, driven by hand: how it closes steps from the senders'
reports, in order, also when they reach it late, without publishing slots (no other process, no spinning)."""
import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy", reason="run inside the workspace env (scripts/test)")
from flycns_msgs.msg import BusPacket, BusSlot, SlotAck  # noqa: E402

from flycns_bridge import codec, wire  # noqa: E402
from flycns_bridge.bus_node import BusNode, parse_episodes  # noqa: E402
from flycns_bridge.bus_spec import NUM_LIMBS, Direction  # noqa: E402


@pytest.fixture
def bus():
    rclpy.init()
    node = BusNode()
    published: list[tuple[int, int, int]] = []
    node._slot = lambda phase, step, mask=0: published.append((phase, step, mask))
    node.episode, node.started = 0, set(node.expected)  # as after the start handshake
    yield node, published
    node.destroy_node()
    rclpy.shutdown()


def _ack(node: BusNode, **fields) -> None:
    node.on_ack(SlotAck(bus_id=fields.pop("bus_id", node.bus_id), episode=0, **fields))


def _sense(node: BusNode, step: int, **fields) -> None:
    _ack(node, role=SlotAck.ROLE_SIM, step=step, phase=BusSlot.PHASE_SENSE, **fields)


def _packet(node: BusNode, direction: Direction, limb: int, step: int) -> None:
    msg = codec.encode(wire.codec(BusPacket).new, np.zeros(32), episode=0, step=step, limb=limb, direction=direction)
    node.on_packet(direction, limb, wire.codec(BusPacket).serialize(msg))


def _silent_limb(node: BusNode, limb: int, step: int) -> None:
    _ack(node, role=SlotAck.ROLE_LIMB, limb=limb, step=step, phase=BusSlot.PHASE_ASCEND)


def test_lockstep_closes_full_and_gated_steps_without_publishing_a_slot(bus):
    """Receivers hear the senders' packets and acks themselves: the bus only meters and closes."""
    node, published = bus
    _sense(node, 0)
    for limb in range(NUM_LIMBS):
        _packet(node, Direction.ASCENDING, limb, 0)
    for limb in range(NUM_LIMBS):
        _packet(node, Direction.DESCENDING, limb, 0)
    assert (node.ascend_closed, node.descend_closed) == (0, 0)

    _sense(node, 1)
    _packet(node, Direction.ASCENDING, 2, 1)
    for limb in (0, 1, 3):
        _silent_limb(node, limb, 1)
    assert node.ascend_closed == 1 and node.descend_closed == 0  # the coordinator has not reported
    _packet(node, Direction.DESCENDING, 1, 1)
    _ack(node, role=SlotAck.ROLE_COORDINATOR, step=1, phase=BusSlot.PHASE_DESCEND, sent_mask=0b0010)
    assert node.descend_closed == 1
    _sense(node, 2)
    assert published == []
    assert [s.step for s in node.history] == [0, 1]
    assert [s.bits for s in node.history] == [[4 * 1028, 4 * 1028], [1028, 1028]]


def test_reports_read_after_the_sim_moved_on_still_close_their_step_in_order(bus):
    node, published = bus
    _sense(node, 0)
    _sense(node, 1)  # nobody waited for this process to read step 0's packets: the sim ran ahead
    assert node.history == []  # step 0 is not closed before its packets are counted
    for step in (0, 1):
        for limb in range(NUM_LIMBS):
            _packet(node, Direction.ASCENDING, limb, step)
    assert node.ascend_closed == 1 and node.descend_closed == -1
    _sense(node, 2)
    for step in (0, 1):
        for limb in range(NUM_LIMBS):
            _packet(node, Direction.DESCENDING, limb, step)
    assert published == [] and node.descend_closed == 1
    assert [s.step for s in node.history] == [0, 1]
    assert all(s.packets == [4, 4] for s in node.history)


def test_acks_of_another_bus_s_nodes_are_not_counted(bus):
    node, _ = bus
    _sense(node, 0, bus_id=node.bus_id ^ 1)
    assert node.step == -1  # the sim of another graph did not open this bus's step
    _sense(node, 0)
    assert node.step == 0


def test_episode_ids_are_ranges_or_lists_and_never_repeat():
    assert parse_episodes("0-2,5") == [0, 1, 2, 5]
    assert parse_episodes(3) == [3]
    with pytest.raises(ValueError, match="repeat"):
        parse_episodes("0-3,2")
