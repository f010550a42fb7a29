"""Routers that see their own channel's age (ModularDims.router_sees_age, issue 12 item 3).

Off by default (every other test runs without it). On: R_up sees [h, age_up], R_down sees
[h^G, e_i, age_down_i], each the channel's age entering the step; a warm start from a policy
without it adds a zero age column and so computes what the parent did.
"""
import numpy as np
import pytest
import torch

from fake_env import FakeEnv
from lockstep import assert_same_step, both_step
from flycns_bridge.gating import GateMode, GateSpec
from flycns_bridge.message_cache import AGE_CAP
from flycns_learning.bus import BusState, StoredGates, bus_step
from flycns_learning.checkpoint import load_checkpoint
from flycns_learning.config import CommConfig, GatedDaggerConfig, default_config
from flycns_learning.evaluator import load_controller
from flycns_learning.export import export_policy
from flycns_learning.gated_dagger import run_gated_dagger
from flycns_learning.model import ModularDims, Policy, widen_router_inputs
from flycns_learning.policy_io import policy_from_checkpoint, read_manifest
from flycns_learning.precision import autocast
from flycns_learning.runner import Trainer

AGE = ModularDims(router_sees_age=True)


def _random_bus(b: int, gen: torch.Generator) -> BusState:
    age = lambda: torch.randint(0, int(AGE_CAP) + 1, (b, 4), generator=gen).float()
    msg = lambda: torch.randn(b, 4, 32, generator=gen).tanh()
    return BusState(msg(), age(), msg(), age())


def _parent_and_child():
    torch.manual_seed(2)
    parent = Policy("modular", 0.2)
    parent.state_norm.update(torch.randn(300, 48))
    parent.sync_normalizers()
    child = Policy("modular", 0.2, AGE)
    state, widened = widen_router_inputs(parent.state_dict(), child)
    child.load_state_dict(state)
    return parent, child, widened


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_a_zero_age_column_reproduces_the_parents_logits_exactly(precision, tmp_path):
    parent, child, widened = _parent_and_child()
    assert len(widened) == 2 and all("zero age column" in line for line in widened)
    gen = torch.Generator().manual_seed(0)
    b = 32
    lo, go, bus = torch.randn(b, 4, 9, generator=gen), torch.randn(b, 12, generator=gen), _random_bus(b, gen)
    g_up, g_down = (torch.rand(b, 4, generator=gen) < 0.5).float(), (torch.rand(b, 4, generator=gen) < 0.5).float()
    outs = []
    for pol in (parent, child):
        with torch.no_grad(), autocast(precision):
            outs.append(bus_step(pol.limb, pol.coordinator, lo, go, bus, StoredGates(g_up), StoredGates(g_down)))
    for name in ("logit_up", "logit_down", "action_mean"):
        assert torch.equal(getattr(outs[0], name), getattr(outs[1], name)), name
    # and so do the exported artifacts, called with the ages
    export_policy(child, tmp_path / "child", dict(method="flycns", gates=dict(mode="stochastic")))
    limb = torch.jit.load(str(tmp_path / "child" / "limb.pt"))
    ids = torch.arange(4).repeat(b)
    with torch.no_grad():
        _, _, l_up = limb.ascend(lo.reshape(-1, 9), ids, bus.up_age.reshape(-1))
        _, _, l_parent = parent.limb.ascend(lo.reshape(-1, 9), ids)
    assert torch.equal(l_up, l_parent)


def test_the_routers_logit_changes_with_its_own_channels_age():
    torch.manual_seed(3)
    pol = Policy("modular", 0.2, AGE)  # a fresh age column is not zero
    lo, ids = torch.randn(4, 9), torch.arange(4)
    with torch.no_grad():
        h0, m0, fresh = pol.limb.ascend(lo, ids, torch.zeros(4))
        h1, m1, stale = pol.limb.ascend(lo, ids, torch.full((4,), AGE_CAP))
    assert torch.equal(h0, h1) and torch.equal(m0, m1)  # only the router sees the age
    assert (fresh != stale).all()
    go, msg_up, age_up = torch.randn(1, 12), torch.randn(1, 4, 32).tanh(), torch.full((1, 4), 3.0)
    age_down = torch.zeros(1, 4)
    with torch.no_grad():
        hg0, md0, before = pol.coordinator.coordinate(go, msg_up, age_up, age_down)
        age_down[0, 2] = 9.0
        hg1, md1, after = pol.coordinator.coordinate(go, msg_up, age_up, age_down)
    assert torch.equal(hg0, hg1) and torch.equal(md0, md1)
    assert after[0, 2] != before[0, 2] and torch.equal(after[0, [0, 1, 3]], before[0, [0, 1, 3]])


def test_artifacts_take_the_age_arguments_only_when_their_routers_see_the_age(tmp_path):
    _, child, _ = _parent_and_child()
    for name, pol in (("plain", Policy("modular", 0.2)), ("age", child)):
        export_policy(pol, tmp_path / name, dict(method="flycns", gates=dict(mode="stochastic")))
    plain, age = (torch.jit.load(str(tmp_path / n / "limb.pt")) for n in ("plain", "age"))
    assert not plain.router_sees_age and age.router_sees_age
    plain.ascend(torch.zeros(1, 9), torch.tensor([0]))
    with pytest.raises(RuntimeError):
        age.ascend(torch.zeros(1, 9), torch.tensor([0]))  # the age is part of its contract
    assert read_manifest(tmp_path / "plain")["dims"]["router_sees_age"] is False
    assert read_manifest(tmp_path / "age")["dims"]["router_sees_age"] is True


