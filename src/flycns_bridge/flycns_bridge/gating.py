"""Send gates of the FlyCNS bus: one definition, used by training, the evaluator and the ROS nodes.

A gate decides, per control step, per limb and per direction, whether a packet is sent.

Modes (``GateMode``):
  * ``full``          -- always send (the FULL reference, and every method while p_min = 1).
  * ``stochastic``    -- send iff ``u < p_eff`` with ``u = counter_rng.uniform(GATE_STREAM, seed,
                         episode, step, limb, direction)``; this is the training distribution and
                         the default for evaluation.
  * ``deterministic`` -- send iff ``p_eff >= 0.5`` (no randomness at all).
  * ``periodic``      -- a fixed schedule ``periodic_send(step, limb, direction, rate)``; the router
                         logits are ignored.
  * ``diffused``      -- error diffusion: each channel's sender keeps a credit c (a float, no bit
                         on the bus) and sends iff ``u < clip(c + p_eff, 0, 1)`` (the same u as
                         ``stochastic``), then ``c <- c + p_eff - g``. The packets sent track the
                         running sum of p_eff within one packet per channel (c stays in (-1, 1)),
                         so a router's rate arrives as regular gaps, not a coin's geometric ones
                         (docs/experiments.md, "Why learned gating trails").
  * ``diffused_deterministic`` -- the threshold form of ``diffused``: send iff ``c + p_eff >= 1``
                         (what a diffused policy's "deterministic" evaluation runs,
                         ``deterministic_form``). At a constant p_eff = r it is PERIODIC's
                         schedule at rate r on every step but step 0 (``initial_credit``).

Credit (``diffused`` modes): ``initial_credit`` gives c at episode start, PERIODIC's phase
phi(limb, direction), so the channels keep PERIODIC's stagger. Step 0 follows the same rule as
every other step (nothing is forced, unlike PERIODIC's step 0): the rule, and so PPO's
log-probability, is the same at every step, and the first packet comes no later than a regular
gap would bring it. A packet that was decided but not published (the hard budget cap) is not
sent for the credit: ``update_credit`` with g = 0, so the channel still owes it.

The effective send probability mixes in a floor used by the training curriculum:
``p_eff = p_min + (1 - p_min) * sigmoid(logit)``; at deployment p_min is the value recorded in the
policy manifest (0 for a finished FlyCNS/ASYM policy).

Cost: every sent packet costs ``BITS_PER_PACKET`` (1028) logical bits, so the bits of one
direction in one step are ``1028 * sum_i g_i``.

All functions accept numpy arrays; ``gate_probability`` and ``bernoulli_log_prob`` also accept
torch tensors (training needs gradients through them), using the same formula.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Sequence

import numpy as np

from . import counter_rng
from .bus_spec import BITS_PER_PACKET, NUM_LIMBS, Direction

# Stream id of the gate draws in counter_rng.uniform(GATE_STREAM, seed, episode, step, limb, dir).
# flycns_sim.randomness reserves streams 1..9 for the gates (the env's own streams are 100+).
GATE_STREAM = 1


class GateMode(str, Enum):
    FULL = "full"
    STOCHASTIC = "stochastic"
    DETERMINISTIC = "deterministic"
    PERIODIC = "periodic"
    DIFFUSED = "diffused"
    DIFFUSED_DETERMINISTIC = "diffused_deterministic"


# The modes whose senders keep a credit per channel (passed to gate_decision as `credit`).
CREDIT_MODES = (GateMode.DIFFUSED, GateMode.DIFFUSED_DETERMINISTIC)


def deterministic_form(mode: GateMode | str) -> GateMode:
    """The no-randomness version of a mode: the threshold form for ``diffused`` (its credit still
    decides), ``deterministic`` (p_eff >= 0.5) for the others."""
    return GateMode.DIFFUSED_DETERMINISTIC if GateMode(mode) in CREDIT_MODES else GateMode.DETERMINISTIC


def _sigmoid(x):
    if isinstance(x, np.ndarray) or np.isscalar(x):
        x = np.asarray(x, dtype=np.float64)
        # numerically stable logistic for numpy; exp(-|x|) is taken once (the same values as taking
        # it per branch: a batch-1 gate call is dominated by numpy's per-call overhead)
        e = np.exp(-np.abs(x))
        return np.where(x >= 0, 1.0 / (1.0 + e), e / (1.0 + e))
    return x.sigmoid()  # torch.Tensor


def gate_probability(logit, p_min: float = 0.0):
    """p_eff = p_min + (1 - p_min) * sigmoid(logit); numpy (float64) or torch (keeps dtype, grad)."""
    return p_min + (1.0 - p_min) * _sigmoid(logit)


def gate_uniforms(seed: int, episode_ids, steps, direction: int, num_limbs: int = NUM_LIMBS) -> np.ndarray:
    """Counter-based uniforms for a batch: shape (B, num_limbs).

    episode_ids, steps: (B,) integers (the step is the control step inside the episode).
    The value for (seed, episode, step, limb, direction) never depends on the batch layout.
    """
    ep = np.asarray(episode_ids, dtype=np.int64).reshape(-1, 1)
    st = np.asarray(steps, dtype=np.int64).reshape(-1, 1)
    limbs = np.arange(num_limbs, dtype=np.int64).reshape(1, -1)
    return counter_rng.uniform(GATE_STREAM, int(seed), ep, st, limbs, int(direction))


# Steps of gate uniforms an EpisodeDraws draws at once. Only a block size: the draws are the same
# for any block, and an episode of any length draws as many blocks as it needs.
DRAW_BLOCK = 1000


class EpisodeDraws:
    """The gate uniforms of one sender's channels in one episode, drawn ahead a block of steps at a time.

    A sender decides one step at a time, and drawing its uniforms per step costs tens of microseconds
    of numpy overhead for a handful of numbers (most of a batch-1 gate decision). counter_rng is an
    elementwise integer hash of the coordinates, so a block's entry for a step is bitwise the draw a
    per-step call gives (gate_uniforms' batch-layout independence); only when it is computed differs.
    """

    def __init__(self, seed: int, episode: int, limbs: Sequence[int] | np.ndarray, direction: int,
                 block: int = DRAW_BLOCK) -> None:
        self.seed, self.episode, self.direction = int(seed), int(episode), int(direction)
        self.limbs = np.asarray(limbs, dtype=np.int64).reshape(1, -1)
        self.limb_list = self.limbs.ravel().tolist()  # for gate_decision's cheap check of the coordinates
        self.block = int(block)
        self._start, self._u = 0, None

    def at(self, step: int) -> np.ndarray:
        """u (1, L) of `step` for the limbs, as gate_decision would draw it."""
        step = int(step)
        if self._u is None or not self._start <= step < self._start + self.block:
            self._start = step
            steps = np.arange(step, step + self.block, dtype=np.int64).reshape(-1, 1)
            self._u = counter_rng.uniform(GATE_STREAM, self.seed, np.array([[self.episode]], dtype=np.int64),
                                          steps, self.limbs, self.direction)
        return self._u[step - self._start:step - self._start + 1]


def periodic_phase(limbs, direction: int) -> np.ndarray:
    """phi(limb, direction) = ((limb + 0.5 * direction) / NUM_LIMBS) mod 1: PERIODIC's phase offset,
    which staggers the four limbs and interleaves the two directions."""
    return np.mod((np.asarray(limbs, dtype=np.int64) + 0.5 * int(direction)) / NUM_LIMBS, 1.0)


def initial_credit(limbs, direction: int) -> np.ndarray:
    """A diffused channel's credit at episode start (float64, the shape of `limbs`): phi(limb,
    direction), so the threshold form at a constant rate is PERIODIC's schedule."""
    return periodic_phase(limbs, direction).astype(np.float64)


