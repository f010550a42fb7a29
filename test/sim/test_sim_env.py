from dataclasses import replace

import numpy as np
import pytest

from flycns_sim.config import Go1EnvConfig
from flycns_sim.env import Go1JoystickEnv
from flycns_sim.observation import COMMAND, PRIVILEGED_DIM, STATE_DIM


def _actions(steps: int, n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-0.3, 0.3, (steps, n, 12))


def _rollout(env: Go1JoystickEnv, actions: np.ndarray) -> list[np.ndarray]:
    obs = env.reset()
    out = [obs["state"], obs["privileged"]]
    for a in actions:
        obs, reward, done, info = env.step(a)
        out += [obs["state"], obs["privileged"], reward, done, info["command"]]
    return out


def test_an_env_without_rewards_steps_the_same_robot_and_pays_nothing():
    actions = _actions(30, 2)
    with_rewards = _rollout(Go1JoystickEnv(2, seed=3), actions)
    without = _rollout(Go1JoystickEnv(2, replace(Go1EnvConfig(), rewards=False), seed=3), actions)
    rewards = [with_rewards[i] for i in range(4, len(with_rewards), 5)]
    assert any(np.any(r != 0) for r in rewards)
    for i, (x, y) in enumerate(zip(with_rewards, without)):
        if i >= 2 and (i - 2) % 5 == 2:  # the reward of a step
            assert np.all(y == 0)
        else:
            np.testing.assert_array_equal(x, y)


def test_model_uses_playground_joint_order_gains_and_home_pose():
    env = Go1JoystickEnv(1)
    m = env.model
    names = [m.actuator(i).name for i in range(m.nu)]
    assert names[:3] == ["FR_hip", "FR_thigh", "FR_calf"] and names[-1] == "RL_calf"
    np.testing.assert_allclose(m.keyframe("home").qpos[2:3], [0.278])
    np.testing.assert_allclose(m.keyframe("home").qpos[7:10], [0.1, 0.9, -1.8])
    assert m.opt.timestep == 0.004 and m.opt.iterations == 1 and m.opt.ls_iterations == 5
    assert m.opt.integrator == 0  # Euler
    np.testing.assert_allclose(m.actuator_gainprm[:, 0], 35.0)
    np.testing.assert_allclose(m.dof_damping[6:], 0.5)


def test_reset_and_step_shapes_and_dtypes():
    env = Go1JoystickEnv(3)
    obs = env.reset()
    assert obs["state"].shape == (3, STATE_DIM) and obs["state"].dtype == np.float32
    assert obs["privileged"].shape == (3, PRIVILEGED_DIM) and obs["privileged"].dtype == np.float32
    obs, reward, done, info = env.step(np.zeros((3, 12)))
    assert reward.shape == (3,) and reward.dtype == np.float32 and done.dtype == bool
    for key in ("terminated", "truncated", "unstable_reset"):
        assert info[key].shape == (3,) and info[key].dtype == bool
    assert info["final_privileged"].shape == (3, PRIVILEGED_DIM)
    for key in ("command", "base_linvel_local", "base_angvel_local"):
        assert info[key].shape == (3, 3)
    np.testing.assert_array_equal(info["episode_ids"], [0, 1, 2])
    np.testing.assert_array_equal(info["step_in_episode"], [1, 1, 1])


def test_same_seed_gives_identical_rollout_and_other_seed_differs():
    actions = _actions(30, 2)
    a = _rollout(Go1JoystickEnv(2, seed=5), actions)
    b = _rollout(Go1JoystickEnv(2, seed=5), actions)
    c = _rollout(Go1JoystickEnv(2, seed=6), actions)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[0], c[0])


def test_batched_env_matches_single_env_with_same_episode_id_bit_for_bit():
    n, k, steps = 6, 4, 60
    actions = _actions(steps, n)
    batched = _rollout(Go1JoystickEnv(n, seed=3, num_threads=2), actions)
    single = _rollout(Go1JoystickEnv(1, seed=3, episode_ids=np.array([k]), num_threads=1), actions[:, k : k + 1])
    for x, y in zip(batched, single):
        np.testing.assert_array_equal(x[k : k + 1], y)


def test_batched_step_matches_persistent_mjdata_with_its_solver_warm_start():
    """The rollout-based step equals plain mj_step on one MjData that keeps its warm start."""
    import mujoco

    env = Go1JoystickEnv(1, replace(Go1EnvConfig(), noise_level=0.0), seed=2, num_threads=1)
    env.reset()
    m, d = env.model, mujoco.MjData(env.model)
    d.qpos[:], d.qvel[:] = env.qpos[0], env.qvel[0]
    mujoco.mj_forward(m, d)
    worst = 0.0
    for a in _actions(100, 1, seed=4):
        env.step(a)
        d.ctrl[:] = env._home_joints + env.config.action_scale * a[0]
        mujoco.mj_step(m, d, env.config.n_substeps)
        worst = max(worst, np.abs(env.qpos[0] - d.qpos).max(), np.abs(env.qvel[0] - d.qvel).max())
    # not bit-exact (the warm start is recovered from velocities): ~3e-13 after 100 steps here;
    # a zeroed warm start (mujoco.rollout's default) is off by whole rad/s within 5 steps
    assert worst < 1e-9


