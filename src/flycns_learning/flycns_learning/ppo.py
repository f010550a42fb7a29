"""PPO with gated communication (paper eq. 11-14): the rollout, the loss and the update.

Read top to bottom like CleanRL's ppo_continuous_action: ``collect_rollout`` fills a ``Rollout``,
``compute_gae`` turns it into advantages, ``ppo_update`` is the update rule. The loss is

    L = L_clip(ratio of  pi(a) * prod Bern(g_up) * prod Bern(g_down))   # gates are actions
        + c_v * 0.5 (V - R)^2 - c_H * H[pi]
        + lambda * (C_bar - B_t)                                        # Lagrangian budget
        + beta * KL(rho_theta || p_bio)                                 # connectome prior (FlyCNS)

with C_bar = mean effective send probability over the 8 channels (a fraction of 8224 bits),
rho_theta = normalized (u_bar + eps, d_bar + eps). d_bar marginalizes the descending send rate
over ascending patterns with a single-sample Monte Carlo estimate: the descending routers are
evaluated on the cache produced by the STORED ascending samples of the rollout.
lambda >= 0 follows dual ascent once per iteration: lambda <- max(0, lambda + lr (C_rollout - B_t)).

Re-evaluation: the rollout stores, per step, the receiver caches BEFORE the step and the gate
samples; the update recomputes this step's messages with the current parameters and applies the
stored gates (gradients reach the fresh messages, the previous cache is a constant: one-step
truncated backpropagation through the cache).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from flycns_bridge import gating
from flycns_bridge.bus_spec import BITS_PER_PACKET, Direction
from flycns_bridge.methods import method as method_spec
from flycns_sim.observation import split_observation

from .bus import BusState, SampledGates, StoredGates, bus_step
from .connectome import P_BIO
from .curriculum import linear_decay, working_budget
from .model import Critic, Policy
from .precision import autocast



@dataclass
class PPOConfig:
    num_envs: int = 1024
    unroll: int = 20
    gamma: float = 0.97
    gae_lambda: float = 0.95
    epochs: int = 4
    minibatches: int = 4
    lr: float = 3e-4
    clip: float = 0.2
    value_coef: float = 1.0
    entropy_coef: float = 0.0  # > 0 pushes the std up; with the reward clipped at 0 that kills learning
    max_grad_norm: float = 1.0
    init_std: float = 0.25  # scratch: 0.25 still gives a reward signal, >= 0.45 does not (docs/toolchain.md)
    min_log_std: float = math.log(0.03)
    max_log_std: float = math.log(0.6)
    critic_warmup_iters: int = 0  # value-only iterations first (after DAgger the critic is untrained)


@dataclass
class CommConfig:
    """What crosses the bus and what it costs. method: a name of flycns_bridge.methods.METHODS."""

    method: str = "full"
    budget: float = 1.0  # B as a fraction of FULL_BITS_PER_STEP
    lambda_init: float = 0.0
    lambda_lr: float = 1.0  # integral gain (dual-ascent step) per iteration
    lambda_kp: float = 0.0  # proportional gain (0 = pure dual ascent); see pi_lagrangian
    prior_beta: float = 0.0  # 0.01 for flycns
    p_bio: tuple[float, float] = P_BIO
    # Curriculum (fractions of the run's iterations): p_min = 1 until anneal_start, then linearly to
    # 0 at anneal_end; the working budget tightens with it, B_t = B + (1 - B) p_min, so the floor
    # p_min <= B_t keeps the constraint feasible at every stage.
    anneal_start: float = 0.0
    anneal_end: float = 0.5
    gate_seed: int = 0
    rate_up: float = 1.0  # periodic schedule rates
    rate_down: float = 1.0

    @property
    def learned_gates(self) -> bool:
        return method_spec(self.method).learned_gates

    def p_min(self, progress: float) -> float:
        if not self.learned_gates:
            return 1.0
        return linear_decay(progress, self.anneal_start, self.anneal_end)

    def working_budget(self, progress: float) -> float:
        return working_budget(self.budget, self.p_min(progress))

    def gate_specs(self, progress: float) -> tuple[gating.GateSpec, gating.GateSpec]:
        """How the ascending and the descending gates decide at this point of the run."""
        mode, p_min = method_spec(self.method).gate_mode, self.p_min(progress)
        return (gating.GateSpec(mode, p_min, self.gate_seed, self.rate_up),
                gating.GateSpec(mode, p_min, self.gate_seed, self.rate_down))


@dataclass
class Rollout:
    """Tensors of shape (T, N, ...)."""

    state: torch.Tensor
    priv: torch.Tensor
    action: torch.Tensor
    logp: torch.Tensor
    value: torch.Tensor
    reward: torch.Tensor
    done: torch.Tensor
    bus: BusState | None = None  # caches before each step, each (T, N, 4, ...)
    g_up: torch.Tensor | None = None
    g_down: torch.Tensor | None = None
    p_min: float = 1.0
    advantages: torch.Tensor | None = None
    returns: torch.Tensor | None = None
    stats: dict = field(default_factory=dict)


def gaussian_log_prob(a: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    return (-0.5 * ((a - mean) / log_std.exp()).pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)


def gate_log_prob(g_up, g_down, l_up, l_down, p_min: float):
    p_up = gating.gate_probability(l_up, p_min)
    p_down = gating.gate_probability(l_down, p_min)
    lp = gating.bernoulli_log_prob(g_up, p_up).sum(-1) + gating.bernoulli_log_prob(g_down, p_down).sum(-1)
    return lp, p_up, p_down


def kl_to_prior(u_bar: torch.Tensor, d_bar: torch.Tensor, p_bio, eps: float = 1e-8) -> torch.Tensor:
    """KL(rho_theta || p_bio), rho_theta = (u+eps, d+eps) / (u+d+2eps) (paper eq. 12-13)."""
    rho = torch.stack([u_bar + eps, d_bar + eps]) / (u_bar + d_bar + 2 * eps)
    q = torch.as_tensor(p_bio, dtype=rho.dtype)
    return (rho * (rho / q).log()).sum()


class ActorCritic:
    """Policy + privileged critic; the one place that turns observations into actions and values,
    in the training precision (precision.py)."""

    def __init__(self, policy: Policy, critic: Critic, comm: CommConfig, precision: str = "fp32"):
        self.policy, self.critic, self.comm, self.precision = policy, critic, comm, precision
        autocast(precision)  # refuses an unknown precision here, not at the first step

    def act_mean(self, state, bus: BusState | None, gate_up, gate_down):
        with autocast(self.precision):
            if self.policy.kind == "central":
                return self.policy.central(state), None
            limb_obs, global_obs = split_observation(state)
            out = bus_step(self.policy.limb, self.policy.coordinator, limb_obs, global_obs, bus, gate_up, gate_down)
            return out.action_mean, out

    def value(self, priv: torch.Tensor) -> torch.Tensor:
        with autocast(self.precision):
            return self.critic(priv)


@torch.no_grad()
def collect_rollout(env, ac: ActorCritic, obs: dict, bus: BusState | None, ep_steps: tuple[np.ndarray, np.ndarray],
                    cfg: PPOConfig, progress: float, gen: torch.Generator, tracker: dict | None = None):
    """Run cfg.unroll steps. ep_steps = (episode_ids, step_in_episode) of the CURRENT observation.

    tracker: {"ret": (N,), "len": (N,)} running undiscounted episode returns/lengths (updated in place).
    """
    spec_up, spec_down = ac.comm.gate_specs(progress)
    modular = ac.policy.kind == "modular"
    T, N = cfg.unroll, obs["state"].shape[0]
    buf = {k: [] for k in ("state", "priv", "action", "logp", "reward", "done", "g_up", "g_down", "bus")}
    ep_returns, ep_lengths = [], []
    bits_up = bits_down = 0.0
    p_sum = 0.0
    log_std = ac.policy.log_std
    episode_ids, steps = ep_steps
    for _ in range(T):
        state = torch.from_numpy(obs["state"])
        priv = torch.from_numpy(obs["privileged"])
        if modular:
            buf["bus"].append(bus)
            up = SampledGates(spec_up, Direction.ASCENDING, episode_ids, steps)
            down = SampledGates(spec_down, Direction.DESCENDING, episode_ids, steps)
            mean, out = ac.act_mean(state, bus, up, down)
        else:
            mean, out = ac.act_mean(state, None, None, None)
        noise = torch.randn(mean.shape, generator=gen)
        action = mean + log_std.exp() * noise
        logp = gaussian_log_prob(action, mean, log_std)
        if modular:
            if ac.comm.learned_gates:
                lp, p_up, p_down = gate_log_prob(out.g_up, out.g_down, out.logit_up, out.logit_down, spec_up.p_min)
                logp = logp + lp
                p_sum += float(torch.cat([p_up, p_down], -1).mean())
            buf["g_up"].append(out.g_up)
            buf["g_down"].append(out.g_down)
            bits_up += float(out.g_up.sum(-1).mean()) * BITS_PER_PACKET
            bits_down += float(out.g_down.sum(-1).mean()) * BITS_PER_PACKET
            bus = out.state
        obs, reward, done, info = env.step(action.numpy())
        env_reward = np.asarray(reward, dtype=np.float64)
        reward = torch.as_tensor(reward, dtype=torch.float32).clone()
        trunc = np.asarray(info["truncated"], dtype=bool)
        if trunc.any():  # bootstrap through time-limit ends from the pre-reset privileged obs
            fin = torch.from_numpy(info["final_privileged"][trunc])
            reward[torch.from_numpy(trunc)] += cfg.gamma * ac.value(fin)
        done_t = torch.as_tensor(np.asarray(done, dtype=bool))
        for k, v in (("state", state), ("priv", priv), ("action", action), ("logp", logp), ("reward", reward),
                     ("done", done_t.float())):
            buf[k].append(v)
        if modular and done_t.any():
            bus = bus.after_reset(done_t)
        episode_ids, steps = np.asarray(info["episode_ids"]), np.asarray(info["step_in_episode"])
        if tracker is not None:
            tracker["ret"] += env_reward
            tracker["len"] += 1
            d = np.asarray(done, dtype=bool)
            if d.any():
                ep_returns.extend(tracker["ret"][d].tolist())
                ep_lengths.extend(tracker["len"][d].tolist())
                tracker["ret"][d] = 0.0
                tracker["len"][d] = 0
    stacked = {k: torch.stack(buf[k]) for k in ("state", "priv", "action", "logp", "reward", "done")}
    # the critic does not act: one batched call after the unroll values every step and the last obs
    priv_all = torch.cat([stacked["priv"].reshape(T * N, -1), torch.from_numpy(obs["privileged"])])
    values = ac.value(priv_all)
    r = Rollout(**stacked, value=values[: T * N].reshape(T, N))
    if modular:
        r.bus = BusState(*[torch.stack([getattr(b, f) for b in buf["bus"]]) for f in ("up_msg", "up_age", "down_msg", "down_age")])
        r.g_up, r.g_down = torch.stack(buf["g_up"]), torch.stack(buf["g_down"])
    r.p_min = spec_up.p_min
    r.stats = dict(bits_up=bits_up / T, bits_down=bits_down / T, mean_p=p_sum / T if p_sum else None,
                   ep_returns=ep_returns, ep_lengths=ep_lengths, reward=float(r.reward.mean()))
    return r, obs, bus, (episode_ids, steps), values[T * N :]


def compute_gae(r: Rollout, last_value: torch.Tensor, gamma: float, lam: float) -> None:
    T = r.reward.shape[0]
    adv = torch.zeros_like(r.reward)
    last = torch.zeros_like(last_value)
    for t in reversed(range(T)):
        next_v = last_value if t == T - 1 else r.value[t + 1]
        nonterminal = 1.0 - r.done[t]
        delta = r.reward[t] + gamma * next_v * nonterminal - r.value[t]
        last = delta + gamma * lam * nonterminal * last
        adv[t] = last
    r.advantages, r.returns = adv, adv + r.value


def ppo_losses(ac: ActorCritic, mb: dict, cfg: PPOConfig, lam_mult, budget_t, p_min,
               value_only: bool = False) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The loss of one minibatch (flat tensors, leading dim M). Returns (loss, diagnostics as 0-d
    tensors). lam_mult, budget_t and p_min are floats or 0-d tensors (ppo_update passes tensors,
    so a compiled loss is not specialized to, and recompiled for, every new multiplier)."""
    policy, comm = ac.policy, ac.comm
    if policy.kind == "modular":
        bus = BusState(mb["up_msg"], mb["up_age"], mb["down_msg"], mb["down_age"])
        mean, out = ac.act_mean(mb["state"], bus, StoredGates(mb["g_up"]), StoredGates(mb["g_down"]))
    else:
        mean, out = ac.act_mean(mb["state"], None, None, None)
    log_std = policy.log_std
    logp = gaussian_log_prob(mb["action"], mean, log_std)
    cost = torch.zeros(())
    kl = torch.zeros(())
    if out is not None and comm.learned_gates:
        lp, p_up, p_down = gate_log_prob(mb["g_up"], mb["g_down"], out.logit_up, out.logit_down, p_min)
        logp = logp + lp
        u_bar, d_bar = p_up.mean(), p_down.mean()  # d_bar: on the cache of the STORED ascending gates
        cost = 0.5 * (u_bar + d_bar)  # = mean over the 8 channels: expected C / 8224
        kl = kl_to_prior(u_bar, d_bar, comm.p_bio)
    adv = mb["adv"]
    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    ratio = (logp - mb["logp"]).exp()
    pg_loss = -torch.min(ratio * adv, ratio.clamp(1 - cfg.clip, 1 + cfg.clip) * adv).mean()
    v_loss = 0.5 * (ac.value(mb["priv"]) - mb["ret"]).pow(2).mean()
    entropy = (log_std + 0.5 * math.log(2 * math.pi * math.e)).sum()
    loss = cfg.value_coef * v_loss
    if not value_only:
        loss = loss + pg_loss - cfg.entropy_coef * entropy + lam_mult * (cost - budget_t) + comm.prior_beta * kl
    with torch.no_grad():
        approx_kl = ((ratio - 1) - ratio.log()).mean()
        clipfrac = ((ratio - 1).abs() > cfg.clip).float().mean()
    diag = dict(pg=pg_loss, v=v_loss, cost_mb=cost, kl_prior=kl, approx_kl=approx_kl, clipfrac=clipfrac)
    return loss, {k: v.detach() for k, v in diag.items()}


