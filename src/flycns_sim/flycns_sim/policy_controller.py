"""Run an exported policy folder through the evaluation protocol exactly as the ROS graph does.

One set of flycns_bridge agents per reset (four LimbAgents and a CoordinatorAgent, or a
CentralAgent), stepped in the bus's causal order: every limb ascends, the ascending gates
decide, the coordinator updates its caches and descends, the descending gates decide, every
limb acts. Artifacts are called with batch size 1, as each node calls them, so the graph and
this controller agree bit for bit (batched matrix products round differently).
"""
from __future__ import annotations

from typing import Iterable

import numpy as np

from flycns_bridge.agents import CentralAgent, CoordinatorAgent, LimbAgent
from flycns_bridge.bus_spec import BITS_PER_PACKET, JOINTS_PER_LIMB, NUM_LIMBS
from flycns_bridge.policy import PolicyFolder
from flycns_sim.observation import split_observation


DIRECTIONS = ("up", "down")


def sent_key(direction: str, limb: int) -> str:
    """Info key that is 1 on the steps where `limb`'s packet in `direction` ("up"/"down") was sent."""
    return f"sent_{direction}_{limb}"


SENT_KEYS = tuple(tuple(sent_key(d, i) for i in range(NUM_LIMBS)) for d in DIRECTIONS)  # [direction][limb]
INFO_KEYS = ("bits_up", "bits_down", "mask_up", "mask_down", *(key for keys in SENT_KEYS for key in keys))


def _mask(bits: Iterable[bool]) -> int:
    return int(sum(1 << i for i, b in enumerate(bits) if b))


class PolicyController:
    """controller.reset(episode_ids), then controller(obs, step) -> (actions (N,12), info).

    info (INFO_KEYS, each (N,)): bits per direction, the sent masks (bit i = limb i) and, per limb
    and direction, 1 where that packet was sent (all 0 for a central policy: it has no bus).
    """

    def __init__(self, policy: PolicyFolder) -> None:
        self.policy = policy
        if policy.modular:
            self._limb_module = policy.load_module("limb.pt")
            self._coordinator_module = policy.load_module("coordinator.pt")
        else:
            self._central_module = policy.load_module("central.pt")
        self.resets: list = []

    def reset(self, episode_ids: np.ndarray) -> None:
        self.resets = []
        for episode in np.asarray(episode_ids, dtype=np.int64):
            if self.policy.modular:
                limbs = [LimbAgent(self._limb_module, i, self.policy.gate_up) for i in range(NUM_LIMBS)]
                agents = (limbs, CoordinatorAgent(self._coordinator_module, self.policy.gate_down))
            else:
                agents = CentralAgent(self._central_module)
            for agent in (agents[0] + [agents[1]]) if self.policy.modular else [agents]:
                agent.reset(int(episode))
            self.resets.append(agents)

    def __call__(self, obs: dict, step: int) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        state = np.asarray(obs["state"], dtype=np.float32)
        n = state.shape[0]
        if len(self.resets) != n:
            raise RuntimeError(f"controller reset for {len(self.resets)} resets, called with {n}")
        actions = np.zeros((n, NUM_LIMBS * JOINTS_PER_LIMB), dtype=np.float32)
        info = {key: np.zeros(n) for key in INFO_KEYS}
        for r in range(n):
            if not self.policy.modular:
                actions[r] = self.resets[r].act(state[r])
                continue
            limbs, coordinator = self.resets[r]
            limb_obs, global_obs = split_observation(state[r])
            sent_up = {}
            for i, limb in enumerate(limbs):
                msg, send, _ = limb.ascend(limb_obs[i], step)
                if send:
                    sent_up[i] = msg
            coordinator.receive_ascending(sent_up)
            msgs, send_down, _ = coordinator.coordinate(global_obs, step)
            for i, limb in enumerate(limbs):
                limb.receive_descending(msgs[i] if send_down[i] else None)
                actions[r, i * JOINTS_PER_LIMB:(i + 1) * JOINTS_PER_LIMB] = limb.act()
            # plain lists of bools: this runs per reset and step, where numpy's per-call cost dominates
            up = [i in sent_up for i in range(NUM_LIMBS)]
            down = [bool(s) for s in send_down]
            info["bits_up"][r] = BITS_PER_PACKET * sum(up)
            info["bits_down"][r] = BITS_PER_PACKET * sum(down)
            info["mask_up"][r], info["mask_down"][r] = _mask(up), _mask(down)
            for keys, sent in zip(SENT_KEYS, (up, down)):  # the same gate decisions as the bits
                for key, s in zip(keys, sent):
                    info[key][r] = s
        return actions, info
