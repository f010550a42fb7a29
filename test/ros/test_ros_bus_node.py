"""The bus node's own checks, driven by hand (no other process, no spinning), and what it refuses
to start with."""
import subprocess

import pytest

rclpy = pytest.importorskip("rclpy", reason="run inside the workspace env (scripts/test)")
from flycns_msgs.msg import BusSlot, SlotAck  # noqa: E402

from flycns_bridge.bus_node import BusNode  # noqa: E402
from flycns_bridge.schedule import parse_episodes  # noqa: E402
from flycns_bringup.launcher import find_executable  # noqa: E402


@pytest.fixture
def bus():
    rclpy.init()
    node = BusNode()
    node.schedule.start_episode(0.0)
    node.schedule.started = set(node.schedule.expected)  # as after the start handshake
    yield node
    node.destroy_node()
    rclpy.shutdown()


def _sense(node: BusNode, bus_id: int) -> None:
    node.on_ack(SlotAck(bus_id=bus_id, episode=0, role=SlotAck.ROLE_SIM, step=0, phase=BusSlot.PHASE_SENSE))


def test_acks_of_another_bus_s_nodes_are_not_counted(bus):
    _sense(bus, bus.bus_id ^ 1)
    assert bus.schedule.step == -1  # the sim of another graph did not open this bus's step
    _sense(bus, bus.bus_id)
    assert bus.schedule.step == 0


def test_episode_ids_are_ranges_or_lists_and_never_repeat():
    assert parse_episodes("0-2,5") == [0, 1, 2, 5]
    assert parse_episodes(3) == [3]
    with pytest.raises(ValueError, match="repeat"):
        parse_episodes("0-3,2")


def test_the_schedule_s_phases_are_the_slot_message_s():
    from flycns_bridge.bus_spec import Phase

    assert {p.name: int(p) for p in Phase} == {p.name: getattr(BusSlot, f"PHASE_{p.name}") for p in Phase}


@pytest.mark.parametrize("param, named", [("rate_hz:=0", "rate_hz 0.0: must be positive"),
                                          ("descend_offset:=0.7", "descend_offset 0.7, act_offset 0.6")])
def test_a_bus_given_realtime_timing_it_cannot_run_refuses_to_start_naming_it(param, named):
    bus_node = find_executable("flycns_bridge", "bus_node")  # as `ros2 run flycns_bridge bus_node` starts it
    done = subprocess.run([bus_node, "--ros-args", "-p", param], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and f"cannot start: bus {named}" in done.stderr, done.stderr
