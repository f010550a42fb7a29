"""The diffused gate in training (bus_step's credits, the rollout, PPO's log-probability, gated
DAgger), export and the in-process evaluator; and the warm start whose routers begin at given rates."""
import dataclasses
import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest
import torch

from fake_env import FakeEnv
from lockstep import assert_same_step, both_step
from flycns_bridge import gating
from flycns_bridge.bus_spec import Direction
from flycns_bridge.gating import GateMode, GateSpec
from flycns_learning.bus import BusState, SampledGates, StoredGates, StraightThroughGates, bus_step
from flycns_learning.checkpoint import load_checkpoint, schedule_rates
from flycns_learning.config import CommConfig, GatedDaggerConfig, PPOConfig, default_config
from flycns_learning.evaluator import load_controller
from flycns_learning.export import export_policy
from flycns_learning.gated_dagger import run_gated_dagger
from flycns_learning.model import ActorCritic, Critic, Policy
from flycns_learning.policy_io import export_checkpoint
from flycns_learning.ppo import gate_log_prob, ppo_losses
from flycns_learning.runner import Trainer, collect_rollout
from flycns_learning.storage import compute_gae
from flycns_sim.observation import split_observation

ROOT = pathlib.Path(__file__).resolve().parents[2]
DIFFUSED = CommConfig("flycns", budget=0.25, anneal_end=0.5, learned_gate="diffused")


def _policy(seed: int = 0, bias: float = -0.4) -> Policy:
    torch.manual_seed(seed)
    pol = Policy("modular", 0.3)
    with torch.no_grad():  # p about 0.4: the credits move and the sends vary
        pol.limb.router_up[-1].bias.fill_(bias)
        pol.coordinator.router_down[-1].bias.fill_(bias)
    return pol


def test_only_learned_gates_can_be_diffused():
    assert DIFFUSED.gate_mode is GateMode.DIFFUSED and DIFFUSED.keeps_credit
    assert CommConfig("asym", learned_gate="diffused").gate_specs(1.0)[0].mode is GateMode.DIFFUSED
    assert not CommConfig("flycns").keeps_credit
    for method in ("periodic", "full"):
        with pytest.raises(ValueError, match="learned gates"):
            CommConfig(method, learned_gate="diffused")
    with pytest.raises(ValueError, match="not one of"):
        CommConfig("flycns", learned_gate="periodic")


def test_bus_step_carries_the_credits_and_resets_them_with_the_episode():
    pol, n = _policy(), 6
    bus = BusState.initial(n, credit=True)
    for d, credit in ((Direction.ASCENDING, bus.up_credit), (Direction.DESCENDING, bus.down_credit)):
        assert credit.dtype == torch.float64
        np.testing.assert_array_equal(credit.numpy(), np.tile(gating.initial_credit(np.arange(4), d), (n, 1)))
    spec = GateSpec(GateMode.DIFFUSED, 0.0, 3)
    ids, steps = np.arange(n), np.zeros(n, np.int64)
    lo, go = split_observation(torch.randn(n, 48))
    with torch.no_grad():
        out = bus_step(pol.limb, pol.coordinator, lo, go, bus, SampledGates(spec, Direction.ASCENDING, ids, steps),
                       SampledGates(spec, Direction.DESCENDING, ids, steps))
    p_up = gating.gate_probability(out.logit_up.double().numpy())
    np.testing.assert_allclose(out.state.up_credit.numpy(), bus.up_credit.numpy() + p_up - out.g_up.numpy(), atol=1e-12)
    done = torch.tensor([True, False, False, False, False, True])
    reset = out.state.after_reset(done)
    assert torch.equal(reset.up_credit[done], bus.up_credit[done])
    assert torch.equal(reset.down_credit[~done], out.state.down_credit[~done])
    with pytest.raises(ValueError, match="credit"):  # a diffused gate never runs without its credit
        SampledGates(spec, Direction.ASCENDING, ids, steps)(out.logit_up, None)


def _rollout(comm: CommConfig, n: int = 8, unroll: int = 10):
    torch.manual_seed(0)
    env = FakeEnv(n, episode_length=7)  # short episodes: resets inside the rollout
    ac = ActorCritic(_policy(), Critic(), comm, "fp32")
    obs = env.reset()
    r, *_, last_v = collect_rollout(env, ac, obs, BusState.initial(n, comm.keeps_credit),
                                    (env.episode_ids.copy(), env.step_in_episode.copy()), PPOConfig(unroll=unroll),
                                    1.0, torch.Generator().manual_seed(0))
    compute_gae(r, last_v, 0.97, 0.95)
    return ac, r


