"""DAgger through the gated bus: the student learns what to send and when, from the teacher's labels.

Plain DAgger (dagger.py) distils with every gate open. Under a tight budget that student falls
apart: it has learned to rely on fresh messages. Here the student collects with its own
stochastic gates (u < p, the deployment rule) and is regressed on whole sequences, unrolling the
bus over each collected window with straight-through gates (bus.StraightThroughGates): the
forward pass sends exactly what the draws say, the backward pass lets the imitation error reach
the routers through the caches. A router learns to send when the receiver's action would
otherwise be wrong, which is what PPO's gate gradient does, at imitation-learning cost.

    loss = MSE(student action, teacher action) + kappa * (C_bar - B)^2 + beta * KL(rho || p_bio)

C_bar is the mean send probability over the 8 channels and B_t the working budget, which falls
linearly from 1 (FULL) to B over the first `anneal` fraction of the iterations: the student
keeps walking while it learns to live with fewer messages, so the states it visits (and the
teacher labels) stay near the gait. A quadratic penalty holds C_bar at B_t from both sides: with a Lagrange multiplier (as PPO uses) the short warm start wound
lambda up and drove every router to a saturated 0 (seen on the test environment).

With a diffused gate (CommConfig.learned_gate) the student collects with it (p_min = 0) and the
unroll replays its rule on the same uniforms, the credit carried along the window from the
collected start (detached: bookkeeping, not a gradient path; bus.StraightThroughGates).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from flycns_bridge import gating
from flycns_bridge.bus_spec import Direction
from flycns_bridge.gating import GateMode, GateSpec
from flycns_bridge.methods import method as method_spec

from .bus import BusState, SampledGates, StoredGates, StraightThroughGates, bus_step
from .model import Policy
from .config import CommConfig, GatedDaggerConfig
from .ppo import kl_to_prior
from .precision import autocast
from flycns_sim.observation import split_observation
from flycns_sim.progress import track


@dataclass
class Window:
    """One iteration's collection: (T, N, ...) tensors, and the caches before its first step."""

    state: torch.Tensor
    label: torch.Tensor
    done: torch.Tensor  # episode ended after step t: caches reset before t + 1
    u_up: torch.Tensor  # gate uniforms (learned gates) ...
    u_down: torch.Tensor
    g_up: torch.Tensor  # ... and the gates they gave (a fixed schedule replays these)
    g_down: torch.Tensor
    start: BusState
    send_rate: float  # fraction of the 8 channels that sent, over the window


def _uniforms(seed: int, ep, direction: Direction) -> torch.Tensor:
    return torch.from_numpy(gating.gate_uniforms(seed, ep[0], ep[1], int(direction)).astype(np.float32))


def _collect(policy: Policy, env, teacher, obs, bus: BusState, ep, gates: tuple[GateSpec, GateSpec], steps: int,
             drive_teacher: bool,
             precision: str):
    start, sent = bus, 0.0
    rows = {k: [] for k in ("state", "label", "done", "u_up", "u_down", "g_up", "g_down")}
    for _ in range(steps):
        s = torch.from_numpy(obs["state"])
        limb_obs, global_obs = split_observation(s)
        up = SampledGates(gates[0], Direction.ASCENDING, *ep)
        down = SampledGates(gates[1], Direction.DESCENDING, *ep)
        with autocast(precision):
            out = bus_step(policy.limb, policy.coordinator, limb_obs, global_obs, bus, up, down)
        target = teacher(s)
        sent += float(torch.cat([out.g_up, out.g_down], -1).mean())
        rows["state"].append(s)
        rows["label"].append(target)
        rows["u_up"].append(_uniforms(gates[0].seed, ep, Direction.ASCENDING))
        rows["u_down"].append(_uniforms(gates[1].seed, ep, Direction.DESCENDING))
        rows["g_up"].append(out.g_up)
        rows["g_down"].append(out.g_down)
        obs, _, done, info = env.step((target if drive_teacher else out.action_mean).numpy())
        done = torch.as_tensor(np.asarray(done, dtype=bool))
        rows["done"].append(done)
        bus = out.state.after_reset(done)
        ep = (np.asarray(info["episode_ids"]), np.asarray(info["step_in_episode"]))
    window = Window(**{k: torch.stack(v) for k, v in rows.items()}, start=start, send_rate=sent / steps)
    return window, obs, bus, ep


