"""Networks of the FlyCNS policies (paper §III-B/C) and the running observation normalizers.

Every exported module takes RAW observations (as the env produces them): the normalizer
statistics are buffers inside the module. ``LimbModule`` and ``CoordinatorModule`` have exactly
the TorchScript methods of the export contract (see policies/README.md):

    LimbModule.ascend(limb_obs (B,9), limb_id (B,) int64) -> (h (B,H), msg_up (B,32), logit_up (B,))
    LimbModule.act(h (B,H), msg_down (B,32), age_down (B,) raw steps) -> action mean (B,3)
    CoordinatorModule.coordinate(global_obs (B,12), msg_up (B,4,32), age_up (B,4))
        -> (h_g (B,HG), msg_down (B,4,32), logit_down (B,4))
    CentralActor.forward(state (B,48)) -> action mean (B,12)

With ``ModularDims.router_sees_age`` (AgeRouterLimbModule, AgeRouterCoordinatorModule) each router
also sees its own channel's age entering the step, as the sender keeps it:

    ascend(limb_obs, limb_id, age_up (B,) raw steps)
    coordinate(global_obs, msg_up, age_up, age_down (B,4) raw steps)
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Tuple

import torch
from torch import nn

from flycns_bridge.bus_spec import NUM_LIMBS, PAYLOAD_FLOATS
from flycns_bridge.methods import method as method_spec
from flycns_bridge.message_cache import AGE_CAP
from flycns_sim.observation import GLOBAL_OBS_DIM, LIMB_OBS_DIM, PRIVILEGED_DIM, STATE_DIM, split_observation

from .bus import BusState, bus_step
from .config import CommConfig, TrainConfig
from .precision import autocast

NORM_CLIP = 10.0


def age_input(age: torch.Tensor, cap: float) -> torch.Tensor:
    """An age as the networks see it: flycns_bridge.message_cache.encode_age, written so that
    TorchScript compiles it into the artifacts."""
    return age.clamp(max=cap) / cap


class FullPrecisionLinear(nn.Linear):
    """An output layer that computes in float32 even inside a bf16 autocast region (precision.py)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        with torch.autocast("cpu", enabled=False):
            return torch.nn.functional.linear(x.float(), self.weight, self.bias)