def test_the_rollout_stores_the_credits_and_ppo_takes_the_log_probability_at_them():
    ac, r = _rollout(DIFFUSED)
    assert r.p_min == 0.0
    c_up, g_up, done = r.bus.up_credit, r.g_up, r.done
    assert c_up.dtype == torch.float64 and -1 < c_up.min() and c_up.max() < 1
    # each step's stored credit is the update of the one before, or the phase after a reset
    mb = r.flatten()
    _, out = ac.act_mean(mb["state"], BusState(mb["up_msg"], mb["up_age"], mb["down_msg"], mb["down_age"],
                                               mb["up_credit"], mb["down_credit"]),
                           StoredGates(mb["g_up"]), StoredGates(mb["g_down"]))
    p_up = gating.gate_probability(out.logit_up.double(), 0.0).reshape(c_up.shape)
    after = gating.update_credit(c_up[:-1], p_up[:-1], g_up[:-1])
    phase = gating.initial_credit(np.arange(4), 0)
    expected = torch.where(done[:-1, :, None] > 0, torch.from_numpy(phase), after)
    torch.testing.assert_close(c_up[1:], expected, atol=1e-5, rtol=0)
    # before any update PPO's re-evaluation gives the rollout's log-probabilities: ratio 1
    _, diag = ppo_losses(ac, mb, PPOConfig(), 0.0, 0.25, r.p_min)
    assert float(diag["approx_kl"]) < 1e-9 and float(diag["clipfrac"]) == 0.0
    # and they are the diffused ones: a coin's log-probability of the same sends differs
    lp_coin, _, _ = gate_log_prob(mb["g_up"], mb["g_down"], out.logit_up, out.logit_down, 0.0)
    lp, p, _ = gate_log_prob(mb["g_up"], mb["g_down"], out.logit_up, out.logit_down, 0.0, mb["up_credit"],
                             mb["down_credit"])
    assert not torch.allclose(lp, lp_coin)
    torch.testing.assert_close(p, gating.gate_probability(out.logit_up, 0.0))  # the budget's term stays on p


def test_the_log_probability_has_the_gradient_of_p_where_q_is_not_clipped():
    logit = torch.zeros(1, 4, requires_grad=True)
    credit = torch.tensor([[0.2, 0.7, -0.7, 0.0]], dtype=torch.float64)
    g = torch.ones(1, 4)
    lp, _, _ = gate_log_prob(g, torch.zeros(1, 4), logit, torch.zeros(1, 4), 0.0, credit, torch.zeros(1, 4))
    lp.backward()
    # q = c + 0.5: 0.7 -> q clipped at 1 (no gradient), -0.7 -> q clipped at 0 (none); else d log q / d logit = 0.25 / q
    np.testing.assert_allclose(logit.grad.numpy()[0], [0.25 / 0.7, 0.0, 0.0, 0.25 / 0.5], rtol=1e-5)


def test_straight_through_diffused_gates_send_as_sampled_and_pass_the_gradient_of_p():
    ids, steps = np.arange(8), np.full(8, 3)
    logit = torch.randn(8, 4, dtype=torch.float64, requires_grad=True)
    credit = torch.from_numpy(np.random.default_rng(0).uniform(-0.9, 0.9, size=(8, 4)))
    u = torch.from_numpy(gating.gate_uniforms(0, ids, steps, 0))
    st = StraightThroughGates(u)
    g, after = st(logit, credit)
    sampled, after_sampled = SampledGates(GateSpec(GateMode.DIFFUSED), Direction.ASCENDING, ids, steps)(logit, credit)
    assert torch.equal(g.detach().float(), sampled)
    torch.testing.assert_close(after, after_sampled)
    assert not after.requires_grad
    g.sum().backward()
    torch.testing.assert_close(logit.grad, (st.p * (1 - st.p)).detach())


def test_gated_dagger_runs_with_the_diffused_gate():
    torch.manual_seed(0)
    env = FakeEnv(num_envs=16)
    policy = _policy()
    before = policy.limb.router_up[-1].weight.detach().clone()
    teacher = lambda s: torch.tanh(s @ torch.from_numpy(env.w).float())
    cfg = GatedDaggerConfig(iterations=2, steps_per_iter=8, sequences_per_batch=8, max_sequences_per_iter=32, lr=1e-3)
    info = run_gated_dagger(policy, env, teacher, cfg, DIFFUSED, torch.Generator().manual_seed(0), log=lambda s: None)
    assert np.isfinite(info["final_mse"]) and 0 < info["send_rate"] < 1
    assert not torch.equal(before, policy.limb.router_up[-1].weight)