def test_nan_and_out_of_range_actions_are_clipped_and_counted():
    env = Go1JoystickEnv(2)
    env.reset()
    action = np.zeros((2, 12))
    action[0, 0] = np.nan
    action[0, 1] = 5.0
    action[1, 2] = np.inf
    obs, reward, done, info = env.step(action)
    np.testing.assert_array_equal(info["action_clipped"], [2, 1])
    assert np.all(np.isfinite(obs["state"])) and np.all(np.isfinite(reward))
    # the sanitized action is what the next observation reports as the previous action
    obs, *_ = env.step(np.zeros((2, 12)))
    np.testing.assert_array_equal(obs["state"][0, 33:35], [0.0, 1.0])


def test_unstable_environment_is_reset_and_reported():
    env = Go1JoystickEnv(2, auto_reset=False)
    env.reset()
    env.qvel[1] = 1e12
    obs, reward, done, info = env.step(np.zeros((2, 12)))
    assert info["unstable_reset"].tolist() == [False, True]
    assert info["terminated"][1] and reward[1] == 0.0
    assert info["step_in_episode"][1] == 0 and info["episode_ids"][1] == 1 + 2
    assert np.all(np.isfinite(obs["state"]))


def test_truncation_auto_resets_with_new_episode_id_and_keeps_final_observation():
    config = replace(Go1EnvConfig(), episode_length=5)
    env = Go1JoystickEnv(2, config)
    env.reset()
    for _ in range(4):
        env.step(np.zeros((2, 12)))
    obs, reward, done, info = env.step(np.zeros((2, 12)))
    assert info["truncated"].all() and not info["terminated"].any() and done.all()
    np.testing.assert_array_equal(info["episode_ids"], [2, 3])
    np.testing.assert_array_equal(info["step_in_episode"], [0, 0])
    assert not np.array_equal(info["final_privileged"], obs["privileged"])
    np.testing.assert_array_equal(obs["state"], Go1JoystickEnv(2, config, episode_ids=np.array([2, 3])).reset()["state"])


def test_frozen_generator_follows_set_command_and_observe_shows_it():
    config = replace(Go1EnvConfig(), resample_commands=False)
    env = Go1JoystickEnv(2, config)
    env.reset()
    command = np.array([[0.5, 0.0, 0.1], [0.0, -0.3, 0.0]])
    env.set_command(command)
    np.testing.assert_allclose(env.observe()["state"][:, COMMAND], command, atol=1e-7)
    for _ in range(300):
        obs, _, _, info = env.step(np.zeros((2, 12)))
    np.testing.assert_array_equal(info["command"], command)
    np.testing.assert_allclose(obs["state"][:, COMMAND], command, atol=1e-7)


def test_generator_resamples_commands_within_an_episode():
    env = Go1JoystickEnv(16)
    first = env.reset()["state"][:, COMMAND].copy()
    for _ in range(400):  # mean interval 250 steps
        obs, *_ = env.step(np.zeros((16, 12)))
    assert (np.abs(obs["state"][:, COMMAND] - first).max(1) > 0).sum() >= 8


def test_noise_level_zero_makes_state_equal_clean_privileged_entries():
    clean = Go1JoystickEnv(2, replace(Go1EnvConfig(), noise_level=0.0)).reset()
    np.testing.assert_array_equal(clean["state"][:, 3:6], clean["privileged"][:, 48:51])  # gyro
    noisy = Go1JoystickEnv(2).reset()
    delta = np.abs(noisy["state"][:, 21:33] - clean["state"][:, 21:33])  # joint velocity noise +-1.5
    assert 0 < delta.max() <= 1.5


@pytest.mark.parametrize("flag", ["pushes", "domain_randomization"])
def test_pushes_and_domain_randomization_run_deterministically(flag):
    sub = getattr(Go1EnvConfig(), flag)
    config = replace(Go1EnvConfig(), **{flag: replace(sub, enable=True)})
    actions = np.zeros((200, 2, 12))
    a = _rollout(Go1JoystickEnv(2, config), actions)
    b = _rollout(Go1JoystickEnv(1, config, episode_ids=np.array([1])), actions[:, 1:])
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x[1:], y)
    if flag == "pushes":
        assert np.abs(np.stack(a[3::5])[:, :, 119:122]).max() > 0  # torso force entries
