"""LimbState / BodyState messages <-> the limb (9) and global (12) observation vectors.

The field order is the order of flycns_sim.observation.split_observation (a test holds the
two together), so a node never re-slices the 48-vector itself.
"""
from __future__ import annotations

from typing import Any

import numpy as np

LIMB_FIELDS = ("joint_pos", "joint_vel", "last_action")  # 3 floats each
BODY_FIELDS = ("linvel_local", "gyro", "gravity", "command")  # 3 floats each


def _vector(msg: Any, fields: tuple[str, ...]) -> np.ndarray:
    return np.concatenate([np.asarray(getattr(msg, f), dtype=np.float32) for f in fields])


def _fill(msg: Any, fields: tuple[str, ...], vec: np.ndarray) -> Any:
    vec = np.asarray(vec, dtype=np.float32).reshape(len(fields), 3)
    for name, part in zip(fields, vec):
        setattr(msg, name, part.copy())
    return msg


def limb_obs(msg: Any) -> np.ndarray:
    """(9,) limb observation of a LimbState."""
    return _vector(msg, LIMB_FIELDS)


def global_obs(msg: Any) -> np.ndarray:
    """(12,) global observation of a BodyState."""
    return _vector(msg, BODY_FIELDS)


def fill_limb_state(msg: Any, limb_vec: np.ndarray) -> Any:
    return _fill(msg, LIMB_FIELDS, limb_vec)


def fill_body_state(msg: Any, global_vec: np.ndarray) -> Any:
    return _fill(msg, BODY_FIELDS, global_vec)
