"""Per-node step logic of the FlyCNS control loop, one object per limb or coordinator.

A control step runs in causal order: sense -> ascend -> coordinate -> descend -> act.
`LimbAgent` holds one limb's share (ascend and act, plus its descending cache) and
`CoordinatorAgent` the coordinator's (its four ascending caches, coordinate and descend).
The ROS limb and coordinator nodes wrap exactly these objects, and the in-process evaluator
runs one set of them per evaluation reset, so both compute the same system bit for bit:
every artifact call has batch size 1, as in a node (batched matrix products round differently).

The agents take the exported TorchScript modules and a `GateSpec`; they know nothing of ROS.

Each sender also keeps its own channels' ages (steps since it last sent on them, with the cache's
rule, message_cache.update_age): the limb its ascending channel, the coordinator its four
descending ones. Routers that see their channel's age (policies/README.md) are given these; in
lockstep they equal the receivers' cache ages, with no bit on the bus. Under a diffused gate
(gating.CREDIT_MODES) each sender likewise keeps its channels' credits (gating.update_credit),
reset per episode to gating.initial_credit; a packet the hard budget cap refused is not sent for
the credit either. A sender whose gate draws uniforms draws an episode's ahead (gating.EpisodeDraws):
the same numbers as drawing them per step, without numpy's per-call cost on every decision.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from . import message_cache
from .bus_spec import JOINTS_PER_LIMB, NUM_LIMBS, PAYLOAD_FLOATS, Direction
from . import gating
from .gating import GateSpec


def _torch():
    import torch  # deferred: flycns_bridge imports without torch for the codec and bus tools

    # Batch-1 calls of small networks gain nothing from intra-op threads, and two threads
    # collapse (about 10x slower) as soon as another process holds a core (docs/toolchain.md).
    # Every artifact call runs under inference_mode rather than no_grad: it also skips the
    # autograd dispatch layer, about a tenth of a batch-1 call (same kernels, same numbers).
    if torch.get_num_threads() != 1:
        torch.set_num_threads(1)
    return torch


WARM_UP_CALLS = 3


def router_ages(module: Any, age: Any) -> tuple:
    """The extra arguments of a module whose router sees its own channel's age, `(age,)`, else `()`:
    artifacts exported before the option have no such attribute."""
    return (age,) if getattr(module, "router_sees_age", False) else ()


def _episode_draws(draws: gating.EpisodeDraws | None, gate: GateSpec, episode: int, limbs: np.ndarray,
                   direction: Direction) -> gating.EpisodeDraws | None:
    """The sender's drawn-ahead gate uniforms (gating.EpisodeDraws) for this episode under `gate`:
    `draws` when it still fits (the episode or the gate may have changed since), else new ones;
    None for gates that draw none."""
    if not gate.draws_uniforms:
        return None
    if draws is None or draws.episode != episode or draws.seed != gate.seed:
        draws = gate.episode_draws(episode, limbs, direction)
    return draws


def _warm_up(call) -> None:
    """Run a TorchScript call a few times on zeros before the first real step.

    The profiling executor runs the first calls of a method in profiling mode and then builds its
    optimized plan, which made the first control steps several times slower than the rest (late
    packets at the start of every realtime run). The kernels are the same, so results are not changed."""
    torch = _torch()
    with torch.inference_mode():
        for _ in range(WARM_UP_CALLS):
            call(torch)


class LimbAgent:
    """One limb: encoder, ascending message and gate, descending cache, motor head."""

    def __init__(self, limb_module: Any, limb: int, gate: GateSpec) -> None:
        if not 0 <= limb < NUM_LIMBS:
            raise ValueError(f"limb {limb} outside 0..{NUM_LIMBS - 1}")
        self.module = limb_module
        self.limb = limb
        self.gate = gate
        self._limb_id = _torch().tensor([limb], dtype=_torch().int64)
        self._limbs = np.array([limb])
        width = limb_module.obs_mean.shape[-1]  # the artifact's own input width (normalizer buffer)
        never = lambda t: t.full((1,), message_cache.AGE_CAP)
        _warm_up(lambda t: limb_module.act(
            limb_module.ascend(t.zeros(1, width), self._limb_id, *router_ages(limb_module, never(t)))[0],
            t.zeros(1, PAYLOAD_FLOATS), never(t)))
        self.reset(0)

    def reset(self, episode: int) -> None:
        cache, age = message_cache.initial_cache(1, 1)
        self.episode = episode
        self.down_cache, self.down_age = cache[:, 0], age[:, 0]  # (1, 32), (1,)
        self.up_age = age[:, 0].copy()  # (1,): this limb's own record of its ascending channel
        self._up_age_entering = self.up_age
        # (1,) its credit (diffused gates only), and the credit and p_eff entering this step's
        # decision, from which withhold() redoes the update with nothing sent
        self.up_credit = gating.initial_credit(self._limbs, Direction.ASCENDING) if self.gate.keeps_credit else None
        self._up_credit_entering, self._up_p = self.up_credit, None
        self._up_draws = None  # gating.EpisodeDraws of this episode, made at its first decision
        self._h = None

    def ascend(self, limb_obs: np.ndarray, step: int) -> tuple[np.ndarray, bool, float]:
        """Encode this step's observation (9,); return (ascending message, send?, p_eff)."""
        torch = _torch()
        with torch.inference_mode():
            obs = torch.from_numpy(np.asarray(limb_obs, dtype=np.float32).reshape(1, -1))
            ages = router_ages(self.module, torch.from_numpy(self.up_age))
            self._h, msg, logit = self.module.ascend(obs, self._limb_id, *ages)
        self._up_draws = _episode_draws(self._up_draws, self.gate, self.episode, self._limbs, Direction.ASCENDING)
        g, p = self.gate.decide(logit.numpy(), self.episode, step, self._limbs, Direction.ASCENDING,
                                credit=self.up_credit, draws=self._up_draws)
        self._up_age_entering, self.up_age = self.up_age, message_cache.update_age(self.up_age, g)
        if self.up_credit is not None:
            self._up_credit_entering, self._up_p = self.up_credit, p
            self.up_credit = gating.update_credit(self.up_credit, p, g)
        return msg.numpy().reshape(PAYLOAD_FLOATS), bool(g[0]), float(p[0])

    def withhold(self) -> None:
        """The packet this step's gate chose was not published (the node's hard budget cap
        refused it): the channel's age and credit go on as for a silent step."""
        silent = np.zeros(1, dtype=bool)
        self.up_age = message_cache.update_age(self._up_age_entering, silent)
        if self.up_credit is not None:
            self.up_credit = gating.update_credit(self._up_credit_entering, self._up_p, silent)

    def receive_descending(self, msg: np.ndarray | None) -> None:
        """Update the descending cache: `msg` if a packet arrived this step, else None."""
        sent = np.array([msg is not None])
        fresh = self.down_cache if msg is None else np.asarray(msg, np.float32).reshape(1, -1)
        self.down_cache, self.down_age = message_cache.update_cache(
            self.down_cache, self.down_age, fresh, sent
        )

    def act(self) -> np.ndarray:
        """Joint actions (3,) from this step's encoding and the descending cache."""
        if self._h is None:
            raise RuntimeError("act() before ascend() in this step")
        torch = _torch()
        with torch.inference_mode():
            action = self.module.act(
                self._h, torch.from_numpy(self.down_cache), torch.from_numpy(self.down_age)
            )
        self._h = None
        return action.numpy().reshape(JOINTS_PER_LIMB)


