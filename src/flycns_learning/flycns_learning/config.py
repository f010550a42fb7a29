"""Every training setting and its default, in dataclasses: PPO, the bus and its budget, the
warm starts, and the run. `default_config` holds the per-method rules, and `WARM_START` the
settings for fine-tuning a policy that already walks (a DAgger student or a checkpoint)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from flycns_bridge import gating
from flycns_bridge.methods import method as method_spec

from .connectome import P_BIO
from .curriculum import linear_decay, working_budget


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
    # how learned gates (flycns, asym) decide: "stochastic" (u < p, the paper's) or "diffused"
    # (error diffusion on a per-channel credit, gating.py: the same Bernoulli rates, regular gaps)
    learned_gate: str = gating.GateMode.STOCHASTIC.value

    def __post_init__(self) -> None:
        allowed = (gating.GateMode.STOCHASTIC.value, gating.GateMode.DIFFUSED.value)
        if self.learned_gate not in allowed:
            raise ValueError(f"learned_gate {self.learned_gate!r} is not one of {list(allowed)}")
        if self.learned_gate != gating.GateMode.STOCHASTIC.value and not self.learned_gates:
            raise ValueError(f"a {self.learned_gate} gate needs learned gates (flycns, asym), not {self.method!r}")

    @property
    def learned_gates(self) -> bool:
        return method_spec(self.method).learned_gates

    @property
    def gate_mode(self) -> gating.GateMode:
        """How this run's gates decide: the method's mode, or learned_gate for learned gates."""
        return gating.GateMode(self.learned_gate) if self.learned_gates else method_spec(self.method).gate_mode

    @property
    def keeps_credit(self) -> bool:
        """Whether the senders keep a credit per channel (a diffused gate): BusState and the rollout
        carry it."""
        return self.gate_mode in gating.CREDIT_MODES

    def p_min(self, progress: float) -> float:
        if not self.learned_gates:
            return 1.0
        return linear_decay(progress, self.anneal_start, self.anneal_end)

    def working_budget(self, progress: float) -> float:
        return working_budget(self.budget, self.p_min(progress))

    def gate_specs(self, progress: float) -> tuple[gating.GateSpec, gating.GateSpec]:
        """How the ascending and the descending gates decide at this point of the run."""
        mode, p_min = self.gate_mode, self.p_min(progress)
        return (gating.GateSpec(mode, p_min, self.gate_seed, self.rate_up),
                gating.GateSpec(mode, p_min, self.gate_seed, self.rate_down))


@dataclass
class DaggerConfig:
    iterations: int = 12
    steps_per_iter: int = 20  # x num_envs states per iteration
    epochs: int = 4  # passes over the aggregated data per iteration (capped below)
    max_samples_per_iter: int = 400_000
    batch_size: int = 4096
    lr: float = 1e-3


@dataclass
class GatedDaggerConfig:
    iterations: int = 30
    steps_per_iter: int = 20  # collected window per environment = one regression sequence
    sequences_per_batch: int = 64
    max_sequences_per_iter: int = 4096  # regression work per iteration (sequences drawn)
    lr: float = 5e-4
    budget_weight: float = 20.0  # kappa
    anneal: float = 0.0  # fraction of the iterations over which B_t falls from 1 to B (0: B from the start)

    def working_budget(self, it: int, budget: float) -> float:
        return working_budget(budget, linear_decay(it / self.iterations, 0.0, self.anneal))


# Fine-tuning a policy that already walks: a small std and lr keep PPO from wrecking it first,
# and value-only iterations let the critic (untrained after DAgger) catch up before the actor moves.
WARM_START = dict(lr=1e-4, init_std=0.1, critic_warmup_iters=10)


@dataclass
class TrainConfig:
    method: str = "full"
    budget: float = 1.0
    seed: int = 0
    total_steps: int = 5_000_000  # env interactions of the PPO phase
    out_dir: str = "runs/full"
    init_checkpoint: str | None = None  # warm start (e.g. a FULL checkpoint for gated methods)
    dagger: bool = False  # path "distill+ppo" when True; "warm-start+ppo" from init_checkpoint without it
    dagger_cfg: DaggerConfig = field(default_factory=DaggerConfig)
    # "full": distil with every gate open; "learned": through the gated bus with straight-through
    # gates under the budget (gated methods; gated_dagger.py), so the routers learn before PPO starts
    dagger_gates: str = "full"
    gated_dagger_cfg: GatedDaggerConfig = field(default_factory=GatedDaggerConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    comm: CommConfig = field(default_factory=CommConfig)
    checkpoint_every_s: float = 120.0
    # torch threads of the rollout's inference and of the update (physics and policy take turns, so
    # both cores are free for each); on a machine where another process holds a core, 1 is faster
    torch_threads: int = 2
    update_threads: int = 2
    env_threads: int = 2
    noise_level: float = 1.0
    router_sees_age: bool = False  # model.ModularDims.router_sees_age: routers see their own channel's age
    # a warm start sets each router to a constant p = comm.rate_up / rate_down (model.set_router_rates):
    # from a PERIODIC parent, with a diffused gate, the run starts as that PERIODIC policy
    router_bias_from_rates: bool = False
    # auto | fp32 | bf16 (precision.py; auto: bf16 where the CPU has it natively): network forward
    # passes of rollouts, updates and DAgger. The Trainer resolves auto before the first step.
    precision: str = "auto"
    compile_update: bool = True  # torch.compile the PPO loss (fuses the bus step's element-wise work; ~40 s once)
    # learning curves: every eval_every iterations (0: never) the current policy is exported and
    # scored (official mode, noise on) on eval_resets validation resets of eval_seed, into progress.csv
    eval_every: int = 0
    eval_resets: int = 4
    eval_seed: int = 100

    @staticmethod
    def from_dict(d: dict) -> "TrainConfig":
        d = dict(d)
        d["dagger_cfg"] = DaggerConfig(**d.get("dagger_cfg", {}))
        d["gated_dagger_cfg"] = GatedDaggerConfig(**d.get("gated_dagger_cfg", {}))
        d["ppo"] = PPOConfig(**d.get("ppo", {}))
        comm = dict(d.get("comm", {}))
        if "p_bio" in comm:
            comm["p_bio"] = tuple(comm["p_bio"])
        d["comm"] = CommConfig(**comm)
        d.setdefault("precision", "fp32")  # runs saved before the switch trained in float32
        return TrainConfig(**d)


def default_config(method: str, budget: float = 1.0, warm_start: bool = False, **kw) -> TrainConfig:
    """Per-method defaults (the choices documented in policies/README.md); warm_start: WARM_START's
    PPO settings (a run from a DAgger student or a checkpoint)."""
    spec = method_spec(method)
    comm = CommConfig(method=method, budget=budget if spec.learned_gates else 1.0, prior_beta=spec.prior_beta)
    ppo = PPOConfig(**WARM_START) if warm_start else PPOConfig()
    return TrainConfig(method=method, budget=comm.budget, comm=comm, ppo=ppo, **kw)
