"""flycns_learning.gate_analysis: the pure statistics over recorded gate arrays, on small synthetic ones."""
import json

import numpy as np
import pytest

from flycns_bridge.bus_spec import NUM_LIMBS, Direction
from flycns_bridge.gating import GateMode, GateSpec, periodic_send
from flycns_bridge.message_cache import AGE_CAP
from flycns_learning import gate_analysis as ga
from flycns_sim.bag_episode import receiver_ages


def test_touchdowns_mark_each_stance_start_and_steps_since_counts_from_it():
    contact = np.array([1, 1, 0, 0, 1, 1, 1, 0, 1], dtype=bool)
    assert np.flatnonzero(ga.touchdowns(contact)).tolist() == [4, 8]  # step 0 is no touchdown: no swing before
    assert ga.steps_since(ga.touchdowns(contact)).tolist() == [-1, -1, -1, -1, 0, 1, 2, 3, 0]


def test_steps_since_touchdown_counts_per_foot_and_caps_a_standing_foot():
    contact = np.zeros((1, 60, NUM_LIMBS), dtype=bool)
    contact[0, 5:, 0] = True  # foot 0 lands at step 5 and stays
    contact[0, 10:20, 2] = True
    since = ga.steps_since_touchdown(contact)
    assert since[0, 5, 0] == 0 and since[0, 59, 0] == ga.SINCE_TOUCHDOWN_MAX
    assert since[0, 12, 2] == 2 and (since[0, :, 1] == -1).all()


def test_fall_windows_weigh_the_steps_before_each_fall_and_the_same_steps_of_resets_that_walked_on():
    failed = np.zeros((3, 50), dtype=bool)
    failed[0, 30:] = True
    failed[1, 12] = True
    falls = ga.fall_steps(failed)
    assert falls.tolist() == [30, 12, -1]
    pre, matched = ga.fall_windows(falls, 50, window=5)
    assert np.flatnonzero(pre[0]).tolist() == [25, 26, 27, 28, 29]
    assert np.flatnonzero(pre[1]).tolist() == [7, 8, 9, 10, 11]
    assert matched[:2].sum() == 0  # only the reset that never fell is the comparison
    assert np.flatnonzero(matched[2]).tolist() == [7, 8, 9, 10, 11, 25, 26, 27, 28, 29]
    assert pre.sum() == matched.sum()


def test_bernoulli_age_pmf_matches_independent_sends_through_the_cache_rule():
    rate = 0.13
    sent = np.random.default_rng(0).random((200_000, 1)) < rate
    ages = receiver_ages(sent)[1000:, 0]  # past the episode start's "never received"
    measured = ga.age_pmf(ages, np.ones(len(ages)))
    assert np.abs(measured - ga.bernoulli_age_pmf(rate)).max() < 0.005
    assert ga.bernoulli_age_pmf(rate).sum() == pytest.approx(1.0)


def test_schedule_age_pmf_at_a_quarter_rate_cycles_through_four_ages():
    pmf = ga.schedule_age_pmf(0.25, Direction.ASCENDING, 1, steps=1000)
    assert pmf[:4] == pytest.approx([0.25] * 4, abs=0.002)
    assert ga.pmf_mean(pmf) == pytest.approx(1.5, abs=0.01)


def test_router_share_is_zero_for_a_constant_p_and_one_for_p_of_zero_or_one():
    valid = np.ones((2, 100), dtype=bool)
    assert ga.router_share(np.full((2, 100), 0.3), valid) == pytest.approx(0.0, abs=1e-12)
    assert ga.router_share(np.tile([0.0, 1.0], (2, 50)), valid) == 1.0
    assert 0.0 < ga.router_share(np.tile([0.2, 0.6], (2, 50)), valid) < 1.0


def test_correlation_ratio_is_one_when_the_groups_fix_the_value_and_zero_when_they_do_not():
    groups = np.tile(np.arange(4), 25)
    valid = np.ones(100, dtype=bool)
    assert ga.correlation_ratio(groups * 0.1, groups, valid) == pytest.approx(1.0)
    each_group_half_ones = np.tile(np.repeat([0.0, 1.0], 4), 12)  # 96 values: groups 0..3 see 0 and 1 alike
    assert ga.correlation_ratio(each_group_half_ones, groups[:96], valid[:96]) == pytest.approx(0.0)
    means, counts = ga.group_means(groups * 0.1, groups, valid, 5)
    assert means[:4] == pytest.approx([0.0, 0.1, 0.2, 0.3]) and np.isnan(means[4]) and counts.tolist()[:4] == [25] * 4


def test_event_triggered_mean_aligns_values_on_events_and_skips_invalid_steps():
    values = np.tile(np.arange(20.0), (2, 1))
    events = np.zeros((2, 20), dtype=bool)
    events[0, 5] = events[1, 10] = True
    valid = np.ones((2, 20), dtype=bool)
    valid[1, 12] = False
    means, counts = ga.event_triggered_mean(values, events, np.array([-1, 0, 2]), valid)
    assert means.tolist() == [6.5, 7.5, 7.0] and counts.tolist() == [2, 2, 1]