def diffused_probability(credit, p):
    """q = clip(c + p_eff, 0, 1): the diffused gate's send probability; numpy or torch (gradient of p
    where not clipped)."""
    if isinstance(p, np.ndarray) or np.isscalar(p):
        return np.clip(np.asarray(credit, dtype=np.float64) + p, 0.0, 1.0)
    return (credit.to(p.dtype) + p).clamp(0.0, 1.0)


def update_credit(credit, p, g):
    """c <- c + p_eff - g for a diffused channel; numpy (float64) or torch (credit's dtype).

    g is what was published: a packet the hard budget cap refused counts as 0 (it stays owed)."""
    if isinstance(credit, np.ndarray):
        return credit + np.asarray(p, dtype=np.float64) - np.asarray(g, dtype=np.float64)
    return credit + p.to(credit.dtype) - g.to(credit.dtype)


def periodic_send(steps, limbs, direction: int, rate: float) -> np.ndarray:
    """Fixed schedule: send when the phase-shifted counter ``step * rate + phi`` crosses an integer.

    Over T steps each channel sends round(T * rate) packets (+-1), evenly spaced. The phase offset
    ``phi(limb, direction) = ((limb + 0.5 * direction) / NUM_LIMBS) mod 1`` staggers the four limbs
    (and interleaves the two directions) so packets do not all go out in the same step. Step 0
    always sends, so a receiver never acts on the "never received" cache for long.
    rate >= 1 sends every step; rate <= 0 sends only at step 0.
    """
    steps = np.asarray(steps, dtype=np.int64)
    limbs = np.asarray(limbs, dtype=np.int64)
    if rate >= 1.0:
        return np.ones(np.broadcast(steps, limbs).shape, dtype=bool)
    phi = periodic_phase(limbs, direction)
    now = np.floor((steps + 1) * rate + phi)
    before = np.floor(steps * rate + phi)
    return (now > before) | (steps == 0)


