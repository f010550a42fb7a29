"""One evaluation episode, step by step: the protocol shared by the evaluator and the sim node.

`evaluate` drives an `EpisodeRecorder` over a batch of resets in a loop; the ROS sim node drives
one for a single reset from its callbacks. Both therefore set commands, observe, step and score
in exactly the same order, which is what makes the distributed graph reproduce the evaluator.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from flycns_sim import metrics
from flycns_sim.commands import scripted_command
from flycns_sim.config import Go1EnvConfig
from flycns_sim.env import Go1JoystickEnv, yaw_of

MODES = ("official", "scripted")


def episode_env(
    mode: str,
    noise: bool = True,
    seed: int = 0,
    config: Go1EnvConfig | None = None,
    num_envs: int = 1,
    num_threads: int = 1,
) -> Go1JoystickEnv:
    """An environment set up for evaluation: no auto-reset, no rewards; the generator runs only for
    official commands (scripted and external command sources set the command themselves)."""
    config = config or Go1EnvConfig()
    config = replace(config, noise_level=config.noise_level if noise else 0.0,
                     resample_commands=(mode == "official"), rewards=False)
    return Go1JoystickEnv(num_envs, config, seed=seed, auto_reset=False, num_threads=num_threads)


class EpisodeRecorder:
    """Resets `env` to the given episodes, then observes, steps and logs one control step at a time.

    `mode` "scripted" sets the scripted command before each observation; any other mode leaves
    the command to the environment's generator or to whoever calls `env.set_command`.
    """

    def __init__(self, env: Go1JoystickEnv, mode: str, episode: int | np.ndarray | None = None) -> None:
        self.env = env
        self.scripted = mode == "scripted"
        n, dt = env.num_envs, env.config.ctrl_dt
        if self.scripted:
            env.set_command(np.tile(scripted_command(0, dt), (n, 1)))
        env.reset(None if episode is None else np.atleast_1d(np.asarray(episode, np.int64)))
        self.episode_ids = env.episode_ids.copy()
        self.initial_xy = env.qpos[:, 0:2].copy()
        self.initial_yaw = yaw_of(env.qpos[:, 3:7])
        self._log: dict[str, list[np.ndarray]] = {
            k: [] for k in ("base_xy", "yaw", "command", "velocity", "failed", "qpos", "action")}
        self._extra: dict[str, list[np.ndarray]] = {}
        self._linvel = np.zeros((n, 3))

    def observe(self, t: int) -> dict[str, np.ndarray]:
        """The observation of step t, after the scripted command of step t (if scripted) is set."""
        if self.scripted:
            self.env.set_command(np.tile(scripted_command(t, self.env.config.ctrl_dt), (self.env.num_envs, 1)))
        return self.env.observe()

    def step(self, actions: np.ndarray, controller_info: dict[str, np.ndarray] | None = None) -> dict:
        n = self.env.num_envs
        actions = np.asarray(actions, dtype=np.float64).reshape(n, -1)
        _, _, _, info = self.env.step(actions)
        log = self._log
        log["base_xy"].append(info["base_pos"][:, :2])
        log["yaw"].append(info["base_yaw"])
        log["command"].append(info["command"])
        log["velocity"].append(np.concatenate([info["base_linvel_local"][:, :2], info["base_angvel_local"][:, 2:]], 1))
        log["failed"].append(info["terminated"])
        log["qpos"].append(self.env.qpos.copy())
        log["action"].append(actions)
        self._linvel = info["base_linvel_local"]
        for key, value in (controller_info or {}).items():
            self._extra.setdefault(key, []).append(np.asarray(value, dtype=np.float64).reshape(n))
        return info

    def base_linvel_local(self, row: int = 0) -> np.ndarray:
        """The clean body-frame linear velocity after the last step (for odometry)."""
        return self._linvel[row]

    def trajectory(self) -> dict[str, np.ndarray]:
        """Per-step logs stacked to (R, T, ...) (controller info as "info_<key>"), and initial poses."""
        traj = {key: np.stack(values, axis=1) for key, values in self._log.items()}
        traj.update({f"info_{key}": np.stack(values, axis=1) for key, values in self._extra.items()})
        traj["initial_xy"], traj["initial_yaw"] = self.initial_xy, self.initial_yaw
        return traj

    def per_reset(self) -> dict[str, np.ndarray]:
        """Metrics per reset (R,), and each controller-info key as its mean over surviving steps."""
        traj = self.trajectory()
        v, w = traj["velocity"][..., :2], traj["velocity"][..., 2]
        v_cmd, w_cmd = traj["command"][..., :2], traj["command"][..., 2]
        failed = traj["failed"]
        out = {
            "S": metrics.tracking_score(v, v_cmd, w, w_cmd, failed),
            "R_v": metrics.speed_ratio(v, v_cmd, failed),
            "NS_pct": metrics.near_static_pct(v, v_cmd, failed),
            "e_v": metrics.planar_rmse(v, v_cmd, failed),
            "e_w": metrics.yaw_rate_rmse(w, w_cmd, failed),
            "completed": metrics.completed(failed),
        }
        alive = metrics.alive_mask(failed)
        for key, values in self._extra.items():
            series = np.stack(values, axis=1)
            with np.errstate(invalid="ignore", divide="ignore"):
                out[key] = np.sum(series * alive, axis=1) / np.sum(alive, axis=1)
        return out

    def finish(self, row: int = 0) -> dict:
        """One reset's metrics as plain floats (the sim node's per-episode result)."""
        return {key: float(value[row]) for key, value in self.per_reset().items()}

    def trace(self, row: int = 0) -> dict[str, np.ndarray]:
        """One reset's per-step arrays, for parity checks and plots."""
        return {key: value[row] for key, value in self.trajectory().items()}
