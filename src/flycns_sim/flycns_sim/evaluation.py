"""The paper's evaluation protocol, for any controller.

One environment per reset (episode ids 0..num_resets-1), no auto-reset, `steps` control steps.
A reset that terminates keeps being simulated but is masked from its first failure onward.

Controller protocol: optional `controller.reset(episode_ids)`, then each step
`controller(obs, step)` -> actions (N, 12) or (actions, info) with info values of shape (N,)
(e.g. "bits_up", "bits_down"). Each info key is reported per reset as its mean over the
surviving steps (so bits are per control step), and in the summary as the mean over resets.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flycns_sim import metrics
from flycns_sim.config import Go1EnvConfig
from flycns_sim.episode import MODES, EpisodeRecorder, episode_env


@dataclass
class EvalResult:
    mode: str
    seed: int
    ctrl_dt: float
    per_reset: dict[str, np.ndarray]  # metric -> (R,)
    # base_xy (R, T, 2), yaw (R, T), command (R, T, 3), velocity (R, T, 3) = [vx, vy local, yaw rate],
    # failed (R, T), qpos (R, T, nq), action (R, T, 12), initial_xy (R, 2), initial_yaw (R,)
    trajectory: dict[str, np.ndarray]

    def summary(self) -> dict[str, float]:
        """Means over resets, completion (fraction of resets), and the pass criterion."""
        out = {key: float(np.nanmean(value)) for key, value in self.per_reset.items() if key != "completed"}
        out["completion"] = float(np.mean(self.per_reset["completed"]))
        out["pass"] = float(metrics.passes(bool(np.all(self.per_reset["completed"])), out["R_v"], out["NS_pct"]))
        return out


def evaluate(
    controller,
    mode: str,
    num_resets: int = 8,
    steps: int = 1000,
    noise: bool = True,
    seed: int = 0,
    config: Go1EnvConfig | None = None,
) -> EvalResult:
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    env = episode_env(mode, noise=noise, seed=seed, config=config, num_envs=num_resets, num_threads=2)
    try:
        # The same recorder drives the ROS sim node, so both set commands, observe and step alike.
        recorder = EpisodeRecorder(env, mode)
        if hasattr(controller, "reset"):
            controller.reset(recorder.episode_ids.copy())
        for t in range(steps):
            out = controller(recorder.observe(t), t)
            actions, controller_info = out if isinstance(out, tuple) else (out, {})
            recorder.step(actions, controller_info)
        return EvalResult(
            mode=mode, seed=seed, ctrl_dt=env.config.ctrl_dt,
            per_reset=recorder.per_reset(), trajectory=recorder.trajectory(),
        )
    finally:
        env.close()


def aggregate(results: list[EvalResult]) -> dict[str, float]:
    """Average over resets (summary) then over seeds; `<key>_sd` is the sample SD across seeds
    (NaN for one seed). `pass_count` counts seeds meeting the pass criterion."""
    summaries = [r.summary() for r in results]
    out: dict[str, float] = {"num_seeds": len(summaries)}
    for key in summaries[0]:
        values = np.array([s[key] for s in summaries])
        if key == "pass":
            out["pass_count"] = int(values.sum())
            continue
        out[key] = float(np.mean(values))
        out[f"{key}_sd"] = float(np.std(values, ddof=1)) if len(values) > 1 else float("nan")
    return out
