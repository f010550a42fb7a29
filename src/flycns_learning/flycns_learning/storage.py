"""The rollout storage: one PPO iteration's (T, N, ...) tensors, preallocated once per run.

Per step it keeps what the update needs to re-evaluate the step exactly: the observations, the
action and its log-probability (Gaussian and gates), the reward and episode end, and for modular
policies the receiver caches BEFORE the step and the gate samples that were drawn; under a diffused
gate also the senders' credits BEFORE the step (PPO's log-probability is taken at them, never
recomputed).
"""
from __future__ import annotations

from typing import Iterator

import torch

from flycns_bridge.bus_spec import JOINTS_PER_LIMB, NUM_LIMBS, PAYLOAD_FLOATS
from flycns_sim.observation import PRIVILEGED_DIM, STATE_DIM

from .bus import BusState

ACTION_DIM = NUM_LIMBS * JOINTS_PER_LIMB


class RolloutStorage:
    def __init__(self, steps: int, envs: int, modular: bool, credit: bool = False):
        z = lambda *shape: torch.zeros(steps, envs, *shape)
        self.steps, self.envs = steps, envs
        self.state, self.priv, self.action = z(STATE_DIM), z(PRIVILEGED_DIM), z(ACTION_DIM)
        self.logp, self.value, self.reward, self.done = z(), z(), z(), z()
        # credit (diffused gates): float64, as BusState and the agents keep it
        c = lambda: torch.zeros(steps, envs, NUM_LIMBS, dtype=torch.float64) if credit else None
        self.bus = (BusState(z(NUM_LIMBS, PAYLOAD_FLOATS), z(NUM_LIMBS), z(NUM_LIMBS, PAYLOAD_FLOATS), z(NUM_LIMBS),
                             c(), c())
                    if modular else None)
        self.g_up, self.g_down = (z(NUM_LIMBS), z(NUM_LIMBS)) if modular else (None, None)
        self.advantages = self.returns = None
        self.p_min, self.stats, self.step = 1.0, {}, 0

    def clear(self) -> None:
        self.step, self.advantages, self.returns, self.stats = 0, None, None, {}

    def add(self, state, priv, action, logp, reward, done, bus: BusState | None = None, g_up=None, g_down=None) -> None:
        t = self.step
        if t >= self.steps:
            raise IndexError(f"the storage holds {self.steps} steps; clear() it first")
        for name, value in (("state", state), ("priv", priv), ("action", action), ("logp", logp), ("reward", reward),
                            ("done", done)):
            getattr(self, name)[t] = value
        if self.bus is not None:
            for name in self._bus_fields():
                getattr(self.bus, name)[t] = getattr(bus, name)
            self.g_up[t], self.g_down[t] = g_up, g_down
        self.step = t + 1

    def flatten(self) -> dict[str, torch.Tensor]:
        """Every per-step tensor as (T * N, ...), the update's view."""
        f = lambda x: x.reshape(-1, *x.shape[2:])
        flat = dict(state=f(self.state), priv=f(self.priv), action=f(self.action), logp=f(self.logp),
                    adv=f(self.advantages), ret=f(self.returns))
        if self.bus is not None:
            flat.update({name: f(getattr(self.bus, name)) for name in self._bus_fields()},
                        g_up=f(self.g_up), g_down=f(self.g_down))
        return flat

    def _bus_fields(self) -> tuple[str, ...]:
        """The BusState fields kept per step: the caches, and the credits when the storage has them."""
        credit = ("up_credit", "down_credit") if self.bus.up_credit is not None else ()
        return ("up_msg", "up_age", "down_msg", "down_age", *credit)

    def minibatches(self, epochs: int, count: int, gen: torch.Generator) -> Iterator[dict[str, torch.Tensor]]:
        """`epochs` passes, each over `count` minibatches of a fresh permutation drawn from `gen`."""
        flat = self.flatten()
        n = flat["state"].shape[0]
        for _ in range(epochs):
            for idx in torch.randperm(n, generator=gen).chunk(count):
                yield {k: v[idx] for k, v in flat.items()}


def compute_gae(r: RolloutStorage, last_value: torch.Tensor, gamma: float, lam: float) -> None:
    """Generalized advantage estimates and returns into r.advantages and r.returns."""
    adv = torch.zeros_like(r.reward)
    last = torch.zeros_like(last_value)
    for t in reversed(range(r.reward.shape[0])):
        next_v = last_value if t == r.reward.shape[0] - 1 else r.value[t + 1]
        nonterminal = 1.0 - r.done[t]
        delta = r.reward[t] + gamma * next_v * nonterminal - r.value[t]
        last = delta + gamma * lam * nonterminal * last
        adv[t] = last
    r.advantages, r.returns = adv, adv + r.value
