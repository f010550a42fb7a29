"""The diffused (error-diffusion) gate of flycns_bridge.gating and the senders' credits it needs
(flycns_bridge.agents), and the existing gates left exactly as they were."""
import hashlib
import os
import pathlib

import numpy as np
import pytest
import torch

from flycns_bridge import gating
from flycns_bridge.bus_spec import Direction
from flycns_bridge.gating import GateMode, GateSpec
from flycns_bridge.policy import load_policy
from flycns_learning.export import export_policy
from flycns_learning.model import Policy


POLICIES = pathlib.Path(os.environ.get("FLYCNS_TEST_POLICIES", pathlib.Path(__file__).resolve().parents[2] / "policies"))


def _logit(p: float) -> float:
    return float(np.log(p / (1.0 - p)))


def _run_channel(mode: GateMode, p: np.ndarray, direction: int, limb: int, episode: int = 0):
    """A channel's sends over len(p) steps with the credit carried as a sender does."""
    spec = GateSpec(mode, seed=5)
    credit = gating.initial_credit(np.array([limb]), direction)
    sent, credits = [], [credit]
    for t, pt in enumerate(p):
        g, p_eff = spec.decide(np.array([_logit(pt)]), episode, t, np.array([limb]), Direction(direction), credit)
        credit = gating.update_credit(credit, p_eff, g)
        sent.append(bool(g[0]))
        credits.append(credit)
    return np.array(sent), np.concatenate(credits)


@pytest.mark.parametrize("rate", [0.0993, 0.3804, 0.25])
def test_the_threshold_form_at_a_constant_rate_is_the_periodic_schedule_but_for_step_0(rate):
    steps = np.arange(1000)
    for direction in (0, 1):
        for limb in range(4):
            p = gating.gate_probability(_logit(rate))
            sent, _ = _run_channel(GateMode.DIFFUSED_DETERMINISTIC, np.full(1000, float(p)), direction, limb)
            schedule = gating.periodic_send(steps, limb, direction, float(p))
            np.testing.assert_array_equal(sent[1:], schedule[1:])
            phi = gating.periodic_phase(limb, direction)
            assert sent[0] == (phi + p >= 1.0)  # step 0 follows the rule: not forced, unlike PERIODIC


def test_diffused_sends_track_the_running_sum_of_p_within_one_packet():
    p = np.random.default_rng(0).beta(0.5, 2.0, size=3000)  # router-like: mostly small, sometimes high
    for mode in (GateMode.DIFFUSED, GateMode.DIFFUSED_DETERMINISTIC):
        sent, credits = _run_channel(mode, p, 0, 2)
        assert credits.min() > -1.0 and credits.max() < 1.0
        running = np.cumsum(p) - np.cumsum(sent)
        assert np.abs(running).max() < 2.0  # credit - c0: within a packet of the sum of p
        np.testing.assert_allclose(credits[1:], credits[0] + running, atol=1e-9)
    coin, _ = _run_channel(GateMode.STOCHASTIC, p, 0, 2)
    assert np.abs(np.cumsum(p) - np.cumsum(coin)).max() > 5.0  # a coin drifts far further


def test_the_diffused_gate_draws_the_stochastic_gates_uniforms():
    # at credit 0 the send probability is p itself: the same draws give the same sends
    logit = np.random.default_rng(1).normal(size=(50, 4))
    ids, steps = np.arange(50), np.arange(50) % 7
    for d in (0, 1):
        coin, p = gating.gate_decision("stochastic", logit, seed=3, episode_ids=ids, steps=steps, direction=d)
        diffused, p_d = gating.gate_decision("diffused", logit, seed=3, episode_ids=ids, steps=steps, direction=d,
                                             credit=np.zeros((50, 4)))
        np.testing.assert_array_equal(coin, diffused)
        np.testing.assert_array_equal(p, p_d)
        u = gating.gate_uniforms(3, ids, steps, d)
        credit = np.full((50, 4), 0.3)
        g, _ = gating.gate_decision("diffused", logit, seed=3, episode_ids=ids, steps=steps, direction=d, credit=credit)
        np.testing.assert_array_equal(g, u < np.clip(credit + p, 0, 1))


def test_a_diffused_gate_without_a_credit_is_refused():
    with pytest.raises(ValueError, match="credit"):
        gating.gate_decision("diffused", np.zeros((1, 4)), episode_ids=[0], steps=[0])


def test_deterministic_evaluation_of_a_diffused_policy_is_its_threshold_form():
    assert gating.deterministic_form("diffused") is GateMode.DIFFUSED_DETERMINISTIC
    assert gating.deterministic_form("stochastic") is GateMode.DETERMINISTIC
    assert GateSpec(GateMode.DIFFUSED).keeps_credit and not GateSpec(GateMode.STOCHASTIC).keeps_credit


