"""Gates, caches, cost and the causal bus step."""
import numpy as np
import pytest
import torch

from flycns_bridge import gating
from flycns_bridge.message_cache import AGE_CAP, encode_age, initial_cache, update_cache
from flycns_learning.bus import BusState, bus_step
from flycns_learning.model import CoordinatorModule, LimbModule


def test_effective_probability_mixes_the_floor():
    l = np.array([[-2.0, 0.0, 3.0, 10.0]])
    p = gating.gate_probability(l, 0.3)
    np.testing.assert_allclose(p, 0.3 + 0.7 / (1 + np.exp(-l)))
    pt = gating.gate_probability(torch.tensor(l), 0.3)
    np.testing.assert_allclose(pt.numpy(), p)


def test_stochastic_gates_do_not_depend_on_batch_layout():
    logits = np.linspace(-2, 2, 8).reshape(2, 4)
    g, _ = gating.gate_decision("stochastic", logits, seed=5, episode_ids=[3, 9], steps=[10, 11], direction=1)
    g_rev, _ = gating.gate_decision("stochastic", logits[::-1], seed=5, episode_ids=[9, 3], steps=[11, 10], direction=1)
    np.testing.assert_array_equal(g, g_rev[::-1])
    # a single limb node computing its own column gets the same decision
    g1, _ = gating.gate_decision("stochastic", logits[1:, 2:3], seed=5, episode_ids=[9], steps=[11], direction=1, limbs=[2])
    assert g1[0, 0] == g[1, 2]


def test_stochastic_gates_send_at_the_probability():
    n = 20000
    logits = np.full((n, 4), 0.4)
    g, p = gating.gate_decision("stochastic", logits, seed=1, episode_ids=np.arange(n), steps=np.zeros(n), direction=0)
    assert abs(g.mean() - p.mean()) < 0.01


def test_deterministic_and_full_modes():
    logits = np.array([[-0.1, 0.1, -5.0, 5.0]])
    g, _ = gating.gate_decision("deterministic", logits)
    np.testing.assert_array_equal(g, [[False, True, False, True]])
    g, _ = gating.gate_decision("full", logits)
    assert g.all()


@pytest.mark.parametrize("rate", [0.25, 0.37, 0.5, 0.8])
def test_periodic_schedule_has_its_rate_and_staggers_limbs(rate):
    steps = np.arange(1000)[:, None]
    g = gating.periodic_send(steps, np.arange(4)[None, :], 0, rate)
    assert np.all(np.abs(g.sum(0) - 1000 * rate) <= 2)
    if rate <= 0.5:
        assert not np.all(g[1:] == g[1:, :1])  # limbs do not all send in the same steps


def test_cost_is_1028_bits_per_packet():
    assert gating.bits(np.array([[1, 0, 1, 1]])).tolist() == [3084]


def test_cache_keeps_old_message_and_counts_age():
    cache, age = initial_cache(1, 2, 3)
    assert (cache == 0).all() and (age == AGE_CAP).all()
    m1 = np.ones((1, 2, 3), np.float32)
    cache, age = update_cache(cache, age, m1, np.array([[1, 0]]))
    np.testing.assert_array_equal(cache[0, 0], 1.0)
    np.testing.assert_array_equal(cache[0, 1], 0.0)
    assert age.tolist() == [[0.0, AGE_CAP]]
    cache, age = update_cache(cache, age, 2 * m1, np.array([[0, 1]]))
    np.testing.assert_array_equal(cache[0, 0], 1.0)
    np.testing.assert_array_equal(cache[0, 1], 2.0)
    assert age.tolist() == [[1.0, 0.0]]
    assert encode_age(np.array([0.0, 8.0, 100.0])).tolist() == [0.0, 0.5, 1.0]
    # torch version agrees
    ct, at = update_cache(torch.zeros(1, 2, 3), torch.tensor([[3.0, 4.0]]), torch.ones(1, 2, 3), torch.tensor([[1.0, 0.0]]))
    assert at.tolist() == [[0.0, 5.0]] and ct[0, 0].tolist() == [1, 1, 1] and ct[0, 1].tolist() == [0, 0, 0]


def test_descending_routers_see_the_updated_ascending_cache():
    torch.manual_seed(0)
    limb, coord = LimbModule(), CoordinatorModule()
    b = 3
    lo, go = torch.randn(b, 4, 9), torch.randn(b, 12)
    state = BusState.initial(b)
    seen = {}
    orig = coord.coordinate

    def spy(g, m, a):
        seen["msg"], seen["age"] = m.clone(), a.clone()
        return orig(g, m, a)

    coord.coordinate = spy
    ones = lambda l, credit: (torch.ones_like(l), None)
    zeros = lambda l, credit: (torch.zeros_like(l), None)
    out = bus_step(limb, coord, lo, go, state, ones, zeros)
    _, m_up, _ = limb.ascend(lo.reshape(b * 4, 9), torch.arange(4).repeat(b))
    torch.testing.assert_close(seen["msg"], m_up.reshape(b, 4, 32))
    assert (seen["age"] == 0).all()
    assert (out.state.down_age == AGE_CAP).all() and (out.state.down_msg == 0).all()


def test_after_reset_empties_only_the_done_rows_and_leaves_its_input_intact():
    s = BusState(torch.ones(3, 4, 32), torch.full((3, 4), 2.0), -torch.ones(3, 4, 32), torch.zeros(3, 4))
    r = s.after_reset(torch.tensor([False, True, False]))
    assert (r.up_msg[1] == 0).all() and (r.down_msg[1] == 0).all() and not torch.signbit(r.down_msg[1]).any()
    assert (r.up_age[1] == AGE_CAP).all() and (r.down_age[1] == AGE_CAP).all()
    assert torch.equal(r.up_msg[[0, 2]], s.up_msg[[0, 2]]) and torch.equal(r.down_age[[0, 2]], s.down_age[[0, 2]])
    assert (s.up_msg == 1).all() and (s.down_age == 0).all()  # the input is unchanged
