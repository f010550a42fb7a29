"""Batched CPU MuJoCo re-implementation of Playground's Go1JoystickFlatTerrain.

Physics: the state of every environment lives in numpy arrays (MuJoCo's FULLPHYSICS state
vector, the solver warm start, the sensor readings), and one control step of the whole batch
is a single ``mujoco.rollout`` call (5 substeps) on a persistent C thread pool: no Python runs
per environment, so the GIL is never handed back and forth (scripts/bench_sim measures the
whole step).

Warm start: Playground keeps the solver's warm start (qacc of the previous substep) across
control steps; rollout takes it as an input but does not return it. With the Euler integrator
and implicit Euler damping disabled (this model), qvel_k = qvel_{k-1} + h * qacc_k exactly up
to rounding, so the warm start for the next call is recovered from the last two substeps'
velocities (error ~1e-13 of its size; asserted in test/sim/test_sim_env.py).

Determinism: every random quantity is a counter-based draw (randomness.py) keyed by
(seed, episode_id, step_in_episode), and each environment's MjData evolves only from its own
inputs, so environment k of a batch equals a 1-environment run with the same episode id,
bit for bit, whatever the batch size or thread count.

Timing of the observation, as in Playground: the "last action" entries returned by step(a_t)
hold a_{t-1} (Playground builds the observation before storing the new action). One deliberate
difference: the command entries hold the command in effect for the NEXT step (after any
resample), so that an external command source (set_command + observe) and the generator mean
the same thing; Playground shows the pre-resample command for one step after each resample.
"""
from __future__ import annotations

import copy
import mujoco
import numpy as np
from mujoco import rollout

from flycns_sim import commands, rewards
from flycns_sim.config import Go1EnvConfig
from flycns_sim.robot_model import FEET, TORSO_BODY, SensorLayout, build_model
from flycns_sim.observation import COMMAND, PRIVILEGED_DIM, STATE_DIM
from flycns_sim.randomness import (
    STREAM_COMMAND_INIT,
    STREAM_COMMAND_RESAMPLE,
    STREAM_DOMAIN,
    STREAM_OBS_NOISE,
    STREAM_PUSH_DIRECTION,
    STREAM_PUSH_PARAMS,
    STREAM_RESET,
    between,
    draw,
    symmetric,
)

_NUM_NOISY = 33  # state entries 0..32 carry noise; last action and command do not
_STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS  # [time, qpos, qvel, act, history, plugin]
_NOT_STATE = ("_qpos", "_qvel", "_control", "_out_state", "_out_sens")  # views of _state, per-step scratch


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def gravity_in_frame(quat: np.ndarray) -> np.ndarray:
    """World gravity direction [0, 0, -1] expressed in the frame of orientation quat (..., 4) wxyz."""
    w, x, y, z = np.moveaxis(quat, -1, 0)
    return -np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1)


def yaw_of(quat: np.ndarray) -> np.ndarray:
    w, x, y, z = np.moveaxis(quat, -1, 0)
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


