"""Layout of the 48-float state observation and its one split into limb-local and global parts.

State order (Playground's Go1 joystick): local linvel 3, gyro 3, gravity 3, joint pos - home 12,
joint vel 12, last action 12, command 3. Limb i (0..3 = FR, FL, RR, RL) owns joints 3i..3i+2.
"""
from __future__ import annotations

import numpy as np

from flycns_bridge.bus_spec import JOINTS_PER_LIMB, NUM_LIMBS

STATE_DIM = 48
PRIVILEGED_DIM = 123
LIMB_OBS_DIM = 9
GLOBAL_OBS_DIM = 12

LINVEL = slice(0, 3)
GYRO = slice(3, 6)
GRAVITY = slice(6, 9)
JOINT_POS = slice(9, 21)
JOINT_VEL = slice(21, 33)
LAST_ACTION = slice(33, 45)
COMMAND = slice(45, 48)

_JOINT_BLOCKS = (JOINT_POS, JOINT_VEL, LAST_ACTION)


def _concat(parts: list, axis: int):
    # The same code serves numpy (evaluator, ROS nodes) and torch (training) without
    # importing torch where it is not installed.
    if isinstance(parts[0], np.ndarray):
        return np.concatenate(parts, axis=axis)
    import torch

    return torch.cat(parts, dim=axis)


def split_observation(state):
    """(..., 48) -> limb (..., 4, 9) = [joint pos - home 3, joint vel 3, last action 3], global (..., 12)."""
    batch = tuple(state.shape[:-1])
    per_limb = [state[..., block].reshape(batch + (NUM_LIMBS, JOINTS_PER_LIMB)) for block in _JOINT_BLOCKS]
    limb = _concat(per_limb, axis=-1)
    global_ = _concat([state[..., LINVEL.start:GRAVITY.stop], state[..., COMMAND]], axis=-1)
    return limb, global_


def merge_observation(limb, global_):
    """Inverse of split_observation: limb (..., 4, 9), global (..., 12) -> state (..., 48)."""
    batch = tuple(limb.shape[:-2])
    joints = [
        limb[..., k * JOINTS_PER_LIMB:(k + 1) * JOINTS_PER_LIMB].reshape(batch + (NUM_LIMBS * JOINTS_PER_LIMB,))
        for k in range(len(_JOINT_BLOCKS))
    ]
    return _concat([global_[..., :9], *joints, global_[..., 9:]], axis=-1)
