"""Drawn-ahead gate uniforms (gating.EpisodeDraws, held by the senders in flycns_bridge.agents) give
exactly the decisions of drawing them per step: the evaluator's stored scores depend on it."""
import numpy as np
import pytest

from flycns_bridge import gating
from flycns_bridge.agents import _episode_draws
from flycns_bridge.bus_spec import Direction
from flycns_bridge.gating import EpisodeDraws, GateMode, GateSpec


@pytest.mark.parametrize("limbs", [np.array([2]), np.arange(4)])
@pytest.mark.parametrize("direction", [Direction.ASCENDING, Direction.DESCENDING])
def test_drawn_ahead_uniforms_are_bitwise_the_per_step_draws(limbs, direction):
    draws = EpisodeDraws(7, 123456789, limbs, direction, block=64)
    for step in [*range(200), 5, 1000, 999, 2**40]:  # across blocks, backwards and far ahead
        expected = gating.counter_rng.uniform(gating.GATE_STREAM, 7, np.array([[123456789]]), np.array([[step]]),
                                              limbs.reshape(1, -1), int(direction))
        assert draws.at(step).tobytes() == expected.tobytes()


@pytest.mark.parametrize("mode", [GateMode.STOCHASTIC, GateMode.DIFFUSED])
def test_decisions_with_draws_equal_decisions_without(mode):
    rng = np.random.default_rng(0)
    spec = GateSpec(mode, p_min=0.1, seed=3)
    limbs = np.arange(4)
    draws = spec.episode_draws(11, limbs, Direction.DESCENDING)
    credit = gating.initial_credit(limbs, Direction.DESCENDING) if spec.keeps_credit else None
    for step in range(300):
        logit = rng.normal(size=4)
        g0, p0 = spec.decide(logit, 11, step, limbs, Direction.DESCENDING, credit)
        g1, p1 = spec.decide(logit, 11, step, limbs, Direction.DESCENDING, credit, draws=draws)
        np.testing.assert_array_equal(g0, g1)
        assert p0.tobytes() == p1.tobytes()
        if credit is not None:
            credit = gating.update_credit(credit, p0, g0)


def test_draws_of_other_coordinates_are_refused():
    spec = GateSpec(GateMode.STOCHASTIC, seed=3)
    logit = np.zeros(1)
    for wrong in (EpisodeDraws(3, 12, [1], 0), EpisodeDraws(4, 11, [1], 0), EpisodeDraws(3, 11, [2], 0),
                  EpisodeDraws(3, 11, [1], 1)):
        with pytest.raises(ValueError, match="draws"):
            spec.decide(logit, 11, 5, np.array([1]), Direction.ASCENDING, draws=wrong)


def test_gates_without_randomness_make_no_draws_and_a_sender_renews_stale_ones():
    for mode in (GateMode.FULL, GateMode.PERIODIC, GateMode.DETERMINISTIC, GateMode.DIFFUSED_DETERMINISTIC):
        assert GateSpec(mode).episode_draws(0, [0], Direction.ASCENDING) is None
    spec = GateSpec(GateMode.STOCHASTIC, seed=1)
    first = _episode_draws(None, spec, 4, np.array([0]), Direction.ASCENDING)
    assert _episode_draws(first, spec, 4, np.array([0]), Direction.ASCENDING) is first
    assert _episode_draws(first, spec, 5, np.array([0]), Direction.ASCENDING).episode == 5  # a new episode
    assert _episode_draws(first, GateSpec(GateMode.STOCHASTIC, seed=2), 4, np.array([0]),
                          Direction.ASCENDING).seed == 2  # a new gate
    assert _episode_draws(first, GateSpec(GateMode.PERIODIC), 4, np.array([0]), Direction.ASCENDING) is None
