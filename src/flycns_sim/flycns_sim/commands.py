"""Velocity commands [vx, vy, yaw rate]: Playground's random generator and the paper's scripted schedule."""
from __future__ import annotations

import numpy as np

from flycns_sim.config import Go1EnvConfig
from flycns_sim.randomness import exponential, symmetric

# Paper protocol: each segment lasts 5 s; components not listed are zero.
SCRIPTED_SEGMENTS = np.array(
    [
        [0.8, 0.0, 0.0],  # forward
        [0.0, 0.4, 0.0],  # lateral
        [0.0, 0.0, 0.8],  # turn in place
        [0.6, 0.0, -0.6],  # forward with reverse turning
    ]
)
SCRIPTED_SEGMENT_S = 5.0


def steps_until_resample(u: np.ndarray, config: Go1EnvConfig) -> np.ndarray:
    """Exponential waiting time (mean command_resample_mean_s) rounded to control steps."""
    return np.round(exponential(u, config.command_resample_mean_s) / config.ctrl_dt).astype(np.int64)


def initial_command(u: np.ndarray, config: Go1EnvConfig) -> np.ndarray:
    """u (N, 3) -> U(-a, a) per component."""
    return symmetric(u, config.command_a)


def resample_command(current: np.ndarray, u: np.ndarray, config: Go1EnvConfig) -> np.ndarray:
    """u (N, 9): each component changes with prob 1 - keep_prob, to U(-a, a) with prob b, else to 0."""
    candidate = symmetric(u[:, 0:3], config.command_a)
    change = u[:, 3:6] < 1.0 - config.command_keep_prob
    nonzero = u[:, 6:9] < np.asarray(config.command_b)
    return np.where(change, candidate * nonzero, current)


def scripted_command(step: int, ctrl_dt: float) -> np.ndarray:
    """The scripted schedule's command (3,) at a control step; it cycles after the 4th segment."""
    # Integer steps per segment: step * ctrl_dt // 5.0 would misplace boundaries by rounding.
    steps_per_segment = int(round(SCRIPTED_SEGMENT_S / ctrl_dt))
    segment = (step // steps_per_segment) % len(SCRIPTED_SEGMENTS)
    return SCRIPTED_SEGMENTS[segment]
