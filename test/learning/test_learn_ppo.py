"""PPO loss terms, gate log-prob re-evaluation, the Lagrange multiplier, the prior, effective rank."""
import math

import numpy as np
import pytest
import torch

from fake_env import FakeEnv
from flycns_learning.bus import BusState
from flycns_learning.connectome import effective_rank, p_bio_from_matrices
from flycns_learning.model import Critic, Policy
from flycns_learning.config import CommConfig, PPOConfig
from flycns_learning.model import ActorCritic
from flycns_learning.ppo import dual_ascent, kl_to_prior, ppo_losses
from flycns_learning.runner import collect_rollout
from flycns_learning.storage import RolloutStorage, compute_gae


def test_clipped_policy_loss_matches_a_hand_computed_batch():
    torch.manual_seed(0)
    pol, critic = Policy("central", 0.5), Critic()
    ac = ActorCritic(pol, critic, CommConfig("central"))
    s = torch.randn(2, 48)
    with torch.no_grad():
        mean = pol.central(s)
    a = mean + 0.5 * torch.ones(2, 12)  # each dim 1 std off the mean
    logp_now = 12 * (-0.5 - math.log(0.5) - 0.5 * math.log(2 * math.pi))
    # old log-probs chosen so the ratios are 1.5 (clipped to 1.2) and 0.5 (clipped to 0.8)
    old = torch.tensor([logp_now - math.log(1.5), logp_now - math.log(0.5)])
    adv = torch.tensor([1.0, -1.0])  # normalized: (1, -1)/std -> (0.7071, -0.7071)
    mb = dict(state=s, priv=torch.zeros(2, 123), action=a, logp=old, adv=adv, ret=torch.zeros(2))
    cfg = PPOConfig(clip=0.2, value_coef=0.0)
    loss, d = ppo_losses(ac, mb, cfg, 0.0, 1.0, 1.0)
    an = adv / adv.std()
    expected = -0.5 * (min(1.5 * an[0], 1.2 * an[0]) + min(0.5 * an[1], 0.8 * an[1]))
    assert float(d["pg"]) == pytest.approx(float(expected), abs=1e-5)
    assert float(d["clipfrac"]) == pytest.approx(1.0)
    assert loss.item() == pytest.approx(float(expected), abs=1e-5)


def test_value_loss_is_half_squared_error():
    pol, critic = Policy("central", 0.5), Critic()
    ac = ActorCritic(pol, critic, CommConfig("central"))
    priv = torch.randn(4, 123)
    with torch.no_grad():
        v = critic(priv)
    mb = dict(state=torch.randn(4, 48), priv=priv, action=torch.zeros(4, 12), logp=torch.zeros(4),
              adv=torch.randn(4), ret=v + 2.0)
    _, d = ppo_losses(ac, mb, PPOConfig(), 0.0, 1.0, 1.0)
    assert float(d["v"]) == pytest.approx(2.0, rel=1e-5)


def test_gae_on_a_two_step_episode():
    r = RolloutStorage(steps=2, envs=1, modular=False)
    r.value[:] = torch.tensor([[0.5], [0.2]])
    r.reward[:] = torch.tensor([[1.0], [2.0]])
    r.done[:] = torch.tensor([[0.0], [1.0]])
    compute_gae(r, torch.tensor([9.0]), gamma=0.9, lam=0.8)
    d1 = 2.0 - 0.2  # terminal: no bootstrap from 9.0
    d0 = 1.0 + 0.9 * 0.2 - 0.5
    assert r.advantages[1, 0] == pytest.approx(d1)
    assert r.advantages[0, 0] == pytest.approx(d0 + 0.9 * 0.8 * d1)


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
@pytest.mark.parametrize("method", ["flycns", "asym", "full"])
def test_gate_log_probs_reevaluated_from_stored_samples_equal_the_rollout_ones(method, precision):
    torch.manual_seed(0)
    env = FakeEnv(8)
    pol, critic = Policy("modular", 0.3), Critic()
    comm = CommConfig(method, budget=0.25, anneal_start=0.0, anneal_end=0.5)
    ac = ActorCritic(pol, critic, comm, precision)
    obs = env.reset()
    gen = torch.Generator().manual_seed(0)
    r, *_ , last_v = collect_rollout(env, ac, obs, BusState.initial(8), (env.episode_ids.copy(), env.step_in_episode.copy()),
                                     PPOConfig(unroll=12), 0.4, gen)  # p_min = 0.2: gates are random
    assert 0.0 < r.p_min < 1.0 or method == "full"
    compute_gae(r, last_v, 0.97, 0.95)
    mb = r.flatten()
    if method != "full":
        assert 0 < float(mb["g_up"].mean()) < 1  # some packets were skipped
    _, d = ppo_losses(ac, mb, PPOConfig(), 0.0, 1.0, r.p_min)
    assert float(d["approx_kl"]) < 1e-10  # ratio == 1: the same gates, caches and log-probs