def test_the_evaluator_runs_the_training_step_of_a_diffused_policy(tmp_path):
    pol = _policy(1)
    pol.state_norm.update(torch.randn(300, 48))
    pol.sync_normalizers()
    export_policy(pol, tmp_path, dict(method="flycns", gates=dict(mode="diffused", p_min=0.0, seed=7)))
    for mode in (None, "deterministic"):
        ctrl = load_controller(tmp_path, mode)
        spec = ctrl.policy.gate_up
        assert spec.mode is (GateMode.DIFFUSED if mode is None else GateMode.DIFFUSED_DETERMINISTIC)
        n, ids = 4, np.array([3, 4, 5, 6])
        ctrl.reset(ids)
        bus = BusState.initial(n, credit=True)
        sent = []
        for t in range(25):
            # the senders' credits entering step t (batch-1 and batched logits differ in float32 rounding)
            for r, (limbs, coordinator) in enumerate(ctrl.resets):
                np.testing.assert_allclose([limb.up_credit[0] for limb in limbs], bus.up_credit[r].numpy(), atol=1e-6)
                np.testing.assert_allclose(coordinator.down_credit, bus.down_credit[r].numpy(), atol=1e-6)
            a_eval, info, out = both_step(ctrl, pol, bus, spec, ids, t, torch.randn(n, 48))
            bus = out.state
            assert_same_step(a_eval, info, out)
            sent.append(out.g_down.mean().item())
        assert 0 < np.mean(sent) < 1


def _trainer(tmp_path, out, method="flycns", init=None, **kw):
    cfg = default_config(method, 0.25, out_dir=str(tmp_path / out), total_steps=8 * 6 * 4, seed=3, precision="fp32",
                         compile_update=False, init_checkpoint=init, **kw)
    cfg.ppo.num_envs, cfg.ppo.unroll, cfg.ppo.epochs, cfg.ppo.minibatches = 8, 6, 2, 2
    return cfg


def test_a_warm_start_from_rates_sets_each_router_to_its_directions_rate_and_trains_with_the_diffused_gate(tmp_path):
    parent_cfg = _trainer(tmp_path, "parent", "periodic")
    parent_cfg.comm.rate_up, parent_cfg.comm.rate_down = 0.1, 0.38
    parent = Trainer(parent_cfg, env_factory=lambda: FakeEnv(8, seed=3), log=lambda s: None)
    parent.iterate()
    parent.save()
    parent_ck = tmp_path / "parent" / "checkpoint.pt"
    assert schedule_rates(parent_ck) == (0.1, 0.38)  # no manifest beside it: the checkpoint's config
    (tmp_path / "parent" / "manifest.json").write_text(json.dumps(dict(gates=dict(rate_up=0.0993, rate_down=0.3804))))
    assert schedule_rates(parent_ck) == (0.0993, 0.3804)  # a policy folder's manifest
    cfg = _trainer(tmp_path, "child", init=str(parent_ck), router_bias_from_rates=True)
    cfg.comm = dataclasses.replace(cfg.comm, learned_gate="diffused", rate_up=0.0993, rate_down=0.3804,
                                   anneal_start=0.0, anneal_end=0.0)
    lines = []
    child = Trainer(cfg, env_factory=lambda: FakeEnv(8, seed=3), log=lines.append)
    assert sum("router output set to the rates" in line for line in lines) == 2, lines
    gen = torch.Generator().manual_seed(1)
    lo, go = torch.randn(16, 4, 9, generator=gen), torch.randn(16, 12, generator=gen)
    with torch.no_grad():
        out = bus_step(child.policy.limb, child.policy.coordinator, lo, go, BusState.initial(16, credit=True),
                       *(lambda l, c: (torch.ones_like(l), None),) * 2)
    torch.testing.assert_close(gating.gate_probability(out.logit_up), torch.full((16, 4), 0.0993))
    torch.testing.assert_close(gating.gate_probability(out.logit_down), torch.full((16, 4), 0.3804))
    # the heads are the parent's
    assert torch.equal(child.policy.limb.motor[0].weight, parent.policy.limb.motor[0].weight)
    rows = [child.iterate() for _ in range(2)]
    assert all(np.isfinite(r["pg"]) for r in rows)
    child.save()
    ck = load_checkpoint(tmp_path / "child" / "checkpoint.pt")
    assert ck["config"]["comm"]["learned_gate"] == "diffused" and ck["config"]["router_bias_from_rates"] is True
    assert len(ck["bus"]) == 6 and ck["bus"][4].dtype == torch.float64  # the credits resume with the run
    resumed = Trainer(cfg, env_factory=lambda: FakeEnv(8, seed=3), log=lambda s: None)
    assert resumed.try_resume() and torch.equal(resumed.bus.up_credit, child.bus.up_credit)
    export_checkpoint(tmp_path / "child" / "checkpoint.pt", tmp_path / "policy")
    manifest = json.loads((tmp_path / "policy" / "manifest.json").read_text())
    gates = manifest["gates"]
    assert gates["mode"] == "diffused" and gates["p_min"] == 0.0 and "credit" in gates["diffused_credit"]
    assert "periodic_phase" not in gates and manifest["router_bias_from_rates"] is True
    assert (gates["rate_up"], gates["rate_down"]) == (0.0993, 0.3804)
    assert manifest["training_path"] == "warm-start+ppo" and manifest["parent_checkpoint"] == str(parent_ck)


