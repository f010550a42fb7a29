"""Coordinator node: the global controller of the FlyCNS bus.

Keeps the four ascending caches from /limb_i/ascending. Once every limb has reported the step,
by its packet or by its ack that it sent none (/bus/ack_ascend), or else (realtime) when the bus
closes the ascending slot at its deadline (/bus/slot_descend), it computes h^G from /body/state
and sends each limb's descending message on /limb_i/descending if that limb's gate sends; it
acks the phase (/bus/ack_descend, read by the limbs and the bus) only if some limb got nothing.
The step logic is flycns_bridge.agents.CoordinatorAgent; this file is wiring.
"""
from __future__ import annotations

from flycns_msgs.msg import BodyState, BusPacket, BusSlot, SlotAck
from rclpy.node import Node

from flycns_bridge import codec, state_msgs, wire
from flycns_bridge.admission import ChannelAdmission, receiver_window
from flycns_bridge.budget import ChannelBudget
from flycns_bridge.bus_spec import ALL_LIMBS, NUM_LIMBS, Direction
from flycns_bridge.node_common import BusReporter, Wiring, param, spin
from flycns_bridge.policy import load_policy
from flycns_bridge.reports import ReportBook
from flycns_bridge.topics import ASCEND_ACK_TOPIC, BODY_TOPIC, DESCEND_SLOT_TOPIC, SLOT_TOPIC, limb_topic


class CoordinatorNode(Node):
    def __init__(self) -> None:
        super().__init__("coordinator")
        policy = load_policy(param(self, "policy_dir", "", "exported policy folder"))
        cap = float(param(self, "hard_cap_bits_per_step", 0.0,
                          "total bus budget enforced as a hard cap, bits/step (0 = off)"))
        self.agent = policy.coordinator_agent()
        self.budgets = [ChannelBudget(cap) for _ in range(NUM_LIMBS)]
        realtime = param(self, "timing", "lockstep", "lockstep | realtime (late packets are used next step)")
        wiring = self.wiring = Wiring(self, "coordinator", "modular")
        self.bus = BusReporter(wiring, SlotAck.ROLE_COORDINATOR, step_phase=BusSlot.PHASE_DESCEND)
        reject = self.bus.reject
        self.pub_down = [wiring.publisher(limb_topic(i, "descending")) for i in range(NUM_LIMBS)]
        # What it hears from: the four limbs' packets and acks, the sim, the bus.
        for i in range(NUM_LIMBS):
            wiring.subscribe(limb_topic(i, "ascending"), lambda raw, i=i: self.on_ascending(i, raw), raw=True)
        wiring.subscribe(BODY_TOPIC, self.on_body, reject)
        wiring.subscribe(ASCEND_ACK_TOPIC, self.on_limb_ack, reject)
        for topic in (SLOT_TOPIC, DESCEND_SLOT_TOPIC):
            wiring.subscribe(topic, self.on_slot, reject)
        self.key = self.wiring.key
        self.late_steps = 1 if realtime == "realtime" else 0
        self.up_channels = [ChannelAdmission(i, Direction.ASCENDING, wire.codec(BusPacket), self.key)
                            for i in range(NUM_LIMBS)]
        self.episode: int | None = None
        self.body: BodyState | None = None
        self.up = ReportBook(range(NUM_LIMBS))  # the four limbs' ascending reports
        self.coordinated: int | None = None  # the last step coordinated
        self.finished = False
        self.get_logger().info(f"coordinator ready, policy {policy.method} from {policy.folder}")

    def on_slot(self, slot: BusSlot) -> None:
        if not self.bus.takes(slot):
            return
        if slot.phase == BusSlot.PHASE_EPISODE_START:
            self.episode = int(slot.episode)
            self.agent.reset(self.episode)
            for channel, budget in zip(self.up_channels, self.budgets):
                channel.reset()
                budget.reset()
            self.body, self.coordinated = None, None
            self.up.reset()
            self.wiring.when_ready(lambda: self.bus.ack_start(self.episode))
        elif slot.phase == BusSlot.PHASE_DESCEND and slot.episode == self.episode:
            self.up.slot_closed(int(slot.step))
            self._try_coordinate()
        elif slot.phase == BusSlot.PHASE_STOP:
            self.finished = True

    def on_body(self, msg: BodyState) -> None:
        if msg.episode != self.episode:
            self.bus.reject(f"body state of episode {msg.episode} while running {self.episode}")
            return
        self.body = msg
        self._try_coordinate()

    def on_ascending(self, limb: int, raw: bytes) -> None:
        window = receiver_window(self.episode, None if self.body is None else int(self.body.step), self.late_steps)
        msg, rejection = self.up_channels[limb].admit(raw, window)
        if rejection is not None:
            self.bus.reject(f"ascending packet on limb {limb} refused: {rejection}")
            return
        packet = codec.decode(msg)
        self.up.packet(limb, packet.step, packet)
        self._try_coordinate()

    def on_limb_ack(self, ack: SlotAck) -> None:
        if self.bus.same_bus(ack) and ack.episode == self.episode and ack.role == SlotAck.ROLE_LIMB:
            self.up.silent(int(ack.limb), int(ack.step))
            self._try_coordinate()

    def _try_coordinate(self) -> None:
        body = self.body
        if body is None or body.step == self.coordinated or not self.up.ready(int(body.step)):
            return
        step = int(body.step)
        fresh = {limb: packet.payload for limb, packet in self.up.take(step).items()}
        self.coordinated = step
        self.agent.receive_ascending(fresh)
        msgs, send, _ = self.agent.coordinate(state_msgs.global_obs(body), step)
        sent = refused = 0
        for i in range(NUM_LIMBS):
            admitted = self.budgets[i].admit(bool(send[i]))
            if send[i] and not admitted:
                refused |= 1 << i
                self.agent.withhold(i)  # its own record of the channel's age: nothing went out
            if admitted:
                packet = codec.encode(self.pub_down[i].new, msgs[i], episode=self.episode, step=step, limb=i,
                                      direction=Direction.DESCENDING)
                self.pub_down[i].publish(packet)
                sent |= 1 << i
        if sent != ALL_LIMBS:  # four packets tell the bus the phase is done; fewer need an ack
            self.bus.ack(self.episode, step, BusSlot.PHASE_DESCEND, sent, refused)


def main(args: list[str] | None = None) -> int:
    return spin(CoordinatorNode, args, "coordinator")


if __name__ == "__main__":
    raise SystemExit(main())
