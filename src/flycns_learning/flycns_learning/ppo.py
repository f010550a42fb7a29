"""PPO with gated communication (paper eq. 11-14): the loss, the update and the Lagrangian.

Read like CleanRL's ppo_continuous_action: ``runner.collect_rollout`` fills a ``RolloutStorage``,
``storage.compute_gae`` turns it into advantages, ``ppo_update`` is the update rule. The loss is

    L = L_clip(ratio of  pi(a) * prod Bern(g_up) * prod Bern(g_down))   # gates are actions
        + c_v * 0.5 (V - R)^2 - c_H * H[pi]
        + lambda * (C_bar - B_t)                                        # Lagrangian budget
        + beta * KL(rho_theta || p_bio)                                 # connectome prior (FlyCNS)

with C_bar = mean effective send probability over the 8 channels (a fraction of 8224 bits),
rho_theta = normalized (u_bar + eps, d_bar + eps). d_bar marginalizes the descending send rate
over ascending patterns with a single-sample Monte Carlo estimate: the descending routers are
evaluated on the cache produced by the STORED ascending samples of the rollout.
lambda >= 0 is set once per iteration by a PI controller on C_rollout - B_t (``pi_lagrangian``;
its integral term is dual ascent).

Re-evaluation: the rollout stores, per step, the receiver caches BEFORE the step and the gate
samples; the update recomputes this step's messages with the current parameters and applies the
stored gates (gradients reach the fresh messages, the previous cache is a constant: one-step
truncated backpropagation through the cache).

Diffused gates (gating.py): a send is Bernoulli(q), q = clip(c + p_eff, 0, 1), with c the sender's
credit BEFORE the step as the rollout stored it (a part of the state, never recomputed); the
log-probability is taken at q (gradient of p where q is not clipped), while the budget term stays
on p_eff: sum p_eff is what the credit conserves, so the bits follow it within a packet per channel.
"""
from __future__ import annotations

import math

import torch

from flycns_bridge import gating

from .bus import BusState, StoredGates
from .config import PPOConfig
from .model import ActorCritic
from .storage import RolloutStorage


def gaussian_log_prob(a: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    return (-0.5 * ((a - mean) / log_std.exp()).pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)


def gate_log_prob(g_up, g_down, l_up, l_down, p_min: float, credit_up=None, credit_down=None):
    """log P(g_up, g_down) and the effective probabilities p_up, p_down (the budget's); with the
    credits entering the step (diffused gates), the sends are Bernoulli(clip(c + p_eff, 0, 1))."""
    p_up = gating.gate_probability(l_up, p_min)
    p_down = gating.gate_probability(l_down, p_min)
    q = lambda c, p: p if c is None else gating.diffused_probability(c, p)
    lp = (gating.bernoulli_log_prob(g_up, q(credit_up, p_up)).sum(-1)
          + gating.bernoulli_log_prob(g_down, q(credit_down, p_down)).sum(-1))
    return lp, p_up, p_down


def kl_to_prior(u_bar: torch.Tensor, d_bar: torch.Tensor, p_bio, eps: float = 1e-8) -> torch.Tensor:
    """KL(rho_theta || p_bio), rho_theta = (u+eps, d+eps) / (u+d+2eps) (paper eq. 12-13)."""
    rho = torch.stack([u_bar + eps, d_bar + eps]) / (u_bar + d_bar + 2 * eps)
    q = torch.as_tensor(p_bio, dtype=rho.dtype)
    return (rho * (rho / q).log()).sum()


def ppo_losses(ac: ActorCritic, mb: dict, cfg: PPOConfig, lam_mult, budget_t, p_min,
               value_only: bool = False) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The loss of one minibatch (flat tensors, leading dim M). Returns (loss, diagnostics as 0-d
    tensors). lam_mult, budget_t and p_min are floats or 0-d tensors (ppo_update passes tensors,
    so a compiled loss is not specialized to, and recompiled for, every new multiplier)."""
    policy, comm = ac.policy, ac.comm
    if policy.kind == "modular":
        bus = BusState(mb["up_msg"], mb["up_age"], mb["down_msg"], mb["down_age"], mb.get("up_credit"),
                       mb.get("down_credit"))
        mean, out = ac.act_mean(mb["state"], bus, StoredGates(mb["g_up"]), StoredGates(mb["g_down"]))
    else:
        mean, out = ac.act_mean(mb["state"], None, None, None)
    log_std = policy.log_std
    logp = gaussian_log_prob(mb["action"], mean, log_std)
    cost = torch.zeros(())
    kl = torch.zeros(())
    if out is not None and comm.learned_gates:
        lp, p_up, p_down = gate_log_prob(mb["g_up"], mb["g_down"], out.logit_up, out.logit_down, p_min,
                                         bus.up_credit, bus.down_credit)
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


def ppo_update(ac: ActorCritic, opt: torch.optim.Optimizer, r: RolloutStorage, cfg: PPOConfig, lam_mult: float,
               budget_t: float, gen: torch.Generator, value_only: bool = False, loss_fn=ppo_losses) -> dict:
    """cfg.epochs passes of cfg.minibatches shuffled minibatches over the rollout. loss_fn is
    ppo_losses or its torch.compile'd twin."""
    params = [p for g in opt.param_groups for p in g["params"]]
    scalars = [torch.tensor(x, dtype=torch.float32) for x in (lam_mult, budget_t, r.p_min)]
    logs = []
    for mb in r.minibatches(cfg.epochs, cfg.minibatches, gen):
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
