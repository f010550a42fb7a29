"""Limb node: one Go1 leg's controller on the FlyCNS bus.

Each control step: its state arrives (/limb_i/state) -> ascend (encoder, message, gate; the
packet goes on /limb_i/ascending only if the gate sends, and an ack on /bus/ack_ascend if it
does not) -> act as soon as this step's descending packet is in hand, or the coordinator's ack
(/bus/ack_descend) says none was sent, or else (realtime) when the bus closes the descending
slot at its deadline (/bus/slot_act) -> /limb_i/command.
The step logic is flycns_bridge.agents.LimbAgent; this file is wiring.

A node's name is its identity on the bus (the topic table names limb N's writer `limb_N`), so
the node names itself after its `limb` parameter: `ros2 run flycns_limb limb_node --ros-args -p
limb:=2` is node `limb_2`. A `__node` remap still renames it.
"""
from __future__ import annotations

import numpy as np
from flycns_msgs.msg import BusPacket, BusSlot, LimbState, SlotAck
from rclpy.node import Node

from flycns_bridge import codec, state_msgs, wire
from flycns_bridge.admission import ChannelAdmission, receiver_window
from flycns_bridge.budget import ChannelBudget
from flycns_bridge.bus_spec import LIMB_NAMES, NUM_LIMBS, Direction
from flycns_bridge.node_common import BusReporter, Wiring, command_line_parameters, param, spin
from flycns_bridge.policy import load_policy
from flycns_bridge.reports import ReportBook
from flycns_bridge.topics import ACT_SLOT_TOPIC, DESCEND_ACK_TOPIC, SLOT_TOPIC, limb_topic


def node_name(cli: dict) -> str:
    """limb_<N> for the command line's `limb` (default 0), the name the topic table gives limb N;
    plain "limb" for a value that is no limb index, which the node then refuses by name."""
    value = cli.get("limb", 0)
    try:
        limb = -1 if isinstance(value, bool) else int(value)
    except (TypeError, ValueError):
        limb = -1
    return f"limb_{limb}" if 0 <= limb < NUM_LIMBS else "limb"


