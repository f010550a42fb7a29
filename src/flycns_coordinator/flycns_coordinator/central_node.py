"""Central node: the Central baseline as one process, for comparison with the bus.

It reads all four /limb_i/state and /body/state of a step, merges them back into the 48-vector
(flycns_sim.observation.merge_observation, the one definition of the split), runs the central
actor and publishes the four /limb_i/command. It sends nothing on the bus.
"""
from __future__ import annotations

import numpy as np
from flycns_msgs.msg import BodyState, BusSlot, LimbState, SlotAck
from rclpy.node import Node

from flycns_bridge import state_msgs
from flycns_bridge.bus_spec import JOINTS_PER_LIMB, NUM_LIMBS
from flycns_bridge.node_common import BusReporter, Wiring, param, spin
from flycns_bridge.policy import load_policy
from flycns_bridge.topics import BODY_TOPIC, SLOT_TOPIC, limb_topic
from flycns_sim.observation import merge_observation


class CentralNode(Node):
    def __init__(self) -> None:
        super().__init__("central")
        policy = load_policy(param(self, "policy_dir", "", "exported policy folder (method central)"))
        self.agent = policy.central_agent()
        wiring = self.wiring = Wiring(self, "central", "central")
        self.bus = BusReporter(wiring, SlotAck.ROLE_CENTRAL)
        reject = self.bus.reject
        self.pub_cmd = [wiring.publisher(limb_topic(i, "command")) for i in range(NUM_LIMBS)]
        for i in range(NUM_LIMBS):
            wiring.subscribe(limb_topic(i, "state"), self.on_limb, reject)
        wiring.subscribe(BODY_TOPIC, self.on_body, reject)
        wiring.subscribe(SLOT_TOPIC, self.on_slot, reject)
        self.episode: int | None = None
        self.limbs: dict[int, LimbState] = {}
        self.body: BodyState | None = None
        self.finished = False
        self.get_logger().info(f"central actor ready from {policy.folder}")

    def on_slot(self, slot: BusSlot) -> None:
        if not self.bus.takes(slot):
            return
        if slot.phase == BusSlot.PHASE_EPISODE_START:
            self.episode, self.limbs, self.body = int(slot.episode), {}, None
            self.agent.reset(self.episode)
            self.wiring.when_ready(lambda: self.bus.ack_start(self.episode))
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
    return spin(CentralNode, args, "central")


if __name__ == "__main__":
    raise SystemExit(main())