def flatten_rollout(r: Rollout) -> dict:
    f = lambda x: x.reshape(-1, *x.shape[2:])
    mb = dict(state=f(r.state), priv=f(r.priv), action=f(r.action), logp=f(r.logp), adv=f(r.advantages), ret=f(r.returns))
    if r.bus is not None:
        mb.update(up_msg=f(r.bus.up_msg), up_age=f(r.bus.up_age), down_msg=f(r.bus.down_msg), down_age=f(r.bus.down_age),
                  g_up=f(r.g_up), g_down=f(r.g_down))
    return mb


def ppo_update(ac: ActorCritic, opt: torch.optim.Optimizer, r: Rollout, cfg: PPOConfig, lam_mult: float,
               budget_t: float, gen: torch.Generator, value_only: bool = False, loss_fn=ppo_losses) -> dict:
    """cfg.epochs passes of cfg.minibatches shuffled minibatches over the rollout. loss_fn is
    ppo_losses or its torch.compile'd twin."""
    data = flatten_rollout(r)
    n = data["state"].shape[0]
    params = [p for g in opt.param_groups for p in g["params"]]
    scalars = [torch.tensor(x, dtype=torch.float32) for x in (lam_mult, budget_t, r.p_min)]
    logs = []
    for _ in range(cfg.epochs):
        perm = torch.randperm(n, generator=gen)
        for idx in perm.chunk(cfg.minibatches):
            mb = {k: v[idx] for k, v in data.items()}
            loss, diag = loss_fn(ac, mb, cfg, *scalars, value_only)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, cfg.max_grad_norm)
            opt.step()
            with torch.no_grad():
                ac.policy.log_std.clamp_(cfg.min_log_std, cfg.max_log_std)
            logs.append(diag)
    return {k: torch.stack([d[k] for d in logs]).mean().item() for k in logs[0]}


def dual_ascent(lam: float, cost: float, budget_t: float, lr: float) -> float:
    """lambda <- max(0, lambda + lr * (C_bar - B_t)): rises while over budget, decays to 0 under it."""
    return max(0.0, lam + lr * (cost - budget_t))


def pi_lagrangian(integral: float, cost: float, budget_t: float, ki: float, kp: float) -> tuple[float, float]:
    """PI-controlled multiplier (Stooke et al. 2020): returns (lambda, new integral).

    The integral term is plain dual ascent; the proportional term kp * (C - B)_+ reacts to an
    overshoot at once and vanishes as soon as the cost is under budget, so lambda does not wind
    up while the routers lag behind (pure dual ascent did: lambda kept rising, then drove every
    router to ~0 send probability, where the sigmoid saturates and PPO cannot bring it back).
    kp = 0 gives pure dual ascent.
    """
    integral = dual_ascent(integral, cost, budget_t, ki)
    return max(0.0, integral + kp * max(0.0, cost - budget_t)), integral
