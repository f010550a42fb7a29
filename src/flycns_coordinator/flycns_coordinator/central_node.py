"""Central node: the Central baseline as one process, for comparison with the bus.

It reads all four /limb_i/state and /body/state of a step, merges them back into the 48-vector
(flycns_sim.observation.merge_observation, the one definition of the split), runs the central
actor and publishes the four /limb_i/command. It sends nothing on the bus.
"""
from __future__ import annotations

import numpy as np
from flycns_msgs.msg import BodyState, BusSlot, LimbCommand, LimbState, SlotAck
from rclpy.node import Node

from flycns_bridge import state_msgs
from flycns_bridge.bus_spec import JOINTS_PER_LIMB, NUM_LIMBS
from flycns_bridge.node_common import (
    SLOT_TOPIC,
    BusReporter,
    FlatPublisher,
    QosChooser,
    control_qos,
    limb_topic,
    param,
    recorder_readers,
    spin,
    subscribe_flat,
    when_matched,
)
from flycns_bridge.policy import load_policy
from flycns_sim.observation import merge_observation


class CentralNode(Node):
    def __init__(self) -> None:
        super().__init__("central")
        policy = load_policy(param(self, "policy_dir", "", "exported policy folder (method central)"))
        self.agent = policy.central_agent()
        self.recorded = recorder_readers(self)  # extra readers: (bus topics, other topics)
        qos = QosChooser(self)
        self.bus = BusReporter(self, SlotAck.ROLE_CENTRAL)
        reject = self.bus.reject
        self.pub_cmd = [FlatPublisher(self, LimbCommand, limb_topic(i, "command"), qos(limb_topic(i, "command")))
                        for i in range(NUM_LIMBS)]
        for i in range(NUM_LIMBS):
            subscribe_flat(self, LimbState, limb_topic(i, "state"), self.on_limb, qos(limb_topic(i, "state")), reject)
        subscribe_flat(self, BodyState, "/body/state", self.on_body, qos("/body/state"), reject)
        subscribe_flat(self, BusSlot, SLOT_TOPIC, self.on_slot, control_qos(), reject)
        self.episode: int | None = None
        self.limbs: dict[int, LimbState] = {}
        self.body: BodyState | None = None
        self.finished = False
        self.get_logger().info(f"central actor ready from {policy.folder}")

    def on_slot(self, slot: BusSlot) -> None:
        if not self.bus.follows(slot):
            return
        if slot.phase == BusSlot.PHASE_EPISODE_START:
            if not self.bus.new_episode(slot):
                return
            self.episode = int(slot.episode)
            self.agent.reset(self.episode)
            self.limbs, self.body = {}, None
            bus, data = self.recorded
            when_matched(self, [(p, 1 + data) for p in self.pub_cmd] + [(self.bus.pub, 1 + bus)],
                         lambda: self.bus.ack_start(self.episode))
        elif slot.phase == BusSlot.PHASE_STOP:
            self.finished = True

    def on_limb(self, msg: LimbState) -> None:
        if msg.episode == self.episode:
            self.limbs[int(msg.limb)] = msg
            self._try_act()

    def on_body(self, msg: BodyState) -> None:
        if msg.episode == self.episode:
            self.body = msg
            self._try_act()

    def _try_act(self) -> None:
        body = self.body
        if body is None or len(self.limbs) < NUM_LIMBS or any(m.step != body.step for m in self.limbs.values()):
            return
        limb = np.stack([state_msgs.limb_obs(self.limbs[i]) for i in range(NUM_LIMBS)])
        action = self.agent.act(merge_observation(limb, state_msgs.global_obs(body)))
        for i in range(NUM_LIMBS):
            cmd = self.pub_cmd[i].new(episode=self.episode, step=int(body.step), limb=i,
                                      action=action[i * JOINTS_PER_LIMB:(i + 1) * JOINTS_PER_LIMB].astype(np.float32))
            self.pub_cmd[i].publish(cmd)
        self.limbs, self.body = {}, None


def main(args: list[str] | None = None) -> int:
    return spin(CentralNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