def mlp(sizes: list[int], out_act: bool = False) -> nn.Sequential:
    """ELU MLP; without `out_act` the last layer is an output head, kept float32 under autocast.
    The ELUs work in place: their backward then reads the saved output instead of recomputing exp."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        last = i == len(sizes) - 2
        layers.append((FullPrecisionLinear if last and not out_act else nn.Linear)(sizes[i], sizes[i + 1]))
        if not last or out_act:
            layers.append(nn.ELU(inplace=True))
    return nn.Sequential(*layers)


class RunningNorm(nn.Module):
    """Running mean/variance (parallel Welford merge of batch moments), as buffers."""

    def __init__(self, dim: int, eps: float = 1e-4):
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("var", torch.ones(dim))
        self.register_buffer("count", torch.tensor(eps, dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.reshape(-1, x.shape[-1]).double()
        b_mean, b_var, n = x.mean(0), x.var(0, unbiased=False), x.shape[0]
        tot = self.count + n
        delta = b_mean - self.mean.double()
        new_mean = self.mean.double() + delta * n / tot
        m2 = self.var.double() * self.count + b_var * n + delta.pow(2) * self.count * n / tot
        self.mean.copy_(new_mean.float())
        self.var.copy_((m2 / tot).float())
        self.count.copy_(tot)

    def std(self) -> torch.Tensor:
        return (self.var + 1e-8).sqrt()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return ((x - self.mean) / self.std()).clamp(-NORM_CLIP, NORM_CLIP)


@dataclass
class ModularDims:
    limb_hidden: int = 256
    h: int = 128  # H: limb representation h_i^L
    coord_hidden: int = 256
    hg: int = 256  # HG: coordinator representation h^G
    router_hidden: int = 64
    motor_hidden: tuple[int, int] = (256, 128)
    router_init_bias: float = 3.0  # sigmoid(3) = 0.95: routers start near "always send"
    # each router also sees its own channel's age (steps since that channel last sent, which the
    # sender knows): a memoryless router cannot cap a silence (docs/experiments.md, issue 12 item 3)
    router_sees_age: bool = False


class LimbModule(nn.Module):
    """Shared limb encoder E, ascending message head M_up, ascending router R_up, motor head pi_A."""

    ROUTER_AGE_INPUTS = 0  # extra router inputs after h (AgeRouterLimbModule: 1)

    def __init__(self, dims: ModularDims = ModularDims()):
        super().__init__()
        self.router_sees_age = self.ROUTER_AGE_INPUTS > 0  # read by callers of the artifact (agents)
        self.register_buffer("obs_mean", torch.zeros(NUM_LIMBS, LIMB_OBS_DIM))
        self.register_buffer("obs_std", torch.ones(NUM_LIMBS, LIMB_OBS_DIM))
        self.norm_clip, self.age_cap, self.num_limbs = float(NORM_CLIP), float(AGE_CAP), int(NUM_LIMBS)
        self.encoder = mlp([LIMB_OBS_DIM + NUM_LIMBS, dims.limb_hidden, dims.h], out_act=True)
        self.msg_up = nn.Linear(dims.h, PAYLOAD_FLOATS)
        self.router_up = mlp([dims.h + self.ROUTER_AGE_INPUTS, dims.router_hidden, 1])
        nn.init.constant_(self.router_up[-1].bias, dims.router_init_bias)
        self.motor = mlp([dims.h + PAYLOAD_FLOATS + 1, *dims.motor_hidden, 3])
        self.motor[-1].weight.data.mul_(0.1)  # small initial actions (scratch training)

    def forward(self, limb_obs: torch.Tensor, limb_id: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return self.ascend(limb_obs, limb_id)

    @torch.jit.export
    def ascend(self, limb_obs: torch.Tensor, limb_id: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        h, msg = self.encode(limb_obs, limb_id)
        return h, msg, self.router_up(h).squeeze(-1)

    def encode(self, limb_obs: torch.Tensor, limb_id: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        x = ((limb_obs - self.obs_mean[limb_id]) / self.obs_std[limb_id]).clamp(-self.norm_clip, self.norm_clip)
        e = torch.nn.functional.one_hot(limb_id, self.num_limbs).to(x.dtype)
        h = self.encoder(torch.cat([x, e], dim=-1))
        # tanh keeps packet payloads bounded, whatever the cache holds
        return h, torch.tanh(self.msg_up(h))

    @torch.jit.export
    def act(self, h: torch.Tensor, msg_down: torch.Tensor, age_down: torch.Tensor) -> torch.Tensor:
        age = age_input(age_down, self.age_cap)
        return torch.tanh(self.motor(torch.cat([h, msg_down, age.unsqueeze(-1)], dim=-1)))


class AgeRouterLimbModule(LimbModule):
    """R_up([h, encode_age(age_up)]): the ascending router also sees how long ago this limb last
    sent up (the limb's own record, entering the step), so it can learn to end a silence."""

    ROUTER_AGE_INPUTS = 1

    def forward(self, limb_obs: torch.Tensor, limb_id: torch.Tensor,
                age_up: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return self.ascend(limb_obs, limb_id, age_up)

    @torch.jit.export
    def ascend(self, limb_obs: torch.Tensor, limb_id: torch.Tensor,
               age_up: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        h, msg = self.encode(limb_obs, limb_id)
        # the age column apart from h's, bias with h: a zero age column then gives exactly the
        # first layer of a router without it (warm starts: widen_router_inputs)
        first = self.router_up[0]
        h_dim = h.shape[-1]
        z = torch.nn.functional.linear(h, first.weight[:, :h_dim], first.bias)
        z = z + torch.nn.functional.linear(age_input(age_up, self.age_cap).unsqueeze(-1), first.weight[:, h_dim:])
        return h, msg, self.router_up[2](self.router_up[1](z)).squeeze(-1)


class CoordinatorModule(nn.Module):
    """Coordinator F, descending message heads M_down (4 x 32), descending router R_down([h^G, e_i])."""

    ROUTER_AGE_INPUTS = 0  # extra router inputs after [h^G, e_i] (AgeRouterCoordinatorModule: 1)

    def __init__(self, dims: ModularDims = ModularDims()):
        super().__init__()
        self.router_sees_age = self.ROUTER_AGE_INPUTS > 0
        self.register_buffer("obs_mean", torch.zeros(GLOBAL_OBS_DIM))
        self.register_buffer("obs_std", torch.ones(GLOBAL_OBS_DIM))
        self.norm_clip, self.age_cap, self.num_limbs, self.payload = float(NORM_CLIP), float(AGE_CAP), int(NUM_LIMBS), int(PAYLOAD_FLOATS)
        self.trunk = mlp([GLOBAL_OBS_DIM + NUM_LIMBS * (PAYLOAD_FLOATS + 1), dims.coord_hidden, dims.hg], out_act=True)
        self.msg_down = nn.Linear(dims.hg, NUM_LIMBS * PAYLOAD_FLOATS)
        self.router_down = mlp([dims.hg + NUM_LIMBS + self.ROUTER_AGE_INPUTS, dims.router_hidden, 1])
        nn.init.constant_(self.router_down[-1].bias, dims.router_init_bias)
        self.register_buffer("limb_onehot", torch.eye(NUM_LIMBS))

    def forward(self, global_obs: torch.Tensor, msg_up: torch.Tensor, age_up: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return self.coordinate(global_obs, msg_up, age_up)

    @torch.jit.export
    def coordinate(self, global_obs: torch.Tensor, msg_up: torch.Tensor, age_up: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        hg, m_down = self.global_messages(global_obs, msg_up, age_up)
        return hg, m_down, self.route_down(self.router_down_first(hg))

    def global_messages(self, global_obs: torch.Tensor, msg_up: torch.Tensor,
                        age_up: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        b = global_obs.shape[0]
        x = ((global_obs - self.obs_mean) / self.obs_std).clamp(-self.norm_clip, self.norm_clip)
        hg = self.trunk(torch.cat([x, msg_up.reshape(b, -1), age_input(age_up, self.age_cap)], dim=-1))
        return hg, torch.tanh(self.msg_down(hg)).reshape(b, self.num_limbs, self.payload)

    def router_down_first(self, hg: torch.Tensor) -> torch.Tensor:
        """R_down's first layer on [h^G, e_i] for the four limbs, (B, 4, hidden): it splits into
        W_h h^G, computed once per row, plus the limb's one-hot column W_e e_i, so no
        (B, 4, HG + 4) input is built."""
        first = self.router_down[0]
        hg_dim = hg.shape[-1]
        z = torch.nn.functional.linear(hg, first.weight[:, :hg_dim]).unsqueeze(1)
        return z + torch.nn.functional.linear(self.limb_onehot, first.weight[:, hg_dim:hg_dim + self.num_limbs],
                                              first.bias).unsqueeze(0)

    def route_down(self, z: torch.Tensor) -> torch.Tensor:
        return self.router_down[2](self.router_down[1](z)).squeeze(-1)


class AgeRouterCoordinatorModule(CoordinatorModule):
    """R_down([h^G, e_i, encode_age(age_down_i)]): each descending router also sees how long ago
    the coordinator last sent down to limb i (its own record, entering the step)."""

    ROUTER_AGE_INPUTS = 1

    def forward(self, global_obs: torch.Tensor, msg_up: torch.Tensor, age_up: torch.Tensor,
                age_down: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return self.coordinate(global_obs, msg_up, age_up, age_down)

    @torch.jit.export
    def coordinate(self, global_obs: torch.Tensor, msg_up: torch.Tensor, age_up: torch.Tensor,
                   age_down: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        hg, m_down = self.global_messages(global_obs, msg_up, age_up)
        age_column = self.router_down[0].weight[:, -1:]  # a zero column: exactly the router without it
        z = self.router_down_first(hg)
        z = z + torch.nn.functional.linear(age_input(age_down, self.age_cap).unsqueeze(-1), age_column)
        return hg, m_down, self.route_down(z)


class CentralActor(nn.Module):
    """The centralized reference: forward(state (B,48) raw) -> action mean (B,12)."""

    def __init__(self, hidden: tuple[int, ...] = (512, 256, 128)):
        super().__init__()
        self.register_buffer("obs_mean", torch.zeros(STATE_DIM))
        self.register_buffer("obs_std", torch.ones(STATE_DIM))
        self.norm_clip = float(NORM_CLIP)
        self.net = mlp([STATE_DIM, *hidden, 12])
        self.net[-1].weight.data.mul_(0.1)

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        x = ((state - self.obs_mean) / self.obs_std).clamp(-self.norm_clip, self.norm_clip)
        return torch.tanh(self.net(x))


class Critic(nn.Module):
    """Privileged critic V(privileged obs (B,123)), with its own running normalizer."""

    def __init__(self, hidden: tuple[int, ...] = (512, 256, 128)):
        super().__init__()
        self.norm = RunningNorm(PRIVILEGED_DIM)
        self.net = mlp([PRIVILEGED_DIM, *hidden, 1])

    def forward(self, priv: torch.Tensor) -> torch.Tensor:
        return self.net(self.norm(priv)).squeeze(-1)


class Policy(nn.Module):
    """Actor (central or modular) + learned log-std + the one 48-dim state normalizer.

    The state normalizer's statistics are copied, split with flycns_sim.observation.split_observation
    (the one definition of the split), into the exported modules' buffers by sync_normalizers().
    """

    def __init__(self, kind: str, init_std: float, dims: ModularDims = ModularDims()):
        super().__init__()
        assert kind in ("central", "modular")
        self.kind = kind
        self.state_norm = RunningNorm(STATE_DIM)
        self.log_std = nn.Parameter(torch.full((12,), float(torch.log(torch.tensor(init_std)))))
        if kind == "central":
            self.central = CentralActor()
        else:
            self.dims = dims
            age = dims.router_sees_age
            self.limb = (AgeRouterLimbModule if age else LimbModule)(dims)
            self.coordinator = (AgeRouterCoordinatorModule if age else CoordinatorModule)(dims)

    @torch.no_grad()
    def sync_normalizers(self) -> None:
        mean, std = self.state_norm.mean, self.state_norm.std()
        if self.kind == "central":
            self.central.obs_mean.copy_(mean)
            self.central.obs_std.copy_(std)
            return
        lm, gm = split_observation(mean)
        ls, gs = split_observation(std)
        self.limb.obs_mean.copy_(lm)
        self.limb.obs_std.copy_(ls)
        self.coordinator.obs_mean.copy_(gm)
        self.coordinator.obs_std.copy_(gs)


def policy_for(cfg: TrainConfig) -> Policy:
    """The policy a training config describes (its method's kind, the architecture options)."""
    kind = "modular" if method_spec(cfg.method).modular else "central"
    return Policy(kind, cfg.ppo.init_std, ModularDims(router_sees_age=cfg.router_sees_age))


ROUTER_FIRST_LAYERS = ("limb.router_up.0.weight", "coordinator.router_down.0.weight")


def widen_router_inputs(parent: dict[str, torch.Tensor], policy: Policy) -> tuple[dict[str, torch.Tensor], list[str]]:
    """A parent's state dict fitted to `policy` whose routers see their channel's age and the
    parent's do not: each router's first layer gains a zero age column (its last input), so the
    policy computes exactly what the parent did. Returns the new dict and one line per widened layer."""
    target, state, lines = policy.state_dict(), dict(parent), []
    for key in ROUTER_FIRST_LAYERS:
        if key not in state or key not in target or state[key].shape == target[key].shape:
            continue
        old, extra = state[key], target[key].shape[1] - state[key].shape[1]
        if old.shape[0] != target[key].shape[0] or extra != 1:
            raise ValueError(f"{key}: {tuple(old.shape)} cannot become {tuple(target[key].shape)} by an age column")
        state[key] = torch.cat([old, old.new_zeros(old.shape[0], extra)], dim=1)
        lines.append(f"{key} {tuple(old.shape)} -> {tuple(state[key].shape)} (zero age column)")
    return state, lines


@torch.no_grad()
def set_router_rates(policy: Policy, rate_up: float, rate_down: float) -> list[str]:
    """Each router's output layer to weight 0 and bias logit(rate of its direction): every channel
    sends with p = rate whatever it sees, so under a diffused gate the policy starts on the schedule
    PERIODIC ran at those rates (docs/experiments.md, remedy 3). Returns one line per layer."""
    lines = []
    for name, layer, rate in (("limb.router_up", policy.limb.router_up[-1], rate_up),
                              ("coordinator.router_down", policy.coordinator.router_down[-1], rate_down)):
        if not 0.0 < rate < 1.0:
            raise ValueError(f"{name}: a send rate in (0, 1) is needed, got {rate}")
        logit = math.log(rate / (1.0 - rate))
        layer.weight.zero_()
        layer.bias.fill_(logit)
        lines.append(f"{name}[-1]: weight 0, bias logit({rate:g}) = {logit:.4f}")
    return lines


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
