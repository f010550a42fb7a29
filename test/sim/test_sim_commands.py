import numpy as np

from flycns_sim import commands
from flycns_sim.config import Go1EnvConfig

CFG = Go1EnvConfig()
A = np.array(CFG.command_a)
B = np.array(CFG.command_b)


def test_initial_commands_are_uniform_within_the_amplitudes():
    cmd = commands.initial_command(np.random.default_rng(0).random((200_000, 3)), CFG)
    assert np.all(np.abs(cmd) <= A)
    np.testing.assert_allclose(cmd.mean(0), 0.0, atol=0.01)
    np.testing.assert_allclose(cmd.std(0), A / np.sqrt(3), rtol=0.01)


def test_resample_keeps_half_and_zeroes_the_rest_per_b():
    n = 200_000
    current = np.full((n, 3), 7.0)  # outside the range, so a kept value is recognisable
    new = commands.resample_command(current, np.random.default_rng(1).random((n, 9)), CFG)
    kept = new == 7.0
    np.testing.assert_allclose(kept.mean(0), CFG.command_keep_prob, atol=0.01)
    changed = ~kept
    nonzero_given_changed = (new != 0.0)[changed.all(1)].mean(0)
    np.testing.assert_allclose(nonzero_given_changed, B, atol=0.01)


def test_resample_interval_is_exponential_with_mean_five_seconds():
    steps = commands.steps_until_resample(np.random.default_rng(2).random(200_000), CFG)
    assert abs(steps.mean() * CFG.ctrl_dt - CFG.command_resample_mean_s) < 0.05
    assert abs(np.median(steps) * CFG.ctrl_dt - np.log(2) * 5.0) < 0.05


def test_scripted_schedule_switches_every_250_steps():
    seq = [tuple(commands.scripted_command(t, 0.02)) for t in (0, 249, 250, 499, 500, 750, 999)]
    assert seq == [(0.8, 0, 0), (0.8, 0, 0), (0, 0.4, 0), (0, 0.4, 0), (0, 0, 0.8), (0.6, 0, -0.6), (0.6, 0, -0.6)]