class LimbNode(Node):
    def __init__(self, name: str = "limb_0") -> None:
        super().__init__(name)
        self.limb = int(param(self, "limb", 0, "limb index 0..3 = FR, FL, RR, RL"))
        if not 0 <= self.limb < NUM_LIMBS:
            raise ValueError(f"parameter limb={self.limb} outside 0..{NUM_LIMBS - 1}")
        if self.get_name() != f"limb_{self.limb}":  # e.g. a remap, or limb set in a node's own section
            self.get_logger().warning(
                f"node {self.get_name()!r} is limb {self.limb}: the topic table names it limb_{self.limb}, so "
                f"the bus counts its packets as from a publisher not of this graph (-r __node:=limb_{self.limb})")
        policy = load_policy(param(self, "policy_dir", "", "exported policy folder"))
        cap = float(param(self, "hard_cap_bits_per_step", 0.0,
                          "total bus budget enforced as a hard cap, bits/step (0 = off)"))
        self.agent = policy.limb_agent(self.limb)
        self.budget = ChannelBudget(cap)
        realtime = param(self, "timing", "lockstep", "lockstep | realtime (late packets are used next step)")
        i = self.limb
        wiring = self.wiring = Wiring(self, f"limb_{i}", "modular")
        self.pub_up = wiring.publisher(limb_topic(i, "ascending"))
        self.pub_cmd = wiring.publisher(limb_topic(i, "command"))
        self.bus = BusReporter(wiring, SlotAck.ROLE_LIMB, self.limb, step_phase=BusSlot.PHASE_ASCEND)
        reject = self.bus.reject
        # What this limb hears from: the sim, the coordinator's packets and its acks, the bus.
        wiring.subscribe(limb_topic(i, "state"), self.on_state, reject)
        wiring.subscribe(limb_topic(i, "descending"), self.on_descending, raw=True)
        wiring.subscribe(DESCEND_ACK_TOPIC, self.on_coordinator_ack, reject)
        for topic in (SLOT_TOPIC, ACT_SLOT_TOPIC):
            wiring.subscribe(topic, self.on_slot, reject)
        self.key = self.wiring.key
        self.late_steps = 1 if realtime == "realtime" else 0
        self.down_channel = ChannelAdmission(i, Direction.DESCENDING, wire.codec(BusPacket), self.key)
        self.episode: int | None = None
        self.step: int | None = None  # the step this limb has ascended for
        self.acted: int | None = None  # the step this limb has acted for
        # The coordinator's report on this limb's channel: its packet, or its ack that none came.
        self.down = ReportBook([self.limb])
        self.finished = False
        self.get_logger().info(f"limb {i} ({LIMB_NAMES[i]}) ready, policy {policy.method} from {policy.folder}")

    # -- bus slots ---------------------------------------------------------------------------
    def on_slot(self, slot: BusSlot) -> None:
        if not self.bus.takes(slot):
            return
        if slot.phase == BusSlot.PHASE_EPISODE_START:
            self.episode, self.step, self.acted = int(slot.episode), None, None
            self.agent.reset(self.episode)
            self.budget.reset()
            self.down_channel.reset()
            self.down.reset()
            self.wiring.when_ready(lambda: self.bus.ack_start(self.episode))
        elif slot.phase == BusSlot.PHASE_ACT and slot.episode == self.episode:
            self.down.slot_closed(int(slot.step))
            self._try_act()
        elif slot.phase == BusSlot.PHASE_STOP:
            self.finished = True

    def on_coordinator_ack(self, ack: SlotAck) -> None:
        if self.bus.same_bus(ack) and ack.episode == self.episode and ack.role == SlotAck.ROLE_COORDINATOR:
            if not ack.sent_mask >> self.limb & 1:
                self.down.silent(self.limb, int(ack.step))
                self._try_act()

    # -- data ----------------------------------------------------------------------------------
    def on_state(self, msg: LimbState) -> None:
        if msg.limb != self.limb or msg.episode != self.episode:
            self.bus.reject(f"state for limb {msg.limb} episode {msg.episode}")
            return
        step = int(msg.step)
        payload, send, _ = self.agent.ascend(state_msgs.limb_obs(msg), step)
        wanted, send = send, self.budget.admit(send)
        refused = (1 << self.limb) if wanted and not send else 0
        if refused:
            self.agent.withhold()  # its own record of the channel's age: nothing went out
        if send:
            packet = codec.encode(self.pub_up.new, payload, episode=self.episode, step=step, limb=self.limb,
                                  direction=Direction.ASCENDING)
            self.pub_up.publish(packet)  # the bus takes it as this limb's report for the step
        else:
            self.bus.ack(self.episode, step, BusSlot.PHASE_ASCEND, 0, refused)
        self.step = step
        self._try_act()

    def on_descending(self, raw: bytes) -> None:
        window = receiver_window(self.episode, self.step if self.step is not None else -1, self.late_steps)
        msg, rejection = self.down_channel.admit(raw, window)
        if rejection is not None:
            self.bus.reject(f"descending packet refused: {rejection}")
            return
        packet = codec.decode(msg)
        self.down.packet(self.limb, packet.step, packet)
        self._try_act()

    def _try_act(self) -> None:
        step = self.step
        if step is None or self.acted == step or not self.down.ready(step):
            return
        packet = self.down.take(step).get(self.limb)
        self.agent.receive_descending(None if packet is None else packet.payload)
        self.acted = step
        action = self.agent.act()
        self.pub_cmd.publish(self.pub_cmd.new(episode=self.episode, step=step, limb=self.limb,
                                              action=action.astype(np.float32)))


def main(args: list[str] | None = None) -> int:
    name = node_name(command_line_parameters(args))
    return spin(lambda: LimbNode(name), args, name)


if __name__ == "__main__":
    raise SystemExit(main())
