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

from flycns_bridge import codec, state_msgs
from flycns_bridge.budget import ChannelBudget
from flycns_bridge.bus_spec import ALL_LIMBS, NUM_LIMBS, Direction
from flycns_bridge.node_common import (
    ASCEND_ACK_TOPIC,
    DESCEND_SLOT_TOPIC,
    SLOT_TOPIC,
    BusReporter,
    FlatPublisher,
    QosChooser,
    awaiting_announced,
    control_qos,
    limb_topic,
    param,
    seconds_to_deadline,
    spin,
    subscribe_flat,
    when_matched,
)
from flycns_bridge.policy import load_policy


class CoordinatorNode(Node):
    def __init__(self) -> None:
        super().__init__("coordinator")
        policy = load_policy(param(self, "policy_dir", "", "exported policy folder"))
        cap = float(param(self, "hard_cap_bits_per_step", 0.0,
                          "total bus budget enforced as a hard cap, bits/step (0 = off)"))
        self.agent = policy.coordinator_agent()
        self.budgets = [ChannelBudget(cap) for _ in range(NUM_LIMBS)]
        qos = QosChooser(self)
        self.bus = BusReporter(self, SlotAck.ROLE_COORDINATOR, step_phase=BusSlot.PHASE_DESCEND)
        reject = self.bus.reject
        self.pub_down = []
        for i in range(NUM_LIMBS):
            up, down = limb_topic(i, "ascending"), limb_topic(i, "descending")
            self.pub_down.append(FlatPublisher(self, BusPacket, down, qos(down)))
            subscribe_flat(self, BusPacket, up, lambda m, i=i: self.on_ascending(i, m), qos(up), reject)
        subscribe_flat(self, BodyState, "/body/state", self.on_body, qos("/body/state"), reject)
        for topic in (SLOT_TOPIC, DESCEND_SLOT_TOPIC):
            subscribe_flat(self, BusSlot, topic, self.on_slot, control_qos(), reject)
        subscribe_flat(self, SlotAck, ASCEND_ACK_TOPIC, self.on_limb_ack, control_qos(), reject)
        self.seq_guards = [codec.SequenceGuard() for _ in range(NUM_LIMBS)]
        self.episode: int | None = None
        self.body: BodyState | None = None
        self.pending: dict[int, codec.Packet] = {}
        self.silent: dict[int, int] = {}  # limb -> the last step it reported sending no packet
        self.slot: BusSlot | None = None
        self.coordinated: int | None = None  # the last step coordinated
        self.finished = False
        self.get_logger().info(f"coordinator ready, policy {policy.method} from {policy.folder}")

    def on_slot(self, slot: BusSlot) -> None:
        if not self.bus.follows(slot):
            return
        if slot.phase == BusSlot.PHASE_EPISODE_START:
            self.episode = int(slot.episode)
            self.agent.reset(self.episode)
            for guard, budget in zip(self.seq_guards, self.budgets):
                guard.reset()
                budget.reset()
            self.body, self.pending, self.silent, self.slot, self.coordinated = None, {}, {}, None, None
            # Its packets reach a limb and the bus; its acks the bus and the four limbs.
            when_matched(self, [(p, 2) for p in self.pub_down]
                         + [(self.bus.pub, 1), (self.bus.step_pub, 1 + NUM_LIMBS)],
                         lambda: self.bus.ack(self.episode, slot.step, BusSlot.PHASE_EPISODE_START))
        elif slot.phase == BusSlot.PHASE_DESCEND and slot.episode == self.episode:
            self.slot = slot
            self._try_coordinate()
        elif slot.phase == BusSlot.PHASE_STOP:
            self.finished = True

    def on_body(self, msg: BodyState) -> None:
        if msg.episode != self.episode:
            self.bus.reject(f"body state of episode {msg.episode} while running {self.episode}")
            return
        self.body = msg
        self._try_coordinate()

    def on_ascending(self, limb: int, msg: BusPacket) -> None:
        rejection = self.seq_guards[limb].admit(
            msg, expected_limb=limb, expected_direction=Direction.ASCENDING, current_episode=self.episode,
            current_step=None if self.body is None else int(self.body.step))
        if rejection is not None:
            self.bus.reject(f"ascending packet on limb {limb} refused: {rejection}")
            return
        self.pending[limb] = codec.decode(msg)
        self._try_coordinate()

    def on_limb_ack(self, ack: SlotAck) -> None:
        if self.bus.same_bus(ack) and ack.episode == self.episode and ack.role == SlotAck.ROLE_LIMB:
            self.silent[int(ack.limb)] = int(ack.step)
            self._try_coordinate()

    def _try_coordinate(self) -> None:
        slot, body = self.slot, self.body
        if body is None or body.step == self.coordinated:
            return
        step = int(body.step)
        in_hand = [i for i, p in self.pending.items() if p.step == step]
        silent = [i for i, s in self.silent.items() if s == step and i not in in_hand]
        if len(in_hand) + len(silent) == NUM_LIMBS:
            # Every limb has reported: no slot needed. A packet of an earlier step still pending
            # came after its slot closed (realtime): used now.
            fresh = {i: p.payload for i, p in self.pending.items() if p.step <= step}
        elif slot is None or slot.step != step:
            return
        else:
            expected = [i for i in range(NUM_LIMBS) if slot.sent_mask >> i & 1]
            missing = [i for i in expected if i not in in_hand]
            if awaiting_announced(self, slot, bool(missing), self._try_coordinate):
                return  # the slot says they were sent: they are on their way
            if seconds_to_deadline(self, slot.deadline) is None:
                # Lockstep: exactly the packets the bus saw sent in this slot.
                fresh = {i: self.pending[i].payload for i in expected}
            else:
                # Realtime: whatever arrived by the deadline; a late packet is used now.
                fresh = {i: p.payload for i, p in self.pending.items() if p.step <= step}
        self.pending = {i: p for i, p in self.pending.items() if p.step > step}
        self.slot, self.coordinated = None, step
        self.agent.receive_ascending(fresh)
        msgs, send, _ = self.agent.coordinate(state_msgs.global_obs(body), step)
        sent = refused = 0
        for i in range(NUM_LIMBS):
            admitted = self.budgets[i].admit(bool(send[i]))
            if send[i] and not admitted:
                refused |= 1 << i
            if admitted:
                packet = codec.encode(self.pub_down[i].new, msgs[i], episode=self.episode, step=step, limb=i,
                                      direction=Direction.DESCENDING)
                self.pub_down[i].publish(packet)
                sent |= 1 << i
        if sent != ALL_LIMBS:  # four packets tell the bus the phase is done; fewer need an ack
            self.bus.ack(self.episode, step, BusSlot.PHASE_DESCEND, sent, refused)


def main(args: list[str] | None = None) -> int:
    return spin(CoordinatorNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
