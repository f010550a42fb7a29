"""The environment settings the held-out evaluation conditions change: solver iterations, domain
randomization."""
from dataclasses import replace

import mujoco
import numpy as np

from flycns_sim.config import Go1EnvConfig
from flycns_sim.env import Go1JoystickEnv
from flycns_sim.robot_model import build_model

DR = replace(Go1EnvConfig(), domain_randomization=replace(Go1EnvConfig().domain_randomization, enable=True))
RANDOMIZED = ("geom_friction", "dof_frictionloss", "dof_armature", "body_ipos", "body_mass", "qpos0")


def _steps(env: Go1JoystickEnv, steps: int) -> np.ndarray:
    env.reset()
    actions = np.random.default_rng(0).uniform(-0.5, 0.5, (steps, env.num_envs, 12))
    return np.stack([env.step(a)[0]["privileged"] for a in actions])


def _model_arrays(env: Go1JoystickEnv, row: int) -> dict[str, np.ndarray]:
    return {name: getattr(env.models[row], name).copy() for name in RANDOMIZED}


def test_solver_iteration_fields_default_to_the_model_and_set_its_options():
    default = build_model(Go1EnvConfig()).opt
    assert (default.iterations, default.ls_iterations) == (1, 5)  # Playground's Go1 XML
    converged = replace(Go1EnvConfig(), solver_iterations=50, solver_ls_iterations=40)
    env = Go1JoystickEnv(1, converged)
    assert (env.model.opt.iterations, env.model.opt.ls_iterations) == (50, 40)
    assert not np.array_equal(_steps(env, 20), _steps(Go1JoystickEnv(1), 20))  # the physics changes


def test_domain_randomization_draws_a_model_per_reset_and_repeats_it_for_the_same_seed():
    env = Go1JoystickEnv(2, DR, seed=3)
    env.reset()
    first, second = _model_arrays(env, 0), _model_arrays(env, 1)
    base = {name: getattr(env.model, name) for name in RANDOMIZED}
    for name in RANDOMIZED:
        assert not np.array_equal(first[name], base[name]), name
        assert not np.array_equal(first[name], second[name]), name
    again = Go1JoystickEnv(2, DR, seed=3)
    again.reset()
    other_seed = Go1JoystickEnv(2, DR, seed=4)
    other_seed.reset()
    for name in RANDOMIZED:
        np.testing.assert_array_equal(_model_arrays(again, 0)[name], first[name])
        assert not np.array_equal(_model_arrays(other_seed, 0)[name], first[name]), name
    env.reset(np.array([5, 6]))  # a new episode redraws the model
    assert not np.array_equal(_model_arrays(env, 0)["body_mass"], first["body_mass"])
    np.testing.assert_array_equal(_steps(Go1JoystickEnv(2, DR, seed=3), 10), _steps(again, 10))
    assert not np.array_equal(_steps(Go1JoystickEnv(2, seed=3), 10), _steps(again, 10))


def test_the_converged_setting_stops_on_the_tolerance_where_the_default_stops_at_its_cap():
    niter = {}
    for its in (None, 50):
        model = build_model(replace(Go1EnvConfig(), solver_iterations=its, solver_ls_iterations=its))
        data = mujoco.MjData(model)
        mujoco.mj_resetDataKeyframe(model, data, model.keyframe("home").id)
        rng = np.random.default_rng(0)
        used = []
        for _ in range(300):  # standing on four feet, joint targets jittered
            data.ctrl[:] = model.keyframe("home").qpos[7:] + rng.uniform(-0.3, 0.3, model.nu)
            mujoco.mj_step(model, data)
            used.append(int(data.solver_niter[0]))
        niter[its] = np.array(used)
    assert np.all(niter[None] == 1)
    assert niter[50].max() < 50 and niter[50].mean() > 1