def test_lambda_rises_over_budget_and_falls_to_zero_under_it():
    lam = 0.0
    for _ in range(5):
        lam = dual_ascent(lam, cost=0.6, budget_t=0.25, lr=1.0)
    assert lam == pytest.approx(5 * 0.35)
    for _ in range(20):
        lam = dual_ascent(lam, cost=0.1, budget_t=0.25, lr=1.0)
    assert lam == 0.0


def test_budget_term_pushes_send_probabilities_down():
    torch.manual_seed(0)
    env = FakeEnv(8)
    pol, critic = Policy("modular", 0.3), Critic()
    ac = ActorCritic(pol, critic, CommConfig("asym", budget=0.25))
    r, *_, last_v = collect_rollout(env, ac, env.reset(), BusState.initial(8), (env.episode_ids.copy(), env.step_in_episode.copy()),
                                    PPOConfig(unroll=4), 0.9, torch.Generator().manual_seed(0))
    compute_gae(r, last_v, 0.97, 0.95)
    mb = r.flatten()
    loss_hi, _ = ppo_losses(ac, mb, PPOConfig(), 10.0, 0.25, r.p_min)
    loss_lo, _ = ppo_losses(ac, mb, PPOConfig(), 0.0, 0.25, r.p_min)
    bias = pol.limb.router_up[-1].bias
    g_hi = torch.autograd.grad(loss_hi, bias)[0]
    g_lo = torch.autograd.grad(loss_lo, bias)[0]
    assert float(g_hi - g_lo) > 0  # descent lowers the ascending logit


def test_prior_gradient_pulls_allocation_toward_p_bio():
    p_bio = (0.5544605, 0.4455395)
    u = torch.tensor(0.8, requires_grad=True)
    d = torch.tensor(0.2, requires_grad=True)
    kl = kl_to_prior(u, d, p_bio)
    kl.backward()
    assert float(kl) > 0
    assert u.grad > 0 and d.grad < 0  # too much ascending traffic: descent lowers u, raises d
    u2 = torch.tensor(0.1, requires_grad=True)
    d2 = torch.tensor(0.9, requires_grad=True)
    kl_to_prior(u2, d2, p_bio).backward()
    assert u2.grad < 0 and d2.grad > 0
    assert float(kl_to_prior(torch.tensor(p_bio[0]), torch.tensor(p_bio[1]), p_bio)) == pytest.approx(0.0, abs=1e-7)


def test_effective_rank_identity_is_n_and_rank_one_is_one():
    assert effective_rank(np.eye(3)) == pytest.approx(3.0)
    assert effective_rank(np.eye(5)) == pytest.approx(5.0)
    v = np.arange(1, 4)[:, None] * np.arange(1, 17)[None, :]
    assert effective_rank(v) == pytest.approx(1.0)
    assert p_bio_from_matrices(np.eye(3), np.eye(3)) == pytest.approx((0.5, 0.5))


def test_curriculum_floor_never_exceeds_the_working_budget():
    c = CommConfig("flycns", budget=0.25, anneal_start=0.1, anneal_end=0.6)
    for x in np.linspace(0, 1, 51):
        assert c.p_min(x) <= c.working_budget(x) + 1e-12
    assert c.p_min(0.05) == 1.0 and c.p_min(0.6) == 0.0 and c.working_budget(1.0) == 0.25


def test_no_curriculum_leaves_the_gates_free_from_the_first_iteration():
    c = CommConfig("flycns", budget=0.25, anneal_start=0.0, anneal_end=0.0)
    assert c.p_min(0.0) == 0.0 and c.working_budget(0.0) == 0.25
    assert CommConfig("full", anneal_start=0.0, anneal_end=0.0).p_min(0.0) == 1.0


def test_pi_multiplier_drops_to_zero_as_soon_as_the_cost_is_under_budget():
    from flycns_learning.ppo import pi_lagrangian

    integral = 0.0
    for _ in range(10):
        lam, integral = pi_lagrangian(integral, cost=0.5, budget_t=0.25, ki=0.1, kp=5.0)
    assert lam == pytest.approx(10 * 0.025 + 5 * 0.25)
    lam, integral = pi_lagrangian(integral, cost=0.2, budget_t=0.25, ki=0.1, kp=5.0)
    assert lam == pytest.approx(integral) and lam < 0.25  # the proportional part is gone at once
    lam_da, _ = pi_lagrangian(0.3, cost=0.5, budget_t=0.25, ki=1.0, kp=0.0)
    assert lam_da == pytest.approx(0.55)  # kp = 0 is plain dual ascent
