"""The training runner: collection, the iteration loop, CSV logs, signals and exact resume.

Resume is exact at iteration boundaries: a checkpoint holds the parameters, Adam state,
normalizers, lambda, the torch generator state (action noise, minibatch shuffles), the bus
caches and the environment's full state (``env.get_state()`` / ``env.set_state()``; every random
draw of the env is counter-based, so its state is just arrays). Same config + seed -> same run.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import pathlib
import signal
import threading
import time
from dataclasses import asdict

import numpy as np
import torch

from flycns_bridge.bus_spec import BITS_PER_PACKET, FULL_BITS_PER_DIRECTION, FULL_BITS_PER_STEP, Direction
from flycns_bridge.methods import method as method_spec
from flycns_sim.progress import bar as progress_bar

from . import precision
from .bus import BusState, SampledGates
from .checkpoint import load_checkpoint, save_checkpoint, truncate_progress
from .config import PPOConfig, TrainConfig
from .dagger import run_dagger
from .export import source_commit
from .gated_dagger import run_gated_dagger
from .model import ActorCritic, Critic, policy_for, set_router_rates, widen_router_inputs
from .ppo import gate_log_prob, gaussian_log_prob, pi_lagrangian, ppo_losses, ppo_update
from .storage import RolloutStorage, compute_gae


def make_env(cfg: TrainConfig, num_envs: int | None = None, seed: int | None = None):
    from flycns_sim.config import Go1EnvConfig
    from flycns_sim.env import Go1JoystickEnv

    return Go1JoystickEnv(num_envs or cfg.ppo.num_envs, config=Go1EnvConfig(noise_level=cfg.noise_level),
                          seed=cfg.seed if seed is None else seed, num_threads=cfg.env_threads)


@torch.no_grad()
def collect_rollout(env, ac: ActorCritic, obs: dict, bus: BusState | None, ep_steps: tuple[np.ndarray, np.ndarray],
                    cfg: PPOConfig, progress: float, gen: torch.Generator, tracker: dict | None = None,
                    storage: RolloutStorage | None = None):
    """Run cfg.unroll steps into `storage` (a new one if None). ep_steps = (episode_ids,
    step_in_episode) of the CURRENT observation. Returns (storage, obs, bus, ep_steps, last value).

    tracker: {"ret": (N,), "len": (N,)} running undiscounted episode returns/lengths (updated in place).
    """
    spec_up, spec_down = ac.comm.gate_specs(progress)
    modular = ac.policy.kind == "modular"
    T, N = cfg.unroll, obs["state"].shape[0]
    r = storage if storage is not None else RolloutStorage(T, N, modular, ac.comm.keeps_credit)
    r.clear()
    ep_returns, ep_lengths = [], []
    bits_up = bits_down = 0.0
    p_sum = 0.0
    log_std = ac.policy.log_std
    episode_ids, steps = ep_steps
    for _ in range(T):
        state = torch.from_numpy(obs["state"])
        priv = torch.from_numpy(obs["privileged"])
        if modular:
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
                lp, p_up, p_down = gate_log_prob(out.g_up, out.g_down, out.logit_up, out.logit_down, spec_up.p_min,
                                                 bus.up_credit, bus.down_credit)
                logp = logp + lp
                p_sum += float(torch.cat([p_up, p_down], -1).mean())
            bits_up += float(out.g_up.sum(-1).mean()) * BITS_PER_PACKET
            bits_down += float(out.g_down.sum(-1).mean()) * BITS_PER_PACKET
        next_obs, reward, done, info = env.step(action.numpy())
        env_reward = np.asarray(reward, dtype=np.float64)
        reward = torch.as_tensor(reward, dtype=torch.float32).clone()
        trunc = np.asarray(info["truncated"], dtype=bool)
        if trunc.any():  # bootstrap through time-limit ends from the pre-reset privileged obs
            fin = torch.from_numpy(info["final_privileged"][trunc])
            reward[torch.from_numpy(trunc)] += cfg.gamma * ac.value(fin)
        done_t = torch.as_tensor(np.asarray(done, dtype=bool))
        r.add(state, priv, action, logp, reward, done_t.float(), bus, *((out.g_up, out.g_down) if modular else ()))
        obs = next_obs
        if modular:
            bus = out.state.after_reset(done_t) if done_t.any() else out.state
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
    # the critic does not act: one batched call after the unroll values every step and the last obs
    values = ac.value(torch.cat([r.priv.reshape(T * N, -1), torch.from_numpy(obs["privileged"])]))
    r.value[:] = values[: T * N].reshape(T, N)
    r.p_min = spec_up.p_min
    r.stats = dict(bits_up=bits_up / T, bits_down=bits_down / T, mean_p=p_sum / T if p_sum else None,
                   ep_returns=ep_returns, ep_lengths=ep_lengths, reward=float(r.reward.mean()))
    return r, obs, bus, (episode_ids, steps), values[T * N :]


class Trainer:
    def __init__(self, cfg: TrainConfig, env_factory=None, log=print):
        self.cfg, self.log = dataclasses.replace(cfg, precision=precision.resolve(cfg.precision)), log
        cfg = self.cfg
        if cfg.precision == "bf16" and not precision.native_bf16():
            log("precision bf16 on a CPU without native bf16 matrix units: oneDNN emulates it, far slower "
                "than fp32 (precision.py)")
        torch.set_num_threads(cfg.torch_threads)
        torch.manual_seed(cfg.seed)
        self.policy = policy_for(cfg)
        kind = self.policy.kind
        self.critic = Critic()
        self.ac = ActorCritic(self.policy, self.critic, cfg.comm, cfg.precision)
        self.loss_fn = torch.compile(ppo_losses, dynamic=False) if cfg.compile_update else ppo_losses
        self.gen = torch.Generator().manual_seed(cfg.seed)
        self.env = (env_factory or (lambda: make_env(cfg)))()
        self.lam = self.lam_integral = cfg.comm.lambda_init
        self.iteration, self.env_steps, self.wall = 0, 0, 0.0
        self.history: dict = dict(path="scratch", interactions_pretrain=0, wall_pretrain_s=0.0, parent=None)
        if cfg.init_checkpoint:
            self._warm_start(cfg.init_checkpoint)
        self.opt = torch.optim.Adam(list(self.policy.parameters()) + list(self.critic.parameters()), lr=cfg.ppo.lr,
                                    fused=True)
        self.obs = self.env.reset()
        n = self.obs["state"].shape[0]
        self.bus = BusState.initial(n, cfg.comm.keeps_credit) if kind == "modular" else None
        self.storage = RolloutStorage(cfg.ppo.unroll, n, kind == "modular", cfg.comm.keeps_credit)
        self.ep_steps = self._initial_ep_steps(n)
        self.out = pathlib.Path(cfg.out_dir)
        if cfg.eval_every:
            # imported now, not at the first evaluation: a long run must not mix these modules with
            # ones edited on disk since it started (an import error an hour in loses the work)
            import flycns_sim.evaluation  # noqa: F401

            from . import evaluator, policy_io  # noqa: F401
            from .export import script_modules

            self.scripted = script_modules(self.policy)  # compiled once, from the sources as they are now
        self.tracker = dict(ret=np.zeros(n), len=np.zeros(n, dtype=np.int64))

    def _initial_ep_steps(self, n):
        ids = getattr(self.env, "episode_ids", None)
        steps = getattr(self.env, "step_in_episode", None)
        ids = np.arange(n) if ids is None else np.array(ids)
        steps = np.zeros(n, dtype=np.int64) if steps is None else np.array(steps)
        return ids, steps

    def _warm_start(self, path: str) -> None:
        ck = load_checkpoint(path)
        parent, widened = widen_router_inputs(ck["policy"], self.policy)
        for line in widened:
            self.log(f"warm start from {path}: router input widened for the channel's age, {line}; "
                     "the policy computes what the parent did")
        missing, unexpected = self.policy.load_state_dict(parent, strict=False)
        assert not unexpected, unexpected
        self.policy.log_std.data.fill_(float(np.log(self.cfg.ppo.init_std)))
        parent_method = ck["config"].get("method")
        if self.cfg.router_bias_from_rates:
            comm = self.cfg.comm
            for line in set_router_rates(self.policy, comm.rate_up, comm.rate_down):
                self.log(f"warm start from {path}: router output set to the rates up {comm.rate_up:g} / down "
                         f"{comm.rate_down:g}, {line}")
        elif self.cfg.comm.learned_gates and not (parent_method and method_spec(parent_method).learned_gates):
            # Routers untrained in the parent (FULL): start them AT the budget. Under the curriculum
            # the working budget B_t = B + (1-B) p_min is met exactly when sigmoid(logit) = B, so the
            # constraint holds from the first step and lambda need not wind up (starting at
            # sigmoid = 0.95, saturated, lambda overshot and crashed the routers).
            # FlyCNS starts at the connectome's up/down split of the budget (mean rate still B).
            comm = self.cfg.comm
            split = comm.p_bio if comm.prior_beta > 0 else (0.5, 0.5)
            logit = lambda p: float(np.log(p / (1 - p)))
            clip = lambda p: min(max(p, 1e-3), 1 - 1e-3)
            with torch.no_grad():
                self.policy.limb.router_up[-1].bias.fill_(logit(clip(2 * comm.budget * split[0])))
                self.policy.coordinator.router_down[-1].bias.fill_(logit(clip(2 * comm.budget * split[1])))
        if "critic" in ck and ck.get("critic_trained", True):
            self.critic.load_state_dict(ck["critic"])
        h = ck.get("history", {})
        self.history = dict(path=h.get("path", "scratch"),
                            interactions_pretrain=h.get("interactions_pretrain", 0) + ck.get("env_steps", 0),
                            wall_pretrain_s=h.get("wall_pretrain_s", 0.0) + ck.get("wall", 0.0), parent=str(path))

    # ---- checkpoints -------------------------------------------------------------------------
    def state_dict(self) -> dict:
        env_state = self.env.get_state()  # stepping after set_state is bit-identical
        return dict(config=asdict(self.cfg), policy=self.policy.state_dict(), critic=self.critic.state_dict(),
                    opt=self.opt.state_dict(), lam=self.lam, lam_integral=self.lam_integral, iteration=self.iteration, env_steps=self.env_steps,
                    wall=self.wall, gen=self.gen.get_state(), env_state=env_state, obs=self.obs,
                    bus=None if self.bus is None else dataclasses.astuple(self.bus), ep_steps=self.ep_steps,
                    history=self.history, tracker=self.tracker,
                    critic_trained=self.iteration > self.cfg.ppo.critic_warmup_iters, torch_version=torch.__version__)

    def load_state_dict(self, ck: dict) -> None:
        self.policy.load_state_dict(ck["policy"])
        self.critic.load_state_dict(ck["critic"])
        self.opt.load_state_dict(ck["opt"])
        self.lam, self.iteration, self.env_steps, self.wall = ck["lam"], ck["iteration"], ck["env_steps"], ck["wall"]
        self.lam_integral = ck.get("lam_integral", self.lam)
        self.gen.set_state(ck["gen"])
        self.history = ck["history"]
        if ck.get("obs") is None:  # a slim checkpoint (policy folders): fresh env, same learner state
            self.obs = self.env.reset()
            n = self.obs["state"].shape[0]
            self.bus = BusState.initial(n, self.cfg.comm.keeps_credit) if self.policy.kind == "modular" else None
            self.ep_steps = self._initial_ep_steps(n)
            self.tracker = dict(ret=np.zeros(n), len=np.zeros(n, dtype=np.int64))
            return
        self.env.set_state(ck["env_state"])
        self.tracker = ck["tracker"]
        self.obs = ck["obs"]
        self.bus = None if ck["bus"] is None else BusState(*ck["bus"])
        self.ep_steps = ck["ep_steps"]
        self.history = ck["history"]

    def save(self, name: str = "checkpoint.pt") -> pathlib.Path:
        return save_checkpoint(self.state_dict(), self.out / name)

    def try_resume(self) -> bool:
        p = self.out / "checkpoint.pt"
        if not p.exists():
            return False
        self.load_state_dict(load_checkpoint(p))
        dropped = truncate_progress(self.out / "progress.csv", self.iteration)
        self.log(f"resumed from {p} at iteration {self.iteration}, {self.env_steps} env steps"
                 + (f"; dropped {dropped} progress.csv rows past it (the run died after its last checkpoint)"
                    if dropped else ""))
        return True


    # ---- training ----------------------------------------------------------------------------
    @property
    def steps_per_iter(self) -> int:
        return self.obs["state"].shape[0] * self.cfg.ppo.unroll

    @property
    def total_iterations(self) -> int:
        return max(1, self.cfg.total_steps // self.steps_per_iter)

    def pretrain_dagger(self) -> dict:
        from .teacher import TeacherMLP

        if self.cfg.dagger_gates == "learned":
            info = run_gated_dagger(self.policy, self.env, TeacherMLP(), self.cfg.gated_dagger_cfg, self.cfg.comm,
                                    self.gen, log=self.log, train_threads=self.cfg.update_threads,
                                    precision=self.cfg.precision)
        else:
            info = run_dagger(self.policy, self.env, TeacherMLP(), self.cfg.dagger_cfg, self.gen, log=self.log,
                              train_threads=self.cfg.update_threads, precision=self.cfg.precision)
        path = "gated-distill+ppo" if self.cfg.dagger_gates == "learned" else "distill+ppo"
        self.history.update(path=path, interactions_pretrain=info["interactions"], wall_pretrain_s=info["wall_s"])
        self.obs = self.env.reset()
        n = self.obs["state"].shape[0]
        self.ep_steps = self._initial_ep_steps(n)
        if self.bus is not None:
            self.bus = BusState.initial(n, self.cfg.comm.keeps_credit)
        return info

    def iterate(self) -> dict:
        cfg = self.cfg
        t0 = time.time()
        progress = self.iteration / self.total_iterations
        budget_t = cfg.comm.working_budget(progress)
        r, self.obs, self.bus, self.ep_steps, last_v = collect_rollout(
            self.env, self.ac, self.obs, self.bus, self.ep_steps, cfg.ppo, progress, self.gen, self.tracker,
            self.storage)
        t_roll = time.time() - t0
        # normalizers follow the data (updated after the rollout that used the old statistics)
        self.policy.state_norm.update(r.state)
        self.critic.norm.update(r.priv)
        compute_gae(r, last_v, cfg.ppo.gamma, cfg.ppo.gae_lambda)
        value_only = self.iteration < cfg.ppo.critic_warmup_iters
        torch.set_num_threads(cfg.update_threads)
        t_upd = time.time()
        diag = ppo_update(self.ac, self.opt, r, cfg.ppo, self.lam, budget_t, self.gen, value_only, self.loss_fn)
        t_upd = time.time() - t_upd
        torch.set_num_threads(cfg.torch_threads)
        self.policy.sync_normalizers()
        # dual ascent on the realized expected cost of this rollout (fraction of FULL)
        cost = r.stats["mean_p"] if r.stats["mean_p"] is not None else (r.stats["bits_up"] + r.stats["bits_down"]) / FULL_BITS_PER_STEP
        if cfg.comm.learned_gates:
            self.lam, self.lam_integral = pi_lagrangian(self.lam_integral, cost, budget_t, cfg.comm.lambda_lr,
                                                        cfg.comm.lambda_kp)
        dt = time.time() - t0
        self.iteration += 1
        self.env_steps += r.reward.numel()
        self.wall += dt
        rets = r.stats["ep_returns"]
        row = dict(iteration=self.iteration, env_steps=self.env_steps, wall_s=round(self.wall, 2),
                   env_sps=round(r.reward.numel() / dt), rollout_sps=round(r.reward.numel() / t_roll),
                   learner_sps=round(r.reward.numel() * cfg.ppo.epochs / t_upd),
                   reward=round(r.stats["reward"], 5), ep_return=round(float(np.mean(rets)), 3) if rets else "",
                   lam=round(self.lam, 5), p_min=round(r.p_min, 4), budget_t=round(budget_t, 4), cost=round(cost, 4),
                   send_up=round(r.stats["bits_up"] / FULL_BITS_PER_DIRECTION, 4),
                   send_down=round(r.stats["bits_down"] / FULL_BITS_PER_DIRECTION, 4),
                   bits=round(r.stats["bits_up"] + r.stats["bits_down"], 1),
                   std=round(self.policy.log_std.detach().exp().mean().item(), 4), **{k: round(v, 5) for k, v in diag.items()})
        return row

    def evaluate_now(self) -> float:
        """Official S of the current policy on the validation resets (the exported artifacts, in process)."""
        import tempfile

        from .evaluator import evaluate_policy
        from .export import export_policy
        from .policy_io import manifest_from_checkpoint

        ck = dict(config=asdict(self.cfg), iteration=self.iteration, env_steps=self.env_steps, wall=self.wall,
                  lam=self.lam, history=self.history, policy=self.policy.state_dict())
        with tempfile.TemporaryDirectory() as d:
            export_policy(self.policy, d, manifest_from_checkpoint(ck), self.scripted)
            scores = evaluate_policy(d, modes=("official",), num_resets=self.cfg.eval_resets, seed=self.cfg.eval_seed)
        torch.set_num_threads(self.cfg.torch_threads)  # the evaluator runs on one thread
        return float(scores["official"]["S"])

    def request_stop(self) -> None:
        """Stop after the current iteration, with a checkpoint (exact resume needs its boundary);
        asked twice, stop now (the progress since the last checkpoint is lost)."""
        if self.stop_requested:
            raise KeyboardInterrupt("asked twice to stop")
        self.stop_requested = True
        self.log("stopping after this iteration (again to stop now)")

    def run(self, max_wall_s: float | None = None, log_every: int = 1) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "config.json").write_text(json.dumps(asdict(self.cfg), indent=1))
        # which code trained which part of a run that was stopped and resumed (the manifest's record)
        self.history.setdefault("segments", []).append(
            dict(commit=source_commit(), from_iteration=self.iteration, started=time.strftime("%Y-%m-%dT%H:%M:%S"),
                 precision=self.cfg.precision))
        csv_path = self.out / "progress.csv"
        last_ck, t_start = time.time(), time.time()
        writer = None
        self.stop_requested = False
        on_signal = {signum: signal.getsignal(signum) for signum in (signal.SIGINT, signal.SIGTERM)}
        if threading.current_thread() is threading.main_thread():
            for signum in on_signal:  # Ctrl-C or kill: finish the iteration, save, then stop
                signal.signal(signum, lambda *_: self.request_stop())
        f = open(csv_path, "a", newline="")
        # ETA over the whole run: a resumed run's bar starts at its checkpoint's iteration
        bar = progress_bar(total=self.total_iterations, initial=self.iteration, desc=f"{self.cfg.method} PPO",
                           unit="iter")
        try:
            while self.iteration < self.total_iterations and not self.stop_requested:
                row = self.iterate()
                if self.cfg.eval_every:
                    due = self.iteration % self.cfg.eval_every == 0 or self.iteration == self.total_iterations
                    row["eval_S"] = round(self.evaluate_now(), 4) if due else ""
                if writer is None:
                    writer = csv.DictWriter(f, fieldnames=list(row))
                    if f.tell() == 0:
                        writer.writeheader()
                writer.writerow(row)
                f.flush()
                bar.set_postfix_str(f"{row['env_sps']} sps, r {row['reward']}", refresh=False)
                bar.update(1)
                if self.iteration % log_every == 0:
                    self.log(f"[{self.cfg.method} B={self.cfg.budget}] it {row['iteration']}/{self.total_iterations} "
                             f"steps {row['env_steps']} {row['env_sps']} sps | r {row['reward']} ret {row['ep_return']} | "
                             f"lam {row['lam']} p_min {row['p_min']} B_t {row['budget_t']} send up/down "
                             f"{row['send_up']}/{row['send_down']} bits {row['bits']} | std {row['std']} kl {row['approx_kl']}"
                             + (f" | eval S {row['eval_S']}" if row.get("eval_S") not in (None, "") else ""))
                if time.time() - last_ck > self.cfg.checkpoint_every_s:
                    self.save()
                    last_ck = time.time()
                if max_wall_s is not None and time.time() - t_start > max_wall_s:
                    break
        finally:
            bar.close()
            f.close()
            if threading.current_thread() is threading.main_thread():
                for signum, handler in on_signal.items():
                    if handler is not None:  # None: set outside Python, cannot be put back
                        signal.signal(signum, handler)
        self.save()
        if self.stop_requested:
            self.log(f"stopped on request at iteration {self.iteration}, {self.env_steps} env steps; "
                     "the same command resumes")
