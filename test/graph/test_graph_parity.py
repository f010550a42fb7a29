"""The distributed graph computes the in-process evaluator's system, step for step.

Lockstep, same policy, seed, reset and commands: the same gate decisions at every step and
actions within 1e-5 over 1000 steps, for FULL, the default policy (policies/DEFAULT, a gated FlyCNS) and Central. The gated
run is recorded, and the audit of its bag must equal the bus statistics and the evaluator's bits.
A policy whose routers see their channels' ages (built here from FULL) runs on the nodes' own
records of those ages, and a policy with the diffused gate (likewise) on the nodes' own credits.
"""
import numpy as np
import pytest
import torch

from conftest import POLICIES, policy_dir
from flycns_bridge.audit import audit
from flycns_bringup.launcher import GraphConfig, run
from flycns_bringup.parity import compare, matches
from flycns_bridge.policy import load_policy
from flycns_learning.checkpoint import load_checkpoint
from flycns_learning.export import export_policy
from flycns_learning.model import ModularDims, Policy, widen_router_inputs
from flycns_sim.evaluation import evaluate
from flycns_sim.policy_controller import PolicyController

STEPS = 1000
DEFAULT = (POLICIES / "DEFAULT").read_text().strip()  # the main job's policy, whichever was chosen


@pytest.mark.parametrize("name, mode, record", [
    ("full", "scripted", False),
    (DEFAULT, "official", True),
    ("central", "official", False),
])
def test_graph_reproduces_the_in_process_evaluator(tmp_path, name, mode, record):
    bag = tmp_path / "bag" if record else None
    result = compare(policy_dir(name), tmp_path / "run", mode, STEPS, record=bag)
    assert result["steps"] == STEPS
    assert result["max_action_diff"] <= 1e-5
    assert result["S_graph"] == pytest.approx(result["S_evaluator"], abs=1e-6)
    assert result["gates_equal"] is (None if name == "central" else True)
    assert result["bits_graph"] == result["bits_evaluator"]
    assert matches(result)
    if record:
        stats = np.load(tmp_path / "run" / "bus_stats.npz")
        report = audit(bag)
        assert report["matches_bus_stats"], {k: report[k] for k in ("forged_stats", "stats_messages", "mismatches")}
        assert report["truncated"] is None
        assert report["steps"] == STEPS
        assert report["bits_per_step"] == pytest.approx(stats["bits"].sum() / STEPS)
        assert report["bits_up_per_step"] == pytest.approx(result["bits_up_per_step_evaluator"])
        assert report["bits_down_per_step"] == pytest.approx(result["bits_down_per_step_evaluator"])


def test_every_node_starts_each_episode_afresh(tmp_path):
    """Two episodes back to back, gated: each reproduces its own in-process reset."""
    policy, steps = policy_dir("flycns_b025"), 300
    ref = evaluate(PolicyController(load_policy(policy)), "official", num_resets=2, steps=steps, noise=True, seed=0)
    summary = run(GraphConfig(policy=policy, out=tmp_path / "run", commands="official", steps=steps, episodes="0-1",
                              timeout=300))
    trace = np.load(tmp_path / "run" / "sim_trace.npz")
    stats = np.load(tmp_path / "run" / "bus_stats.npz")
    assert summary["episodes"] == [0, 1] and summary["steps"] == 2 * steps
    for episode in (0, 1):
        np.testing.assert_allclose(trace[f"episode_{episode}/action"], ref.trajectory["action"][episode],
                                   atol=1e-5, rtol=0)
        mine = stats["episode"] == episode
        np.testing.assert_array_equal(stats["sent_mask"][mine, 0], ref.trajectory["info_mask_up"][episode])
        np.testing.assert_array_equal(stats["sent_mask"][mine, 1], ref.trajectory["info_mask_down"][episode])


def _age_router_policy(folder):
    """FULL warm-started into routers that see their channel's age (the zero age column), then
    biased to about a quarter of the packets with non-zero age columns, so the ages move the gates."""
    policy = Policy("modular", 0.1, ModularDims(router_sees_age=True))
    state, _ = widen_router_inputs(load_checkpoint(policy_dir("full") / "checkpoint.pt")["policy"], policy)
    policy.load_state_dict(state)
    gen = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for router in (policy.limb.router_up, policy.coordinator.router_down):
            router[-1].bias.fill_(-1.1)
            router[0].weight[:, -1] = 3.0 * torch.randn(router[0].weight.shape[0], generator=gen)
    export_policy(policy, folder, dict(method="flycns", budget=0.25, gates=dict(mode="stochastic", p_min=0.0, seed=0)))
    return folder


def test_graph_reproduces_the_evaluator_with_routers_that_see_their_channels_age(tmp_path):
    policy = _age_router_policy(tmp_path / "policy")
    assert load_policy(policy).manifest["dims"]["router_sees_age"] is True
    result = compare(policy, tmp_path / "run", "official", 300)
    assert result["steps"] == 300
    assert result["gates_equal"] is True and result["bits_graph"] == result["bits_evaluator"]
    assert 0 < result["bits_graph"] < 300 * 8224  # gated: some packets sent, not all
    assert matches(result)


def _diffused_policy(folder):
    """FULL with its routers biased to about a quarter of the packets (their weights still vary p)
    and the diffused gate: each node's sends follow its own credits."""
    policy = Policy("modular", 0.1)
    policy.load_state_dict(load_checkpoint(policy_dir("full") / "checkpoint.pt")["policy"])
    with torch.no_grad():
        for router in (policy.limb.router_up, policy.coordinator.router_down):
            router[-1].bias.fill_(-1.1)
    export_policy(policy, folder, dict(method="flycns", budget=0.25, gates=dict(mode="diffused", p_min=0.0, seed=0)))
    return folder


def test_graph_reproduces_the_evaluator_with_the_diffused_gate(tmp_path):
    policy = _diffused_policy(tmp_path / "policy")
    assert load_policy(policy).gate_up.keeps_credit
    result = compare(policy, tmp_path / "run", "official", 300)
    assert result["steps"] == 300
    assert result["gates_equal"] is True and result["bits_graph"] == result["bits_evaluator"]
    assert 0 < result["bits_graph"] < 300 * 8224  # gated: some packets sent, not all
    assert matches(result)
