"""DAgger: plain (all gates open) and through the gated bus with straight-through gates."""
import numpy as np
import pytest
import torch

from fake_env import FakeEnv
from flycns_bridge.gating import periodic_send
from flycns_learning.bus import StraightThroughGates
from flycns_learning.config import CommConfig, DaggerConfig, GatedDaggerConfig
from flycns_learning.dagger import run_dagger
from flycns_learning.gated_dagger import run_gated_dagger
from flycns_learning.model import Policy


class LinearTeacher:
    def __init__(self, env: FakeEnv):
        self.w = torch.from_numpy(env.w.astype(np.float32))

    def __call__(self, state: torch.Tensor) -> torch.Tensor:
        return torch.tanh(state @ self.w)


def _mse(lines):
    return [float(line.split("mse ")[1].split()[0]) for line in lines]


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_dagger_with_full_communication_reduces_the_imitation_error(precision):
    torch.manual_seed(0)
    env, lines = FakeEnv(num_envs=32), []
    run_dagger(Policy("modular", 0.1), env, LinearTeacher(env), DaggerConfig(iterations=4, steps_per_iter=8, batch_size=128),
               torch.Generator().manual_seed(0), log=lines.append, train_threads=1, precision=precision)
    mse = _mse(lines)
    assert mse[-1] < mse[0]


def test_straight_through_gates_send_as_drawn_and_pass_the_probability_gradient():
    logits = torch.tensor([[-1.0, 0.0, 1.0, 2.0]], requires_grad=True)
    u = torch.tensor([[0.5, 0.4, 0.9, 0.1]])
    gates = StraightThroughGates(u)
    g, credit = gates(logits)
    assert g.tolist() == [[0.0, 1.0, 0.0, 1.0]]  # u < sigmoid(logit)
    assert credit is None  # no credit without a diffused gate
    g.sum().backward()
    p = torch.sigmoid(logits.detach())
    torch.testing.assert_close(logits.grad, p * (1 - p))


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_gated_dagger_holds_the_send_rate_at_the_budget(precision):
    torch.manual_seed(0)
    env, lines = FakeEnv(num_envs=32), []
    policy = Policy("modular", 0.1)  # routers start at sigmoid(3) = 0.95, far over budget
    cfg = GatedDaggerConfig(iterations=8, steps_per_iter=8, sequences_per_batch=16, max_sequences_per_iter=128,
                            lr=1e-3)
    info = run_gated_dagger(policy, env, LinearTeacher(env), cfg, CommConfig("flycns", budget=0.25),
                            torch.Generator().manual_seed(0), log=lines.append, precision=precision)
    sent = [float(line.split("sent ")[1].split()[0]) for line in lines]
    assert sent[0] > 0.8 and 0.15 < info["send_rate"] < 0.35
    assert np.isfinite(info["final_mse"])


def test_gated_dagger_budget_falls_from_full_to_the_target_over_the_anneal_fraction():
    cfg = GatedDaggerConfig(iterations=10, anneal=0.5)
    assert [round(cfg.working_budget(i, 0.25), 3) for i in (0, 1, 5, 9)] == [1.0, 0.85, 0.25, 0.25]
    assert GatedDaggerConfig(anneal=0.0).working_budget(0, 0.25) == 0.25


def test_gated_dagger_replays_a_periodic_schedule_at_its_rates():
    torch.manual_seed(0)
    env, lines = FakeEnv(num_envs=16), []
    comm = CommConfig("periodic", rate_up=0.25, rate_down=0.5)
    cfg = GatedDaggerConfig(iterations=2, steps_per_iter=8, sequences_per_batch=8, max_sequences_per_iter=16)
    info = run_gated_dagger(Policy("modular", 0.1), env, LinearTeacher(env), cfg, comm, torch.Generator().manual_seed(0),
                            log=lines.append)
    steps, limbs = np.arange(8, 16)[:, None], np.arange(4)[None]  # the second window: steps 8..15
    expected = np.mean([periodic_send(steps, limbs, 0, 0.25).mean(), periodic_send(steps, limbs, 1, 0.5).mean()])
    assert info["send_rate"] == expected
