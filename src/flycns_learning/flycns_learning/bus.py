"""One control step of the FlyCNS bus, batched: the single definition of the causal order.

    limb ascend -> ascending gates -> ascending cache update -> coordinator on the cached
    messages -> descending gates -> descending cache update -> limb act

``bus_step`` takes the limb and coordinator either as the training modules (model.LimbModule /
CoordinatorModule) or as the exported TorchScript artifacts (same method names and signatures),
so training, the in-process evaluator and (per node) the ROS graph run the same logic.

Gate decisions are supplied by callables ``logits (B,4) -> g (B,4) float {0,1}``:
  * ``SampledGates`` draws them with flycns_bridge.gating.gate_decision (rollouts, evaluation);
  * ``StoredGates`` returns gates recorded in a rollout (PPO re-evaluation: never resampled);
  * ``StraightThroughGates`` draws like SampledGates and passes gradients to the routers
    (gated DAgger, gated_dagger.py).

A single ROS node runs its slice of the same sequence (see policies/README.md, "Bus step"):
  limb i:       h, m_up, l_up = limb.ascend(o_i, [i][, age_up_i]); g = gate_decision(mode, l_up[:, None],
                limbs=[i], direction=ASCENDING, ...); publish m_up iff g
  coordinator:  update_cache with the packets received this step; coordinate(...[, age_down]);
                g = gate_decision(mode, logit_down, direction=DESCENDING, ...); publish per limb
  limb i:       update_cache with the descending packet (if any); a = limb.act(h, m_bar, age)
The bracketed ages are passed to routers that see their own channel's age (model.ModularDims.
router_sees_age): the senders' records of it entering the step (flycns_bridge.agents).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from flycns_bridge import gating
from flycns_bridge.agents import router_ages
from flycns_bridge.bus_spec import NUM_LIMBS, PAYLOAD_FLOATS, Direction
from flycns_bridge.message_cache import AGE_CAP, update_cache



@dataclass
class BusState:
    """Receiver-side caches (torch, float32): coordinator's ascending, limbs' descending."""

    up_msg: torch.Tensor  # (B, 4, 32)
    up_age: torch.Tensor  # (B, 4)
    down_msg: torch.Tensor  # (B, 4, 32)
    down_age: torch.Tensor  # (B, 4)

    @staticmethod
    def initial(batch: int) -> "BusState":
        z = lambda: torch.zeros(batch, NUM_LIMBS, PAYLOAD_FLOATS)
        a = lambda: torch.full((batch, NUM_LIMBS), AGE_CAP)
        return BusState(z(), a(), z(), a())

    def after_reset(self, done: torch.Tensor) -> "BusState":
        """These caches with the rows done=True back at episode start (zeros, age cap).

        A new state: the inputs are left as they are, so stored rollout caches and the autograd
        graph of an unrolled window (gated_dagger) stay intact."""
        rows = done.reshape(-1, 1)
        msg = lambda t: torch.where(rows[..., None], torch.zeros((), dtype=t.dtype), t)
        age = lambda t: torch.where(rows, torch.tensor(AGE_CAP, dtype=t.dtype), t)
        return BusState(msg(self.up_msg), age(self.up_age), msg(self.down_msg), age(self.down_age))

    def index(self, idx) -> "BusState":
        return BusState(self.up_msg[idx], self.up_age[idx], self.down_msg[idx], self.down_age[idx])


GateFn = Callable[[torch.Tensor], torch.Tensor]


class SampledGates:
    """Draw one direction's gates as its GateSpec decides (counter-based in stochastic mode)."""

    def __init__(self, spec: gating.GateSpec, direction: Direction, episode_ids: np.ndarray, steps: np.ndarray):
        self.spec, self.direction, self.episode_ids, self.steps = spec, direction, episode_ids, steps

    def __call__(self, logits: torch.Tensor) -> torch.Tensor:
        g, _ = self.spec.decide_batch(logits.detach().double().numpy(), self.episode_ids, self.steps, self.direction)
        return torch.from_numpy(g.astype(np.float32))


class StoredGates:
    def __init__(self, g: torch.Tensor):
        self.g = g

    def __call__(self, logits: torch.Tensor) -> torch.Tensor:
        return self.g


class StraightThroughGates:
    """Gates for backpropagation through the bus: the forward value is the stochastic draw
    (u < p, as SampledGates decides with the same uniforms u), the gradient is that of p
    (straight-through estimator). `p` keeps the last send probabilities for the budget term."""

    def __init__(self, u: torch.Tensor):
        self.u, self.p = u, None

    def __call__(self, logits: torch.Tensor) -> torch.Tensor:
        self.p = gating.gate_probability(logits, 0.0)
        hard = (self.u < self.p).to(self.p.dtype)
        return hard + self.p - self.p.detach()


@dataclass
class BusOut:
    action_mean: torch.Tensor  # (B, 12)
    logit_up: torch.Tensor  # (B, 4)
    logit_down: torch.Tensor  # (B, 4)
    g_up: torch.Tensor  # (B, 4) float {0,1}
    g_down: torch.Tensor  # (B, 4)
    state: BusState  # caches after this step


def bus_step(limb, coordinator, limb_obs: torch.Tensor, global_obs: torch.Tensor, state: BusState,
             gate_up: GateFn, gate_down: GateFn) -> BusOut:
    """One batched control step; limb_obs (B,4,9), global_obs (B,12) raw observations."""
    b = limb_obs.shape[0]
    limb_id = torch.arange(NUM_LIMBS).repeat(b)
    # routers that see their channel's age get it entering the step: the receivers' cache ages
    # before this step's gates, which in lockstep are the senders' own records
    h, m_up, l_up = limb.ascend(limb_obs.reshape(b * NUM_LIMBS, -1), limb_id,
                                *router_ages(limb, state.up_age.reshape(b * NUM_LIMBS)))
    m_up, l_up = m_up.reshape(b, NUM_LIMBS, -1), l_up.reshape(b, NUM_LIMBS)
    g_up = gate_up(l_up)  # ascending gates FIRST ...
    up_msg, up_age = update_cache(state.up_msg, state.up_age, m_up, g_up)
    _, m_down, l_down = coordinator.coordinate(global_obs, up_msg, up_age,  # ... on the updated cache
                                               *router_ages(coordinator, state.down_age))
    g_down = gate_down(l_down)
    down_msg, down_age = update_cache(state.down_msg, state.down_age, m_down, g_down)
    a = limb.act(h, down_msg.reshape(b * NUM_LIMBS, -1), down_age.reshape(b * NUM_LIMBS))
    return BusOut(a.reshape(b, NUM_LIMBS * 3), l_up, l_down, g_up, g_down, BusState(up_msg, up_age, down_msg, down_age))