def gate_decision(
    mode: GateMode | str,
    logit: np.ndarray | None,
    *,
    p_min: float = 0.0,
    seed: int = 0,
    episode_ids=None,
    steps=None,
    direction: int = Direction.ASCENDING,
    rate: float = 1.0,
    limbs=None,
    credit=None,
    draws: EpisodeDraws | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Send decisions g (bool, (B, L)) and the effective probability p_eff (float64, (B, L)).

    logit: (B, L) router logits (ignored by FULL and PERIODIC; may be None for them, then
    episode_ids/steps give the batch shape). limbs: which limb index each column is (default
    0..L-1) -- a single limb node passes its own index with L = 1.
    credit: (B, L) the channels' credits entering the step (CREDIT_MODES only; the caller advances
    it with update_credit(credit, p_eff, g)).
    draws: this sender's EpisodeDraws (one episode, batch 1, these limbs and this direction), which hold
    the same uniforms drawn ahead; without it they are drawn here.
    For FULL and PERIODIC, p_eff is reported as 1 and as the schedule's g respectively.
    """
    mode = GateMode(mode)
    steps_a = None if steps is None else np.asarray(steps, dtype=np.int64).reshape(-1, 1)
    if logit is not None:
        logit = np.asarray(logit, dtype=np.float64)
        shape = logit.shape
    else:
        shape = (steps_a.shape[0], NUM_LIMBS if limbs is None else np.size(limbs))
    if limbs is None:
        limbs_a = np.arange(shape[1], dtype=np.int64).reshape(1, -1)
    else:
        limbs_a = np.asarray(limbs, dtype=np.int64).reshape(1, -1)
    if mode is GateMode.FULL:
        return np.ones(shape, dtype=bool), np.ones(shape)
    if mode is GateMode.PERIODIC:
        g = np.broadcast_to(periodic_send(steps_a, limbs_a, direction, rate), shape).copy()
        return g, g.astype(np.float64)
    p = gate_probability(logit, p_min)
    if mode is GateMode.DETERMINISTIC:
        return p >= 0.5, p
    if mode in CREDIT_MODES:
        if credit is None:
            raise ValueError(f"gate mode {mode.value!r} needs the channels' credit")
        credit = np.broadcast_to(np.asarray(credit, dtype=np.float64), shape)
        if mode is GateMode.DIFFUSED_DETERMINISTIC:
            return credit + p >= 1.0, p
        p_send = diffused_probability(credit, p)
    else:
        p_send = p
    ep = np.asarray(episode_ids, dtype=np.int64).reshape(-1, 1)
    if draws is None:
        u = counter_rng.uniform(GATE_STREAM, int(seed), ep, steps_a, limbs_a, int(direction))
    else:
        # the drawn-ahead block must be of exactly these coordinates, or the draws would silently differ
        if (ep.shape != (1, 1) or steps_a.shape != (1, 1) or (draws.seed, draws.episode, draws.direction)
                != (int(seed), int(ep[0, 0]), int(direction)) or limbs_a.ravel().tolist() != draws.limb_list):
            raise ValueError("draws are not this decision's (seed, episode, limbs, direction)")
        u = draws.at(int(steps_a[0, 0]))
    return u < p_send, p


def bernoulli_log_prob(g, p, eps: float = 1e-6):
    """log P(g | p) for stored gate samples g in {0, 1}; numpy or torch (p clamped away from 0/1)."""
    if isinstance(p, np.ndarray) or np.isscalar(p):
        p = np.clip(p, eps, 1.0 - eps)
        return np.where(g > 0.5, np.log(p), np.log1p(-p))
    p = p.clamp(eps, 1.0 - eps)
    g = g.to(p.dtype)
    return g * p.log() + (1.0 - g) * (-p).log1p()


def bits(g) -> np.ndarray:
    """Logical bits sent in one step in one direction: 1028 * (number of packets), per batch row."""
    return BITS_PER_PACKET * np.asarray(g, dtype=np.int64).sum(axis=-1)


@dataclass(frozen=True)
class GateSpec:
    """How one direction's gates decide: the mode, the curriculum floor, the draws' seed and the
    periodic rate. Training, the evaluator and the nodes all decide through it."""

    mode: GateMode
    p_min: float = 0.0
    seed: int = 0
    rate: float = 1.0  # PERIODIC only

    @property
    def keeps_credit(self) -> bool:
        """Whether its senders keep a credit per channel (CREDIT_MODES)."""
        return self.mode in CREDIT_MODES

    def decide_batch(self, logit: np.ndarray | None, episode_ids, steps, direction: int, limbs=None,
                     credit=None, draws: EpisodeDraws | None = None) -> tuple[np.ndarray, np.ndarray]:
        """gate_decision for a batch: logit (B, L) or None, episode_ids and steps (B,), credit (B, L)."""
        return gate_decision(self.mode, logit, p_min=self.p_min, seed=self.seed, episode_ids=episode_ids, steps=steps,
                             direction=int(direction), rate=self.rate, limbs=limbs, credit=credit, draws=draws)

    @property
    def draws_uniforms(self) -> bool:
        """Whether its decisions use the counter-based uniforms (STOCHASTIC and DIFFUSED): only then is
        an EpisodeDraws worth making. A mode missing here would only draw per step, never differently."""
        return self.mode in (GateMode.STOCHASTIC, GateMode.DIFFUSED)

    def episode_draws(self, episode: int, limbs, direction: Direction) -> EpisodeDraws | None:
        """A sender's drawn-ahead uniforms for one episode (None for modes that draw none), for decide."""
        return EpisodeDraws(self.seed, episode, limbs, int(direction)) if self.draws_uniforms else None

    def decide(self, logit: np.ndarray | None, episode: int, step: int, limbs: np.ndarray,
               direction: Direction, credit: np.ndarray | None = None,
               draws: EpisodeDraws | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Send decisions and effective probabilities for `limbs` (1-D) at one step of one episode
        (credit: the limbs' credits, 1-D, for CREDIT_MODES; draws: episode_draws of this episode)."""
        g, p = self.decide_batch(None if logit is None else np.asarray(logit, dtype=np.float64).reshape(1, -1),
                                 np.array([episode]), np.array([step]), direction, limbs,
                                 None if credit is None else np.asarray(credit, dtype=np.float64).reshape(1, -1),
                                 draws)
        return g.reshape(-1), p.reshape(-1)