def test_command_changes_mark_the_first_step_of_each_new_command():
    command = np.zeros((1, 6, 3))
    command[0, 3:, 0] = 0.8
    assert np.flatnonzero(ga.command_changes(command)[0]).tolist() == [3]


def test_relay_age_adds_the_coordinators_age_when_the_descending_packet_left():
    steps = 6
    age_up = np.tile(np.arange(steps, dtype=float)[None, :, None], (1, 1, NUM_LIMBS))  # age t at step t
    age_up[0, :, 3] = 1.0
    age_down = np.full((1, steps, NUM_LIMBS), AGE_CAP)
    age_down[0, 4, 0] = 2.0  # limb 0 heard the coordinator at step 2
    relay = ga.relay_age(age_up, age_down)
    assert relay[0, 4, 0].tolist() == [4.0, 4.0, 4.0, 3.0]  # 2 steps in flight + the cache's age at step 2
    assert np.isnan(relay[0, 4, 1]).all()  # limb 1 never heard: its send step is unknown


def test_recording_gate_decides_as_its_spec_and_keeps_logit_p_and_send():
    spec = GateSpec(GateMode.STOCHASTIC, seed=3)
    gate = ga.RecordingGate(spec)
    logit = np.array([-2.0, 0.0, 1.0, 3.0])
    for limb in range(NUM_LIMBS):  # as the limb agents ask: one limb at a time
        g, p = gate.decide(logit[limb:limb + 1], 7, 11, np.array([limb]), Direction.ASCENDING)
        want_g, want_p = spec.decide(logit[limb:limb + 1], 7, 11, np.array([limb]), Direction.ASCENDING)
        assert g.tolist() == want_g.tolist() and p.tolist() == want_p.tolist()
    kept = gate.decisions[(7, 11)]
    all_g, all_p = spec.decide(logit, 7, 11, np.arange(NUM_LIMBS), Direction.ASCENDING)
    assert kept[0].tolist() == logit.tolist() and kept[1].tolist() == all_p.tolist()
    assert kept[2].tolist() == all_g.astype(float).tolist()


def periodic_recording(steps: int = 240, rate: float = 0.25) -> ga.GateRecording:
    """Two resets of a PERIODIC-like bus: p = the schedule, a 17-step trot, a command change, one fall."""
    t = np.arange(steps)
    sent = np.stack([np.stack([periodic_send(t, i, d, rate) for i in range(NUM_LIMBS)], -1) for d in Direction], 1)
    age = np.stack([receiver_ages(sent[:, d]) for d in Direction], 1)
    contact = np.stack([((t + 4 * i) % 17) < 10 for i in range(NUM_LIMBS)], -1)
    command = np.zeros((2, steps, 3))
    command[:, steps // 2:, 0] = 0.8
    failed = np.zeros((2, steps), dtype=bool)
    failed[1, 200:] = True
    tile = lambda x: np.tile(x[None], (2,) + (1,) * x.ndim)  # noqa: E731
    return ga.GateRecording(policy="policies/periodic_like", gates="periodic", mode="official", seed=100,
                            logit=np.zeros((2, steps, 2, NUM_LIMBS)), p=tile(sent.astype(float)), sent=tile(sent),
                            age=tile(age), contact=tile(contact), command=command, failed=failed,
                            score=np.array([0.8, 0.6]))


def test_summary_of_a_fixed_schedule_matches_the_schedule_null_and_is_strict_json(tmp_path):
    stats = ga.summarize(periodic_recording())
    for d in ("ascending", "descending"):
        for channel in stats["channels"][d].values():
            assert channel["router_share"] == 1.0 and channel["send_rate"] == pytest.approx(0.25, abs=0.01)
            assert channel["age_mean"] == pytest.approx(channel["age_mean_if_schedule"], abs=0.05)
            assert channel["age_mean"] < channel["age_mean_if_coin"]
    assert stats["ages"]["falls"] == 1 and stats["ages"]["fall_steps"] == [200]
    assert stats["command_response"]["events"] == 2
    json.dumps(ga.plain(stats), allow_nan=False)
    for name, plot in ga.FIGURES.items():
        assert plot(stats, tmp_path / f"{name}.png").stat().st_size > 0


def test_a_coin_gate_decides_on_its_fixed_probability_and_still_keeps_the_routers_logit():
    spec = GateSpec(GateMode.STOCHASTIC, seed=3)
    rates = np.array([0.25, 0.25, 0.5, 0.1])
    gate = ga.RecordingGate(spec, fixed_logit=np.log(rates / (1 - rates)))
    router = np.array([-9.0, 0.0, 4.0, 9.0])
    g, p = gate.decide(router, 2, 5, np.arange(NUM_LIMBS), Direction.DESCENDING)
    want_g, want_p = spec.decide(np.log(rates / (1 - rates)), 2, 5, np.arange(NUM_LIMBS), Direction.DESCENDING)
    assert p == pytest.approx(rates) and g.tolist() == want_g.tolist() and p.tolist() == want_p.tolist()
    assert gate.decisions[(2, 5)][0].tolist() == router.tolist()
    g3, p3 = gate.decide(router[3:], 2, 6, np.array([3]), Direction.DESCENDING)  # one limb, as a limb agent asks
    assert p3 == pytest.approx([0.1])
