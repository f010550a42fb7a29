"""One control step of the FlyCNS bus, batched: the single definition of the causal order.

    limb ascend -> ascending gates -> ascending cache update -> coordinator on the cached
    messages -> descending gates -> descending cache update -> limb act

``bus_step`` takes the limb and coordinator either as the training modules (model.LimbModule /
CoordinatorModule) or as the exported TorchScript artifacts (same method names and signatures),
so training, the in-process evaluator and (per node) the ROS graph run the same logic.

Gate decisions are supplied by callables ``(logits (B,4), credit (B,4) or None) -> (g (B,4) float
{0,1}, credit after the step or None)``; the credit is the diffused gate's (gating.CREDIT_MODES),
carried in BusState beside the caches, None for every other mode:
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
A diffused gate also passes the sender's credit entering the step (gate_decision(..., credit=c))
and advances it with gating.update_credit.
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



def initial_credits(direction: Direction) -> torch.Tensor:
    """(4,) float64: gating.initial_credit of the four channels of one direction."""
    return torch.from_numpy(gating.initial_credit(np.arange(NUM_LIMBS), int(direction)))


@dataclass
class BusState:
    """Receiver-side caches (torch, float32): coordinator's ascending, limbs' descending; and, for
    diffused gates only, the senders' credits (float64, as the agents keep them), else None."""

    up_msg: torch.Tensor  # (B, 4, 32)
    up_age: torch.Tensor  # (B, 4)
    down_msg: torch.Tensor  # (B, 4, 32)
    down_age: torch.Tensor  # (B, 4)
    up_credit: torch.Tensor | None = None  # (B, 4) the limbs' ascending credits
    down_credit: torch.Tensor | None = None  # (B, 4) the coordinator's descending credits

    @staticmethod
    def initial(batch: int, credit: bool = False) -> "BusState":
        """Every row at episode start; credit: with the diffused gates' credits (GateSpec.keeps_credit)."""
        z = lambda: torch.zeros(batch, NUM_LIMBS, PAYLOAD_FLOATS)
        a = lambda: torch.full((batch, NUM_LIMBS), AGE_CAP)
        c = lambda d: initial_credits(d).repeat(batch, 1) if credit else None
        return BusState(z(), a(), z(), a(), c(Direction.ASCENDING), c(Direction.DESCENDING))

    def after_reset(self, done: torch.Tensor) -> "BusState":
        """These caches (and credits) with the rows done=True back at episode start (zeros, age cap,
        initial credit).

        A new state: the inputs are left as they are, so stored rollout caches and the autograd
        graph of an unrolled window (gated_dagger) stay intact."""
        rows = done.reshape(-1, 1)
        msg = lambda t: torch.where(rows[..., None], torch.zeros((), dtype=t.dtype), t)
        age = lambda t: torch.where(rows, torch.tensor(AGE_CAP, dtype=t.dtype), t)
        credit = lambda t, d: None if t is None else torch.where(rows, initial_credits(d).to(t.dtype), t)
        return BusState(msg(self.up_msg), age(self.up_age), msg(self.down_msg), age(self.down_age),
                        credit(self.up_credit, Direction.ASCENDING), credit(self.down_credit, Direction.DESCENDING))

    def index(self, idx) -> "BusState":
        pick = lambda t: None if t is None else t[idx]
        return BusState(self.up_msg[idx], self.up_age[idx], self.down_msg[idx], self.down_age[idx],
                        pick(self.up_credit), pick(self.down_credit))


GateFn = Callable[[torch.Tensor, "torch.Tensor | None"], "tuple[torch.Tensor, torch.Tensor | None]"]


class SampledGates:
    """Draw one direction's gates as its GateSpec decides (counter-based in stochastic mode)."""

    def __init__(self, spec: gating.GateSpec, direction: Direction, episode_ids: np.ndarray, steps: np.ndarray):
        self.spec, self.direction, self.episode_ids, self.steps = spec, direction, episode_ids, steps

    def __call__(self, logits: torch.Tensor, credit: torch.Tensor | None = None
                 ) -> tuple[torch.Tensor, torch.Tensor | None]:
        if self.spec.keeps_credit != (credit is not None):
            raise ValueError(f"gate mode {self.spec.mode.value!r} with credit {'given' if credit is not None else 'None'}")
        c = None if credit is None else credit.numpy()
        g, p = self.spec.decide_batch(logits.detach().double().numpy(), self.episode_ids, self.steps, self.direction,
                                      credit=c)
        after = None if c is None else torch.from_numpy(gating.update_credit(c, p, g))
        return torch.from_numpy(g.astype(np.float32)), after


class StoredGates:
    """Replays recorded gates. The credit after the step is not known without p_eff: None (its
    callers, PPO's re-evaluation and gated DAgger's replay of a schedule, need none)."""

    def __init__(self, g: torch.Tensor):
        self.g = g

    def __call__(self, logits: torch.Tensor, credit: torch.Tensor | None = None
                 ) -> tuple[torch.Tensor, torch.Tensor | None]:
        return self.g, None


class StraightThroughGates:
    """Gates for backpropagation through the bus: the forward value is the draw (u < p, as
    SampledGates decides with the same uniforms u; diffused, given the credit: u < clip(c + p, 0, 1)),
    the gradient is that of p (straight-through estimator). The credit goes on detached: it is the
    sender's bookkeeping, not a path for the imitation error. `p` keeps the last send probabilities
    for the budget term."""

    def __init__(self, u: torch.Tensor):
        self.u, self.p = u, None

    def __call__(self, logits: torch.Tensor, credit: torch.Tensor | None = None
                 ) -> tuple[torch.Tensor, torch.Tensor | None]:
        self.p = gating.gate_probability(logits, 0.0)
        p_send = self.p if credit is None else gating.diffused_probability(credit, self.p)
        hard = (self.u < p_send).to(self.p.dtype)
        after = None if credit is None else gating.update_credit(credit, self.p.detach(), hard)
        return hard + self.p - self.p.detach(), after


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
    g_up, up_credit = gate_up(l_up, state.up_credit)  # ascending gates FIRST ...
    up_msg, up_age = update_cache(state.up_msg, state.up_age, m_up, g_up)
    _, m_down, l_down = coordinator.coordinate(global_obs, up_msg, up_age,  # ... on the updated cache
                                               *router_ages(coordinator, state.down_age))
    g_down, down_credit = gate_down(l_down, state.down_credit)
    down_msg, down_age = update_cache(state.down_msg, state.down_age, m_down, g_down)
    a = limb.act(h, down_msg.reshape(b * NUM_LIMBS, -1), down_age.reshape(b * NUM_LIMBS))
    after = BusState(up_msg, up_age, down_msg, down_age, up_credit, down_credit)
    return BusOut(a.reshape(b, NUM_LIMBS * 3), l_up, l_down, g_up, g_down, after)