def test_train_start_only_saves_the_warm_start_before_any_iteration(tmp_path):
    """The remedies' start point (docs/experiments.md's warm-start table) is a command."""
    parent = ROOT / "policies" / "periodic_b025" / "checkpoint.pt"
    out = tmp_path / "start"
    subprocess.run([sys.executable, str(ROOT / "scripts" / "train"), "--method", "flycns", "--budget", "0.25",
                    "--init", str(parent), "--gate", "diffused", "--router-bias-from-rates", "--no-dagger",
                    "--start-only", "--num-envs", "8", "--env-threads", "1", "--torch-threads", "1",
                    "--out", str(out)], check=True, capture_output=True)
    ck, src = load_checkpoint(out / "checkpoint.pt"), load_checkpoint(parent)
    assert ck["iteration"] == 0 and ck["env_steps"] == 0
    up, down = schedule_rates(parent)
    pol = ck["policy"]
    for key, rate in (("limb.router_up.2", up), ("coordinator.router_down.2", down)):
        assert torch.all(pol[f"{key}.weight"] == 0)
        torch.testing.assert_close(torch.sigmoid(pol[f"{key}.bias"]), torch.full_like(pol[f"{key}.bias"], rate))
    heads = [k for k in pol if "router" not in k and k != "log_std"]
    assert heads and all(torch.equal(pol[k], src["policy"][k]) for k in heads)  # the parent's, not updated


# From the code before the diffused gate: sha256 of the sends of three rollouts (FakeEnv(8), fp32,
# unroll 12, progress 0.3 / 0.5 / 0.7) per method, and each rollout's summed log-probability and
# first PPO loss. The existing training paths must be unchanged.
TRAINING_BEFORE = {
    "flycns": ("ba4253c13423fe8720ce01e677be4b3e159d06db743215468a692cd1e7b046a3",
               [(-353.8299865722656, 0.8818410038948059), (-436.57794189453125, 0.705642580986023),
                (-378.36370849609375, 0.5512240529060364)]),
    "periodic": ("44c4d29bff91ab57c6f6d5bfe5c715050d7230af4d5a933a6dde6c319a1dbffe",
                 [(-271.853515625, 0.3958702087402344), (-297.19635009765625, 0.2289942502975464),
                  (-226.83448791503906, 0.07463178038597107)]),
}


@pytest.mark.parametrize("method", sorted(TRAINING_BEFORE))
def test_the_stochastic_and_periodic_training_paths_are_unchanged(method):
    import hashlib

    torch.manual_seed(0)
    env = FakeEnv(8)
    rates = dict(rate_up=0.1, rate_down=0.38) if method == "periodic" else {}
    ac = ActorCritic(Policy("modular", 0.3), Critic(), CommConfig(method, budget=0.25, anneal_end=0.5, **rates), "fp32")
    obs, bus, ep = env.reset(), BusState.initial(8), (env.episode_ids.copy(), env.step_in_episode.copy())
    h, sums = hashlib.sha256(), []
    for it in range(3):
        r, obs, bus, ep, last_v = collect_rollout(env, ac, obs, bus, ep, PPOConfig(unroll=12), 0.3 + 0.2 * it,
                                                  torch.Generator().manual_seed(it))
        assert r.bus.up_credit is None and bus.up_credit is None
        h.update(np.packbits(r.g_up.numpy() > 0.5).tobytes())
        h.update(np.packbits(r.g_down.numpy() > 0.5).tobytes())
        compute_gae(r, last_v, 0.97, 0.95)
        loss, _ = ppo_losses(ac, r.flatten(), PPOConfig(), 0.5, 0.25, r.p_min)
        sums.append((float(r.logp.sum()), float(loss)))
    digest, expected = TRAINING_BEFORE[method]
    assert h.hexdigest() == digest
    np.testing.assert_allclose(sums, expected, rtol=1e-5)