# sha256 of the send decisions of full, stochastic, deterministic and periodic on a fixed batch, and
# of the shipped policies' send masks (1 validation reset, 100 steps), from the code before the
# diffused gate was added: these modes must decide exactly as they did.
GATES_DIGEST = "8b0a3f3ce6731f5c7ceb4c4cdf981fcfe55a016b461c5635561e6c9e229494dc"
SHIPPED_MASKS_DIGEST = {
    "periodic_b025": "4f1647f61a9088a01049cef4898a348f4b884bbb1665016441cc58c8cf2e465f",
    "flycns_b025": "1d322eba8d26346a6423b1fdd67457a9c62f1bb13b35dc68acf9ef5c0e8f3b05",
}


def test_the_existing_gate_modes_decide_as_before():
    rng = np.random.default_rng(0)
    ep, st = np.repeat(np.arange(64), 100), np.tile(np.arange(100), 64)
    logit = rng.normal(0.0, 2.0, size=(ep.size, 4))
    h = hashlib.sha256()
    for mode in ("full", "stochastic", "deterministic", "periodic"):
        for d in (0, 1):
            g, _ = gating.gate_decision(mode, logit, p_min=0.1, seed=3, episode_ids=ep, steps=st, direction=d, rate=0.3)
            h.update(np.packbits(g).tobytes())
    assert h.hexdigest() == GATES_DIGEST


@pytest.mark.parametrize("name", sorted(SHIPPED_MASKS_DIGEST))
def test_the_shipped_gated_policies_send_as_before(name):
    from flycns_sim.evaluation import evaluate
    from flycns_sim.policy_controller import PolicyController

    res = evaluate(PolicyController(load_policy(POLICIES / name)), "official", num_resets=1, steps=100,
                   noise=True, seed=100)
    h = hashlib.sha256()
    for key in ("info_mask_up", "info_mask_down"):
        h.update(np.asarray(res.trajectory[key]).astype(np.int64).tobytes())
    assert h.hexdigest() == SHIPPED_MASKS_DIGEST[name]


@pytest.fixture(scope="module")
def diffused_policy(tmp_path_factory):
    torch.manual_seed(2)
    pol = Policy("modular", 0.3)
    with torch.no_grad():  # p about 0.4: credits move and sends vary
        pol.limb.router_up[-1].bias.fill_(-0.4)
        pol.coordinator.router_down[-1].bias.fill_(-0.4)
    folder = tmp_path_factory.mktemp("policy") / "diffused"
    export_policy(pol, folder, dict(method="flycns", gates=dict(mode="diffused", p_min=0.0, seed=0)))
    return load_policy(folder)


def test_each_sender_keeps_its_channels_credits_from_the_phase_and_resets_them(diffused_policy):
    limb, coord = diffused_policy.limb_agent(3), diffused_policy.coordinator_agent()
    np.testing.assert_array_equal(limb.up_credit, gating.initial_credit(np.array([3]), 0))
    np.testing.assert_array_equal(coord.down_credit, gating.initial_credit(np.arange(4), 1))
    obs = np.random.default_rng(0).normal(size=(5, 9)).astype(np.float32)
    for t in range(5):
        before = limb.up_credit.copy()
        _, send, p = limb.ascend(obs[t], t)
        np.testing.assert_allclose(limb.up_credit, before + p - send, rtol=0, atol=1e-12)
        limb.receive_descending(None)
        limb.act()
        before = coord.down_credit.copy()
        coord.receive_ascending({})
        _, g, p4 = coord.coordinate(np.zeros(12, np.float32), t)
        np.testing.assert_allclose(coord.down_credit, before + p4 - g, rtol=0, atol=1e-12)
    limb.reset(1)
    coord.reset(1)
    np.testing.assert_array_equal(limb.up_credit, gating.initial_credit(np.array([3]), 0))
    np.testing.assert_array_equal(coord.down_credit, gating.initial_credit(np.arange(4), 1))
    assert diffused_policy.limb_agent(0, limb.module).up_credit is not None
    stochastic = GateSpec(GateMode.STOCHASTIC)
    assert type(limb)(limb.module, 0, stochastic).up_credit is None  # other modes keep none


def test_a_withheld_packet_stays_owed_in_the_credit(diffused_policy):
    limb = diffused_policy.limb_agent(0)
    obs = np.zeros(9, np.float32)
    for t in range(40):
        before = limb.up_credit.copy()
        _, send, p = limb.ascend(obs, t)
        if send:
            limb.withhold()  # the hard budget cap refused it
            np.testing.assert_allclose(limb.up_credit, before + p, rtol=0, atol=1e-12)
            break
        limb.receive_descending(None)
        limb.act()
    else:
        pytest.fail("the limb never chose to send")
    coord = diffused_policy.coordinator_agent()
    before = coord.down_credit.copy()
    _, g, p4 = coord.coordinate(np.zeros(12, np.float32), 0)
    assert g.any()  # the larger phases with p about 0.4 reach 1 at step 0
    refused = int(np.flatnonzero(g)[0])
    coord.withhold(refused)
    g = g.copy()
    g[refused] = False
    np.testing.assert_allclose(coord.down_credit, before + p4 - g, rtol=0, atol=1e-12)