class CoordinatorAgent:
    """The coordinator: ascending caches, global representation, descending messages and gates."""

    def __init__(self, coordinator_module: Any, gate: GateSpec) -> None:
        self.module = coordinator_module
        self.gate = gate
        self._limbs = np.arange(NUM_LIMBS)
        width = coordinator_module.obs_mean.shape[-1]
        never = lambda t: t.full((1, NUM_LIMBS), message_cache.AGE_CAP)
        _warm_up(lambda t: coordinator_module.coordinate(t.zeros(1, width), t.zeros(1, NUM_LIMBS, PAYLOAD_FLOATS),
                                                         never(t), *router_ages(coordinator_module, never(t))))
        self.reset(0)

    def reset(self, episode: int) -> None:
        self.episode = episode
        self.up_cache, self.up_age = message_cache.initial_cache(1)  # (1, 4, 32), (1, 4)
        self.down_age = self.up_age.copy()  # (1, 4): its own record of the four descending channels
        self._down_age_entering, self._down_sent = self.down_age, np.zeros(NUM_LIMBS, dtype=bool)
        # (4,) the four descending credits (diffused gates only), as LimbAgent keeps its one
        self.down_credit = (gating.initial_credit(self._limbs, Direction.DESCENDING) if self.gate.keeps_credit
                            else None)
        self._down_credit_entering, self._down_p = self.down_credit, None
        self._down_draws = None  # gating.EpisodeDraws of this episode, made at its first decision

    def receive_ascending(self, msgs: dict[int, np.ndarray]) -> None:
        """Update the four ascending caches with this step's packets, keyed by limb."""
        sent = np.zeros((1, NUM_LIMBS), dtype=bool)
        fresh = self.up_cache.copy()
        for limb, msg in msgs.items():
            sent[0, limb] = True
            fresh[0, limb] = np.asarray(msg, np.float32).reshape(PAYLOAD_FLOATS)
        self.up_cache, self.up_age = message_cache.update_cache(self.up_cache, self.up_age, fresh, sent)

    def coordinate(self, global_obs: np.ndarray, step: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Descending messages (4, 32), send decisions (4,) and p_eff (4,) for this step."""
        torch = _torch()
        with torch.inference_mode():
            obs = torch.from_numpy(np.asarray(global_obs, dtype=np.float32).reshape(1, -1))
            _, msg, logit = self.module.coordinate(
                obs, torch.from_numpy(self.up_cache), torch.from_numpy(self.up_age),
                *router_ages(self.module, torch.from_numpy(self.down_age))
            )
        self._down_draws = _episode_draws(self._down_draws, self.gate, self.episode, self._limbs, Direction.DESCENDING)
        g, p = self.gate.decide(logit.numpy(), self.episode, step, self._limbs, Direction.DESCENDING,
                                credit=self.down_credit, draws=self._down_draws)
        self._down_age_entering, self._down_sent = self.down_age, g.copy()
        self.down_age = message_cache.update_age(self.down_age, self._down_sent[None])
        if self.down_credit is not None:
            self._down_credit_entering, self._down_p = self.down_credit, p
            self.down_credit = gating.update_credit(self.down_credit, p, self._down_sent)
        return msg.numpy().reshape(NUM_LIMBS, PAYLOAD_FLOATS), g, p

    def withhold(self, limb: int) -> None:
        """Limb `limb`'s packet that this step's gate chose was not published (the node's hard
        budget cap refused it): that channel's age and credit go on as for a silent step."""
        self._down_sent[limb] = False
        self.down_age = message_cache.update_age(self._down_age_entering, self._down_sent[None])
        if self.down_credit is not None:
            self.down_credit = gating.update_credit(self._down_credit_entering, self._down_p, self._down_sent)


class CentralAgent:
    """The Central baseline: one actor on the 48-vector, no bus traffic."""

    def __init__(self, central_module: Any) -> None:
        self.module = central_module
        _warm_up(lambda t: central_module(t.zeros(1, central_module.obs_mean.shape[-1])))

    def reset(self, episode: int) -> None:
        self.episode = episode

    def act(self, state: np.ndarray) -> np.ndarray:
        torch = _torch()
        with torch.inference_mode():
            obs = torch.from_numpy(np.asarray(state, dtype=np.float32).reshape(1, -1))
            return self.module(obs).numpy().reshape(NUM_LIMBS * JOINTS_PER_LIMB)
