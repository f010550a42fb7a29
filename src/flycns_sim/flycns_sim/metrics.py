"""The paper's evaluation metrics as vectorized functions of per-step trajectories.

Arrays are shaped (R, T, ...) for R resets and T control steps: planar velocity v (R, T, 2)
in the body (local) frame, yaw rate w (R, T) from the gyro, the commands v_cmd (R, T, 2) and
w_cmd (R, T), and `failed` (R, T) True at the steps where the episode terminated.
"""
from __future__ import annotations

import numpy as np

SIGMA_V = 0.5  # m/s
SIGMA_W = 0.5  # rad/s
MOVING_COMMAND_SPEED = 0.2  # m/s: R_v and NS only count steps commanding at least this speed
NEAR_STATIC_SPEED = 0.05  # m/s

# Per-seed pass criterion. The paper counts seeds meeting "the numerical locomotion criteria"
# without listing them; this is our reading, calibrated so that its tables are consistent:
# every reset completes, mean R_v >= 0.80 and mean NS <= 1.0 %. (E.g. 25 % budget, scripted:
# PERIODIC, R_v 0.771 on average, passes 1/3 seeds, ASYM at 0.652 none; 50 % scripted: ASYM
# with R_v 0.834, NS 0.28 % passes 3/3; 50 % official: ASYM, NS 10 %, passes none.)
PASS_MIN_SPEED_RATIO = 0.80
PASS_MAX_NEAR_STATIC_PCT = 1.0


def alive_mask(failed: np.ndarray) -> np.ndarray:
    """w_t: True before the first failure; zero from the failing step onward."""
    return np.cumsum(failed, axis=-1) == 0


def tracking_score(v, v_cmd, w, w_cmd, failed) -> np.ndarray:
    """S per reset: mean over the FULL horizon T of w_t * exp(-|v - v*|^2/sv^2 - (w - w*)^2/sw^2)."""
    error = np.sum(np.square(v - v_cmd), axis=-1) / SIGMA_V**2 + np.square(w - w_cmd) / SIGMA_W**2
    return np.mean(alive_mask(failed) * np.exp(-error), axis=-1)


def moving_steps(v_cmd, failed) -> np.ndarray:
    return alive_mask(failed) & (np.linalg.norm(v_cmd, axis=-1) >= MOVING_COMMAND_SPEED)


def speed_ratio(v, v_cmd, failed) -> np.ndarray:
    """R_v per reset: sum of realized planar speed over sum of commanded planar speed, over the
    surviving steps that command >= 0.2 m/s (NaN when there are none)."""
    mask = moving_steps(v_cmd, failed)
    realized = np.sum(np.linalg.norm(v, axis=-1) * mask, axis=-1)
    commanded = np.sum(np.linalg.norm(v_cmd, axis=-1) * mask, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(commanded > 0, realized / commanded, np.nan)


def near_static_pct(v, v_cmd, failed) -> np.ndarray:
    """NS per reset, percent of the same steps as R_v whose actual planar speed is < 0.05 m/s."""
    mask = moving_steps(v_cmd, failed)
    static = np.sum((np.linalg.norm(v, axis=-1) < NEAR_STATIC_SPEED) & mask, axis=-1)
    count = np.sum(mask, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, 100.0 * static / count, np.nan)


def planar_rmse(v, v_cmd, failed) -> np.ndarray:
    """e_v per reset: RMS of |v - v*| over surviving steps."""
    return _masked_rms(np.linalg.norm(v - v_cmd, axis=-1), alive_mask(failed))


def yaw_rate_rmse(w, w_cmd, failed) -> np.ndarray:
    """e_w per reset: RMS of (w - w*) over surviving steps."""
    return _masked_rms(w - w_cmd, alive_mask(failed))


def _masked_rms(x, mask) -> np.ndarray:
    count = np.sum(mask, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, np.sqrt(np.sum(np.square(x) * mask, axis=-1) / count), np.nan)


def completed(failed) -> np.ndarray:
    """Per reset: True when the episode never terminated."""
    return ~np.any(failed, axis=-1)


def passes(all_completed: bool, mean_speed_ratio: float, mean_near_static_pct: float) -> bool:
    """The per-seed pass criterion (see PASS_* above)."""
    return bool(
        all_completed
        and mean_speed_ratio >= PASS_MIN_SPEED_RATIO
        and mean_near_static_pct <= PASS_MAX_NEAR_STATIC_PCT
    )