def test_the_agents_sender_ages_equal_the_training_bus_ages_along_an_episode(tmp_path):
    torch.manual_seed(4)
    pol = Policy("modular", 0.2, AGE)
    pol.state_norm.update(torch.randn(300, 48))
    pol.sync_normalizers()
    with torch.no_grad():  # near 25 %, so that silences run long and the ages matter
        pol.limb.router_up[-1].bias.fill_(-1.0)
        pol.coordinator.router_down[-1].bias.fill_(-1.0)
        pol.limb.router_up[0].weight[:, -1].mul_(20.0)
        pol.coordinator.router_down[0].weight[:, -1].mul_(20.0)
    gates = dict(mode="stochastic", p_min=0.0, seed=7)
    export_policy(pol, tmp_path, dict(method="flycns", gates=gates))
    ctrl = load_controller(tmp_path)
    n, ids = 3, np.array([20, 21, 22])
    ctrl.reset(ids)
    bus = BusState.initial(n)
    spec = GateSpec(GateMode.STOCHASTIC, 0.0, 7)
    ages_seen = set()
    for t in range(40):
        for r, (limbs, coordinator) in enumerate(ctrl.resets):  # the senders' records entering step t
            np.testing.assert_array_equal([limb.up_age[0] for limb in limbs], bus.up_age[r].numpy())
            np.testing.assert_array_equal(coordinator.down_age[0], bus.down_age[r].numpy())
        ages_seen.update(bus.up_age.flatten().tolist())
        a_eval, info, out = both_step(ctrl, pol, bus, spec, ids, t, torch.randn(n, 48))
        bus = out.state
        assert_same_step(a_eval, info, out)
    assert len(ages_seen) > 3  # the gates left the channels silent for various lengths


def test_a_warm_start_without_the_age_input_widens_the_routers_and_keeps_what_the_parent_computes(tmp_path):
    def trainer(out, router_age, init=None):
        cfg = default_config("flycns", 0.25, out_dir=str(tmp_path / out), total_steps=8 * 6 * 4, seed=3,
                             precision="fp32", compile_update=False, init_checkpoint=init,
                             router_sees_age=router_age)
        cfg.ppo.num_envs, cfg.ppo.unroll, cfg.ppo.epochs, cfg.ppo.minibatches = 8, 6, 2, 2
        lines = []
        return Trainer(cfg, env_factory=lambda: FakeEnv(8, seed=3), log=lines.append), lines

    parent, _ = trainer("parent", False)
    parent.iterate()
    parent.save()
    child, lines = trainer("child", True, str(tmp_path / "parent" / "checkpoint.pt"))
    assert sum("zero age column" in line for line in lines) == 2, lines
    gen = torch.Generator().manual_seed(1)
    lo, go, bus = torch.randn(16, 4, 9, generator=gen), torch.randn(16, 12, generator=gen), _random_bus(16, gen)
    g = StoredGates(torch.ones(16, 4))
    with torch.no_grad():
        a = bus_step(parent.policy.limb, parent.policy.coordinator, lo, go, bus, g, g)
        b = bus_step(child.policy.limb, child.policy.coordinator, lo, go, bus, g, g)
    assert torch.equal(a.logit_up, b.logit_up) and torch.equal(a.logit_down, b.logit_down)
    rows = [child.iterate() for _ in range(2)]
    assert all(np.isfinite(r["pg"]) and np.isfinite(r["v"]) for r in rows)
    child.save()
    # the checkpoint records the option, and export rebuilds the age-router policy from it
    assert load_checkpoint(tmp_path / "child" / "checkpoint.pt")["config"]["router_sees_age"] is True
    policy, _ = policy_from_checkpoint(tmp_path / "child" / "checkpoint.pt")
    assert policy.dims.router_sees_age and policy.limb.router_sees_age


def test_gated_dagger_trains_the_routers_age_columns():
    torch.manual_seed(0)
    env = FakeEnv(num_envs=16)
    policy = Policy("modular", 0.1, AGE)
    before = [m[0].weight[:, -1].detach().clone() for m in (policy.limb.router_up, policy.coordinator.router_down)]
    teacher = lambda s: torch.tanh(s @ torch.from_numpy(env.w).float())
    cfg = GatedDaggerConfig(iterations=2, steps_per_iter=8, sequences_per_batch=8, max_sequences_per_iter=32, lr=1e-3)
    info = run_gated_dagger(policy, env, teacher, cfg, CommConfig("flycns", budget=0.25), torch.Generator().manual_seed(0),
                            log=lambda s: None)
    assert np.isfinite(info["final_mse"])
    after = [m[0].weight[:, -1] for m in (policy.limb.router_up, policy.coordinator.router_down)]
    assert all(not torch.equal(b, a) for b, a in zip(before, after))
