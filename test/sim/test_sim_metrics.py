import math

import numpy as np

from flycns_sim import metrics
from flycns_sim.evaluation import EvalResult, aggregate

T = 1000


def _tracker(speed_scale: float = 1.0):
    v_cmd = np.tile([0.6, 0.0], (2, T, 1))
    w_cmd = np.full((2, T), 0.5)
    return v_cmd * speed_scale, v_cmd, w_cmd.copy(), w_cmd, np.zeros((2, T), dtype=bool)


def test_perfect_tracker_scores_one():
    v, v_cmd, w, w_cmd, failed = _tracker()
    np.testing.assert_allclose(metrics.tracking_score(v, v_cmd, w, w_cmd, failed), 1.0)
    np.testing.assert_allclose(metrics.speed_ratio(v, v_cmd, failed), 1.0)
    np.testing.assert_allclose(metrics.near_static_pct(v, v_cmd, failed), 0.0)
    np.testing.assert_allclose(metrics.planar_rmse(v, v_cmd, failed), 0.0)
    assert metrics.completed(failed).all()


def test_fall_at_step_500_halves_the_score():
    v, v_cmd, w, w_cmd, failed = _tracker()
    failed[0, 500] = True
    s = metrics.tracking_score(v, v_cmd, w, w_cmd, failed)
    np.testing.assert_allclose(s, [0.5, 1.0])
    assert metrics.completed(failed).tolist() == [False, True]


def test_known_errors_give_known_score_and_rmse():
    v, v_cmd, w, w_cmd, failed = _tracker()
    v = v + np.array([0.3, 0.4])  # |dv| = 0.5 = sigma_v
    w = w + 0.25
    expected = math.exp(-1.0 - 0.25)
    np.testing.assert_allclose(metrics.tracking_score(v, v_cmd, w, w_cmd, failed), expected)
    np.testing.assert_allclose(metrics.planar_rmse(v, v_cmd, failed), 0.5)
    np.testing.assert_allclose(metrics.yaw_rate_rmse(w, w_cmd, failed), 0.25)


def test_speed_ratio_and_near_static_ignore_slow_commands_and_dead_steps():
    v, v_cmd, w, w_cmd, failed = _tracker(speed_scale=0.5)
    v[:, :100] = 0.0  # standing still for 10 % of the steps
    v_cmd[:, 900:] = [0.1, 0.0]  # slow commands: excluded
    failed[1, 450] = True  # reset 1 only counts steps 0..449
    ratio = metrics.speed_ratio(v, v_cmd, failed)
    np.testing.assert_allclose(ratio, [0.5 * 800 / 900, 0.5 * 350 / 450])
    np.testing.assert_allclose(metrics.near_static_pct(v, v_cmd, failed), [100 * 100 / 900, 100 * 100 / 450])


def test_pass_criterion_and_aggregate_over_seeds():
    assert metrics.passes(True, 0.85, 0.5)
    assert not metrics.passes(False, 0.95, 0.0)
    assert not metrics.passes(True, 0.79, 0.0)
    assert not metrics.passes(True, 0.9, 1.5)
    results = []
    for s in (0.9, 0.8):
        per_reset = {"S": np.array([s, s]), "R_v": np.array([0.9, 0.9]), "NS_pct": np.zeros(2),
                     "e_v": np.zeros(2), "e_w": np.zeros(2), "completed": np.array([True, s > 0.85])}
        results.append(EvalResult("official", 0, 0.02, per_reset, {}))
    agg = aggregate(results)
    assert math.isclose(agg["S"], 0.85) and math.isclose(agg["S_sd"], np.std([0.9, 0.8], ddof=1))
    assert agg["pass_count"] == 1 and agg["num_seeds"] == 2 and math.isclose(agg["completion"], 0.75)