class Go1JoystickEnv:
    """N Go1 joystick environments with auto-reset; see the module docstring for the guarantees."""

    def __init__(
        self,
        num_envs: int,
        config: Go1EnvConfig = Go1EnvConfig(),
        seed: int = 0,
        episode_ids: np.ndarray | None = None,
        num_threads: int = 2,
        auto_reset: bool = True,
    ):
        self.config = config
        self.num_envs = num_envs
        self.seed = seed
        self.auto_reset = auto_reset
        n = num_envs

        self._model = build_model(config)
        m = self._model
        self._models = [copy.copy(m) for _ in range(n)] if config.domain_randomization.enable else [m] * n
        self._nsub = config.n_substeps
        if m.opt.integrator != mujoco.mjtIntegrator.mjINT_EULER or not (
                m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_EULERDAMP):
            raise ValueError("the warm-start recovery needs the Euler integrator with implicit damping disabled")

        home = m.keyframe("home")
        self._home_qpos = home.qpos.copy()
        self._home_joints = home.qpos[7:].copy()
        lower, upper = m.jnt_range[1:].T
        self._soft_lower = lower * config.soft_joint_pos_limit_factor
        self._soft_upper = upper * config.soft_joint_pos_limit_factor
        self._torso_id = m.body(TORSO_BODY).id
        self._torso_mass = float(m.body_subtreemass[self._torso_id])

        layout = SensorLayout(m)
        self._s_gyro = layout.slice("gyro")
        self._s_linvel = layout.slice("local_linvel")
        self._s_accel = layout.slice("accelerometer")
        self._s_up = layout.slice("upvector")
        self._s_global_linvel = layout.slice("global_linvel")
        self._s_global_angvel = layout.slice("global_angvel")
        self._s_quat = layout.slice("orientation")
        self._s_feet_vel = layout.indices([f"{f}_global_linvel" for f in FEET])
        self._s_feet_pos = layout.indices([f"{f}_world_pos" for f in FEET])
        self._s_contact = layout.indices([f"{f}_floor_found" for f in FEET])
        self._s_force = layout.indices([f"{a}_force" for a in [m.actuator(i).name for i in range(m.nu)]])

        scales = config.noise_scales
        self._noise_half_width = config.noise_level * np.concatenate(
            [
                np.full(3, scales.linvel),
                np.full(3, scales.gyro),
                np.full(3, scales.gravity),
                np.full(12, scales.joint_pos),
                np.full(12, scales.joint_vel),
            ]
        )

        # Physics state of every environment; _qpos and _qvel are views into _state.
        self._state = np.zeros((n, mujoco.mj_stateSize(m, _STATE)))
        self._qpos = self._state[:, 1 : 1 + m.nq]
        self._qvel = self._state[:, 1 + m.nq : 1 + m.nq + m.nv]
        self._warmstart = np.zeros((n, m.nv))
        self._sens = np.zeros((n, layout.nsensordata))
        self._diverged = np.zeros(n, dtype=bool)
        self._targets = np.tile(self._home_joints, (n, 1))
        self._xfrc = np.zeros((n, 3))

        self.episode_ids = np.arange(n, dtype=np.int64) if episode_ids is None else np.asarray(episode_ids, np.int64).copy()
        if self.episode_ids.shape != (n,):
            raise ValueError(f"episode_ids must have shape ({n},), got {self.episode_ids.shape}")
        self.step_in_episode = np.zeros(n, dtype=np.int64)
        self.command = np.zeros((n, 3))
        self._steps_until_resample = np.zeros(n, dtype=np.int64)
        self._last_action = np.zeros((n, 12))
        self._air_time = np.zeros((n, 4))
        self._last_contact = np.zeros((n, 4), dtype=bool)
        self._swing_peak = np.zeros((n, 4))
        self._push_wait = np.zeros(n, dtype=np.int64)
        self._push_duration_s = np.ones(n)
        self._push_duration = np.zeros(n, dtype=np.int64)
        self._push_magnitude = np.zeros(n)
        self._push_since = np.zeros(n, dtype=np.int64)
        self._push_step = np.zeros(n, dtype=np.int64)
        self._push_dir = np.zeros((n, 3))
        self._obs: dict[str, np.ndarray] | None = None

        self._control_spec = mujoco.mjtState.mjSTATE_CTRL
        if config.pushes.enable:
            self._control_spec |= mujoco.mjtState.mjSTATE_XFRC_APPLIED  # layout [ctrl (nu), xfrc (nbody x 6)]
        self._control = np.zeros((n, self._nsub, mujoco.mj_stateSize(m, self._control_spec)))
        self._out_state = np.zeros((n, self._nsub, self._state.shape[1]))
        self._out_sens = np.zeros((n, self._nsub, layout.nsensordata))
        threads = min(num_threads, n)
        self._rollout = rollout.Rollout(nthread=threads if threads > 1 else 0)  # 0: on the calling thread
        self._thread_data = [mujoco.MjData(m) for _ in range(max(1, threads if threads > 1 else 1))]
        self._scratch = mujoco.MjData(m)  # resets: mj_forward of a fresh state

    # ------------------------------------------------------------------ public API

    @property
    def model(self) -> mujoco.MjModel:
        """The shared model (per-environment copies in `models` when domain randomization is on)."""
        return self._model

    @property
    def models(self) -> list[mujoco.MjModel]:
        return self._models

    @property
    def qpos(self) -> np.ndarray:
        """(N, 19) positions after the last step: base xyz, base quaternion (w, x, y, z), 12 joints.

        A view: writing it changes the state the next step starts from (tests use that)."""
        return self._qpos

    @property
    def qvel(self) -> np.ndarray:
        """(N, 18) velocities: base linear (world), base angular (local), 12 joints. A view."""
        return self._qvel

    @property
    def actuator_force(self) -> np.ndarray:
        """(N, 12) actuator forces of the last substep (the force sensors)."""
        return self._sens[:, self._s_force]

    def get_state(self) -> dict:
        """Everything that determines the future of this batch (for exact training resume)."""
        arrays = {k: v.copy() for k, v in vars(self).items() if isinstance(v, np.ndarray) and k not in _NOT_STATE}
        return dict(arrays=arrays, obs=copy.deepcopy(self._obs))

    def set_state(self, snapshot: dict) -> None:
        for k, v in snapshot["arrays"].items():
            getattr(self, k)[...] = v
        self._obs = copy.deepcopy(snapshot["obs"])

    def reset(self, episode_ids: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Start every environment at its episode id (the constructor's, or the given ones).

        With resample_commands off the command is left as set_command last set it.
        """
        if episode_ids is not None:
            self.episode_ids = np.asarray(episode_ids, np.int64).copy()
        rows = np.arange(self.num_envs)
        self._reset_rows(rows)
        self._obs = self._observe_rows(rows)
        return self.observe()

    def set_command(self, command: np.ndarray) -> None:
        """Set the command (N, 3) in effect from now on: for the next step's reward and for observe()."""
        self.command[:] = np.asarray(command, dtype=np.float64).reshape(self.num_envs, 3)

    def observe(self) -> dict[str, np.ndarray]:
        """The current observation, with the command entries showing the command now in effect."""
        if self._obs is None:
            raise RuntimeError("call reset() before observe() or step()")
        state = self._obs["state"].copy()
        privileged = self._obs["privileged"].copy()
        state[:, COMMAND] = self.command
        privileged[:, COMMAND] = self.command
        return {"state": state, "privileged": privileged}

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, dict]:
        """Apply actions (N, 12) for one control step; returns (obs, reward, done, info).

        info: terminated / truncated / unstable_reset (N,) bool; final_privileged (N, 123), the
        observation before any auto-reset (zeros for unstable environments); command (N, 3), the command this step was rewarded
        against; clean base_linvel_local (IMU velocimeter) and base_angvel_local (gyro) (N, 3);
        base_pos (N, 3) and base_yaw (N,) after the step; action_clipped (N,) entries fixed;
        reward_terms, each scaled term (N,) before the ctrl_dt factor; episode_ids and
        step_in_episode (N,) of the returned observation (after any reset).
        """
        if self._obs is None:
            raise RuntimeError("call reset() before observe() or step()")
        cfg = self.config
        n = self.num_envs
        action, clipped = self._sanitize(action)
        if cfg.pushes.enable:
            self._advance_pushes()
        self._targets[:] = self._home_joints + cfg.action_scale * action
        self._run_physics()

        sens, qpos, qvel = self._sens, self._qpos, self._qvel
        joint_pos, joint_vel = qpos[:, 7:], qvel[:, 6:]
        contact = sens[:, self._s_contact] > 0
        first_contact = (self._air_time > 0) & (contact | self._last_contact)
        self._air_time += cfg.ctrl_dt
        feet_z = sens[:, self._s_feet_pos].reshape(n, 4, 3)[..., 2]
        self._swing_peak = np.maximum(self._swing_peak, feet_z)

        unstable = self._unstable()
        fell = sens[:, self._s_up][:, 2] < 0
        terminated = fell | unstable

        terms, reward = {}, np.zeros(n)
        if cfg.rewards:
            with np.errstate(invalid="ignore", over="ignore"):
                terms = self._reward_terms(action, joint_pos, joint_vel, contact, first_contact, feet_z, terminated)
            for value in terms.values():
                value[unstable] = 0.0  # garbage from a blown-up state must not reach logs or returns
            total = sum(terms.values())
            reward = np.clip(np.nan_to_num(total * cfg.ctrl_dt, nan=0.0), 0.0, cfg.reward_clip)

        step_command = self.command.copy()
        self.step_in_episode += 1
        if cfg.resample_commands:
            self._advance_commands()

        obs = self._observe_rows(slice(None))
        self._last_action = action
        self._air_time *= ~contact
        self._last_contact = contact
        self._swing_peak *= ~contact

        truncated = (self.step_in_episode >= cfg.episode_length) & ~terminated
        done = terminated | truncated
        info = {
            "terminated": terminated,
            "truncated": truncated,
            "unstable_reset": unstable,
            "final_privileged": np.where(unstable[:, None], 0.0, obs["privileged"]).astype(np.float32),
            "command": step_command,
            "base_linvel_local": sens[:, self._s_linvel].copy(),
            "base_angvel_local": sens[:, self._s_gyro].copy(),
            "base_pos": qpos[:, 0:3].copy(),
            "base_yaw": yaw_of(qpos[:, 3:7]),
            "action_clipped": clipped,
            "reward_terms": terms,
        }

        reset_rows = np.flatnonzero(done if self.auto_reset else unstable)
        if reset_rows.size:
            # A fresh episode id that no other environment of this batch can reach.
            self.episode_ids[reset_rows] += n
            self._reset_rows(reset_rows)
            fresh = self._observe_rows(reset_rows)
            obs["state"][reset_rows] = fresh["state"]
            obs["privileged"][reset_rows] = fresh["privileged"]
        self._obs = obs
        info["episode_ids"] = self.episode_ids.copy()
        info["step_in_episode"] = self.step_in_episode.copy()
        return self.observe(), reward.astype(np.float32), done, info

    def close(self) -> None:
        if self._rollout is not None:
            self._rollout.close()
            self._rollout = None

    # ------------------------------------------------------------------ physics

    def _run_physics(self) -> None:
        nu, m = self._model.nu, self._model
        self._control[:, :, :nu] = self._targets[:, None, :]
        if self.config.pushes.enable:
            torso = nu + 6 * self._torso_id
            self._control[:, :, torso : torso + 3] = self._xfrc[:, None, :]
        start_time = self._state[:, 0].copy()
        self._rollout.rollout(self._models, self._thread_data, self._state, self._control, control_spec=self._control_spec,
                              skip_checks=True, nstep=self._nsub, initial_warmstart=self._warmstart,
                              state=self._out_state, sensordata=self._out_sens)
        self._state[:] = self._out_state[:, -1]
        self._sens[:] = self._out_sens[:, -1]
        qvel = slice(1 + m.nq, 1 + m.nq + m.nv)
        self._warmstart[:] = (self._out_state[:, -1, qvel] - self._out_state[:, -2, qvel]) / m.opt.timestep
        # MuJoCo resets the data (time back to ~0) of a step that produced NaN/huge values
        self._diverged = self._state[:, 0] < start_time + 0.5 * self._nsub * m.opt.timestep

    def _unstable(self) -> np.ndarray:
        finite = np.isfinite(self._state).all(1) & np.isfinite(self._sens).all(1)
        with np.errstate(invalid="ignore"):
            fast = np.abs(self._qvel).max(1) > self.config.unstable_qvel
        return ~finite | fast | self._diverged

    # ------------------------------------------------------------------ resets

    def _reset_rows(self, rows: np.ndarray) -> None:
        cfg = self.config
        ids, zero = self.episode_ids[rows], np.zeros(len(rows), dtype=np.int64)
        u = draw(self.seed, ids, zero, STREAM_RESET, 9)
        qpos = np.tile(self._home_qpos, (len(rows), 1))
        qpos[:, 0:2] += symmetric(u[:, 0:2], cfg.reset_xy)
        yaw = symmetric(u[:, 2], cfg.reset_yaw)
        yaw_quat = np.stack([np.cos(yaw / 2), np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2)], axis=-1)
        qpos[:, 3:7] = _quat_mul(qpos[:, 3:7], yaw_quat)
        qvel = np.zeros((len(rows), self._model.nv))
        qvel[:, 0:6] = symmetric(u[:, 3:9], cfg.reset_base_vel)

        d = self._scratch
        for k, i in enumerate(rows):
            if cfg.domain_randomization.enable:
                self._randomize_model(i)
            m = self._models[i]
            mujoco.mj_resetData(m, d)
            d.qpos[:] = qpos[k]
            d.qvel[:] = qvel[k]
            d.ctrl[:] = self._home_joints
            mujoco.mj_forward(m, d)
            mujoco.mj_getState(m, d, self._state[i], _STATE)
            self._sens[i] = d.sensordata
        self._warmstart[rows] = 0.0  # a fresh MjData's warm start
        self._diverged[rows] = False

        if cfg.resample_commands:
            u = draw(self.seed, ids, zero, STREAM_COMMAND_INIT, 4)
            self.command[rows] = commands.initial_command(u[:, 0:3], cfg)
            self._steps_until_resample[rows] = commands.steps_until_resample(u[:, 3], cfg)

        push = cfg.pushes
        u = draw(self.seed, ids, zero, STREAM_PUSH_PARAMS, 3)
        self._push_wait[rows] = np.round(between(u[:, 0], *push.kick_wait_times) / cfg.ctrl_dt)
        self._push_duration_s[rows] = between(u[:, 1], *push.kick_durations)
        self._push_duration[rows] = np.round(self._push_duration_s[rows] / cfg.ctrl_dt)
        self._push_magnitude[rows] = between(u[:, 2], *push.velocity_kick)
        self._push_since[rows] = 0
        self._push_step[rows] = 0
        self._push_dir[rows] = 0.0
        self._xfrc[rows] = 0.0

        self.step_in_episode[rows] = 0
        self._last_action[rows] = 0.0
        self._air_time[rows] = 0.0
        self._last_contact[rows] = False
        self._swing_peak[rows] = 0.0

    def _randomize_model(self, i: int) -> None:
        """Playground's Go1 domain randomization, drawn per episode from the base model."""
        dr, base, m = self.config.domain_randomization, self._model, self._models[i]
        nbody = base.nbody
        u = draw(self.seed, self.episode_ids[i : i + 1], np.zeros(1, np.int64), STREAM_DOMAIN, 41 + nbody)[0]
        floor = base.geom("floor").id
        m.geom_friction[:] = base.geom_friction
        m.geom_friction[floor, 0] = between(u[0], *dr.floor_friction)
        m.dof_frictionloss[6:] = base.dof_frictionloss[6:] * between(u[1:13], *dr.frictionloss_scale)
        m.dof_armature[6:] = base.dof_armature[6:] * between(u[13:25], *dr.armature_scale)
        m.body_ipos[:] = base.body_ipos
        m.body_ipos[self._torso_id] += symmetric(u[25:28], dr.torso_com_offset)
        m.qpos0[:] = base.qpos0
        m.qpos0[7:] += symmetric(u[28:40], dr.qpos0_offset)
        m.body_mass[:] = base.body_mass * between(u[41 : 41 + nbody], *dr.body_mass_scale)
        m.body_mass[self._torso_id] += between(u[40], *dr.torso_added_mass)

    # ------------------------------------------------------------------ per-step updates

    def _sanitize(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """NaN/inf -> 0 and clip to +-action_limit; returns the action and the count of fixed entries."""
        action = np.asarray(action, dtype=np.float64).reshape(self.num_envs, 12)
        nonfinite = ~np.isfinite(action)
        limit = self.config.action_limit
        out_of_range = np.abs(np.where(nonfinite, 0.0, action)) > limit
        action = np.clip(np.where(nonfinite, 0.0, action), -limit, limit)
        return action, (nonfinite | out_of_range).sum(axis=1)

    def _advance_commands(self) -> None:
        self._steps_until_resample -= 1
        due = np.flatnonzero(self._steps_until_resample <= 0)
        if due.size == 0:
            return
        u = draw(self.seed, self.episode_ids[due], self.step_in_episode[due], STREAM_COMMAND_RESAMPLE, 10)
        self.command[due] = commands.resample_command(self.command[due], u[:, 0:9], self.config)
        self._steps_until_resample[due] = commands.steps_until_resample(u[:, 9], self.config)

    def _advance_pushes(self) -> None:
        """Playground's kick schedule: wait, then a half-sine force pulse along a random heading."""
        kicking = self._push_since >= self._push_wait
        t = self._push_step * self.config.ctrl_dt
        pulse = 0.5 * np.sin(np.pi * t / self._push_duration_s)
        force = pulse * self._torso_mass * self._push_magnitude / self._push_duration_s
        self._xfrc[:] = np.where(kicking[:, None], force[:, None] * self._push_dir, 0.0)
        finished = kicking & (self._push_step >= self._push_duration)
        self._push_since = np.where(finished, 0, self._push_since)
        self._push_step = np.where(kicking, self._push_step + 1, self._push_step)

        waiting = ~kicking
        self._push_since = np.where(waiting, self._push_since + 1, self._push_since)
        starts = np.flatnonzero(waiting & (self._push_since >= self._push_wait))
        if starts.size:
            u = draw(self.seed, self.episode_ids[starts], self.step_in_episode[starts], STREAM_PUSH_DIRECTION, 1)
            angle = 2 * np.pi * u[:, 0]
            self._push_step[starts] = 0
            self._push_dir[starts] = np.stack([np.cos(angle), np.sin(angle), np.zeros_like(angle)], axis=-1)

    def _reward_terms(self, action, joint_pos, joint_vel, contact, first_contact, feet_z, terminated) -> dict:
        cfg, sens, cmd = self.config, self._sens, self.command
        thr, n = cfg.zero_command_norm, self.num_envs
        force = sens[:, self._s_force]
        feet_vel = sens[:, self._s_feet_vel].reshape(n, 4, 3)
        raw = {
            "tracking_lin_vel": rewards.tracking_lin_vel(cmd, sens[:, self._s_linvel], cfg.tracking_sigma),
            "tracking_ang_vel": rewards.tracking_ang_vel(cmd, sens[:, self._s_gyro], cfg.tracking_sigma),
            "lin_vel_z": rewards.lin_vel_z(sens[:, self._s_global_linvel]),
            "ang_vel_xy": rewards.ang_vel_xy(sens[:, self._s_global_angvel]),
            "orientation": rewards.orientation(sens[:, self._s_up]),
            "stand_still": rewards.stand_still(cmd, joint_pos, self._home_joints, thr),
            "termination": rewards.termination(terminated),
            "pose": rewards.pose(joint_pos, self._home_joints),
            "torques": rewards.torques(force),
            "action_rate": rewards.action_rate(action, self._last_action),
            "energy": rewards.energy(joint_vel, force),
            "feet_slip": rewards.feet_slip(cmd, feet_vel, contact, thr),
            "feet_clearance": rewards.feet_clearance(feet_vel, feet_z, cfg.max_foot_height),
            "feet_height": rewards.feet_height(cmd, self._swing_peak, first_contact, cfg.max_foot_height, thr),
            "feet_air_time": rewards.feet_air_time(cmd, self._air_time, first_contact, cfg.air_time_offset, thr),
            "dof_pos_limits": rewards.dof_pos_limits(joint_pos, self._soft_lower, self._soft_upper),
        }
        scales = cfg.reward_scales
        return {name: getattr(scales, name) * value for name, value in raw.items()}

    # ------------------------------------------------------------------ observations

    def _observe_rows(self, rows) -> dict[str, np.ndarray]:
        sens, qpos, qvel = self._sens[rows], self._qpos[rows], self._qvel[rows]
        linvel, gyro = sens[:, self._s_linvel], sens[:, self._s_gyro]
        gravity = gravity_in_frame(sens[:, self._s_quat])
        joint_pos = qpos[:, 7:] - self._home_joints
        joint_vel = qvel[:, 6:]
        clean = np.concatenate([linvel, gyro, gravity, joint_pos, joint_vel], axis=1)
        noisy = clean
        if self.config.noise_level > 0:
            u = draw(self.seed, self.episode_ids[rows], self.step_in_episode[rows], STREAM_OBS_NOISE, _NUM_NOISY)
            noisy = clean + symmetric(u, self._noise_half_width)
        state = np.concatenate([noisy, self._last_action[rows], self.command[rows]], axis=1)
        push_active = (self._push_since[rows] >= self._push_wait[rows]) & self.config.pushes.enable
        privileged = np.concatenate(
            [
                state,
                gyro,
                sens[:, self._s_accel],
                gravity,
                linvel,
                sens[:, self._s_global_angvel],
                joint_pos,
                joint_vel,
                sens[:, self._s_force],
                self._last_contact[rows],
                sens[:, self._s_feet_vel],
                self._air_time[rows],
                self._xfrc[rows],
                push_active[:, None],
            ],
            axis=1,
        )
        assert state.shape[1] == STATE_DIM and privileged.shape[1] == PRIVILEGED_DIM
        return {"state": state.astype(np.float32), "privileged": privileged.astype(np.float32)}
