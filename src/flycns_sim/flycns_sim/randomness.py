"""Counter-based draws of the environment: each is a pure function of
(seed, episode_id, step_in_episode, stream, index), so an environment's randomness does not
depend on batch size, batch position, thread scheduling or how many draws came before.

Streams 1..9 belong to the gate draws elsewhere in the project; the environment's are here.
"""
from __future__ import annotations

import numpy as np

from flycns_bridge.counter_rng import uniform

STREAM_RESET = 100  # index 0..1 xy offset, 2 yaw, 3..8 base velocity
STREAM_COMMAND_INIT = 101  # index 0..2 command, 3 steps to the first resample
STREAM_COMMAND_RESAMPLE = 102  # index 0..2 new value, 3..5 change, 6..8 non-zero, 9 next interval
STREAM_OBS_NOISE = 103  # index = state entry 0..32 (every noisy entry of the 48-vector)
STREAM_PUSH_PARAMS = 104  # index 0 wait, 1 duration, 2 magnitude (once per episode)
STREAM_PUSH_DIRECTION = 105  # index 0 heading of the kick that starts at this step
STREAM_DOMAIN = 106  # per-episode dynamics randomization, see env._randomize_model


def draw(seed: int, episode_ids: np.ndarray, steps: np.ndarray, stream: int, count: int) -> np.ndarray:
    """(N, count) uniforms in [0, 1) for N environments at their own episode and step."""
    return uniform(
        seed,
        np.asarray(episode_ids)[:, None],
        np.asarray(steps)[:, None],
        stream,
        np.arange(count)[None, :],
    )


def symmetric(u: np.ndarray, half_width) -> np.ndarray:
    """Map uniforms in [0, 1) to U(-half_width, half_width)."""
    return (2.0 * u - 1.0) * np.asarray(half_width)


def between(u: np.ndarray, low, high) -> np.ndarray:
    return low + (high - low) * u


def exponential(u: np.ndarray, mean: float) -> np.ndarray:
    return -mean * np.log1p(-u)