def unroll(policy: Policy, state, up, down, done, start: BusState, learned: bool = True):
    """Actions (T, B, 12) and send probabilities (T, B, 4) x 2 along collected sequences, with
    gradients through the caches and, for learned gates (`up`, `down` = uniforms), through the
    gates (straight-through); a fixed schedule (`up`, `down` = the gates sent) is replayed and
    gives no probabilities."""
    bus, actions, p_up, p_down = start, [], [], []
    for t in range(state.shape[0]):
        limb_obs, global_obs = split_observation(state[t])
        gu, gd = ((StraightThroughGates(up[t]), StraightThroughGates(down[t])) if learned
                  else (StoredGates(up[t]), StoredGates(down[t])))
        out = bus_step(policy.limb, policy.coordinator, limb_obs, global_obs, bus, gu, gd)
        actions.append(out.action_mean)
        if learned:
            p_up.append(gu.p)
            p_down.append(gd.p)
        bus = out.state.after_reset(done[t])
    if not learned:
        return torch.stack(actions), None, None
    return torch.stack(actions), torch.stack(p_up), torch.stack(p_down)


def run_gated_dagger(policy: Policy, env, teacher, cfg: GatedDaggerConfig, comm: CommConfig, gen: torch.Generator,
                     log=print, train_threads: int = 1, precision: str = "fp32") -> dict:
    spec = method_spec(comm.method)
    if not spec.modular or spec.gate_mode is GateMode.FULL:
        raise ValueError(f"gated DAgger needs a gated method, not {comm.method!r}")
    learned = comm.learned_gates
    params = [p for n, p in policy.named_parameters() if n != "log_std"]
    opt = torch.optim.Adam(params, lr=cfg.lr)
    gates = (GateSpec(comm.gate_mode, 0.0, comm.gate_seed),) * 2 if learned else comm.gate_specs(1.0)
    obs = env.reset()
    n_env = obs["state"].shape[0]
    bus = BusState.initial(n_env, comm.keeps_credit)
    ep = (np.asarray(env.episode_ids), np.asarray(env.step_in_episode))
    data: list[Window] = []
    t0, interactions = time.time(), 0
    t_collect = t_regress = 0.0
    regressed = 0
    for it in track(range(cfg.iterations), desc="gated dagger", unit="iter"):
        budget_t = cfg.working_budget(it, comm.budget)
        tc = time.time()
        with torch.no_grad():
            window, obs, bus, ep = _collect(policy, env, teacher, obs, bus, ep, gates, cfg.steps_per_iter, it == 0,
                                            precision)
        t_collect += time.time() - tc
        interactions += n_env * cfg.steps_per_iter
        data.append(window)
        policy.state_norm.update(window.state)
        policy.sync_normalizers()
        rollout_threads = torch.get_num_threads()
        torch.set_num_threads(train_threads)
        logs = []
        tr = time.time()
        for _ in range(max(1, cfg.max_sequences_per_iter // cfg.sequences_per_batch)):
            w = data[int(torch.randint(len(data), (1,), generator=gen))]
            idx = torch.randint(n_env, (cfg.sequences_per_batch,), generator=gen)
            start = w.start.index(idx)
            up, down = (w.u_up, w.u_down) if learned else (w.g_up, w.g_down)
            with autocast(precision):
                a, p_up, p_down = unroll(policy, w.state[:, idx], up[:, idx], down[:, idx], w.done[:, idx], start,
                                         learned)
            mse = (a - w.label[:, idx]).pow(2).mean()
            loss, cost = mse, torch.tensor(w.send_rate)
            if learned:
                u_bar, d_bar = p_up.mean(), p_down.mean()
                cost = 0.5 * (u_bar + d_bar)
                loss = (mse + cfg.budget_weight * (cost - budget_t) ** 2
                        + comm.prior_beta * kl_to_prior(u_bar, d_bar, comm.p_bio))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, 1.0)
            opt.step()
            logs.append((mse.item(), cost.item()))
            regressed += cfg.sequences_per_batch * cfg.steps_per_iter
        t_regress += time.time() - tr
        torch.set_num_threads(rollout_threads)
        rate = window.send_rate
        mse_i, cost_i = np.mean(logs[-20:], axis=0)
        log(f"gated dagger it {it}: B_t {budget_t:.3f} mse {mse_i:.5f} p {cost_i:.3f} sent {rate:.3f} "
            f"interactions {interactions} wall {time.time() - t0:.1f}s")
    return dict(interactions=interactions, wall_s=time.time() - t0, final_mse=float(mse_i), send_rate=rate,
                collect_steps_per_s=interactions / t_collect, regress_samples_per_s=regressed / t_regress)
