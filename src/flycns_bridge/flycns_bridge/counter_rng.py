"""Counter-based random numbers: each draw is a pure function of its coordinates.

Training, the in-process evaluator and the ROS nodes draw gate samples, observation noise
and command changes from here, so a draw never depends on how many draws came before it
or on how environments are batched. The mixer is SplitMix64's finaliser applied to a
running combination of the coordinates (all arithmetic wraps modulo 2**64).
"""
from __future__ import annotations

import numpy as np

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)


def _mix(x: np.ndarray) -> np.ndarray:
    x = x ^ (x >> np.uint64(30))
    x = x * _M1
    x = x ^ (x >> np.uint64(27))
    x = x * _M2
    return x ^ (x >> np.uint64(31))


def hash_u64(*coords: np.ndarray | int) -> np.ndarray:
    """64-bit hash of integer coordinates, broadcast against each other."""
    with np.errstate(over="ignore"):
        h = np.uint64(0x243F6A8885A308D3)
        for c in coords:
            c = np.asarray(c).astype(np.int64).astype(np.uint64)
            h = _mix(h ^ (c + _GOLDEN))
    return np.asarray(h)


def uniform(*coords: np.ndarray | int) -> np.ndarray:
    """Uniform float64 in [0, 1) from the top 53 bits of the hash of the coordinates."""
    return (hash_u64(*coords) >> np.uint64(11)).astype(np.float64) * (1.0 / (1 << 53))
