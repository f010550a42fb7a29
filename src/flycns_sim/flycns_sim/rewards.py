"""Reward terms of Playground's Go1 joystick task as vectorized functions of (N, ...) arrays.

Each returns the unscaled term per environment, shape (N,); env.py weights them with
RewardScales and takes clip(sum * ctrl_dt, 0, reward_clip).
"""
from __future__ import annotations

import numpy as np

# Hip and thigh deviations matter ten times more than knee deviations in the pose reward.
POSE_WEIGHTS = np.array([1.0, 1.0, 0.1] * 4)


def tracking_lin_vel(command: np.ndarray, local_linvel: np.ndarray, sigma: float) -> np.ndarray:
    error = np.sum(np.square(command[:, :2] - local_linvel[:, :2]), axis=-1)
    return np.exp(-error / sigma)


def tracking_ang_vel(command: np.ndarray, gyro: np.ndarray, sigma: float) -> np.ndarray:
    return np.exp(-np.square(command[:, 2] - gyro[:, 2]) / sigma)


def lin_vel_z(global_linvel: np.ndarray) -> np.ndarray:
    return np.square(global_linvel[:, 2])


def ang_vel_xy(global_angvel: np.ndarray) -> np.ndarray:
    return np.sum(np.square(global_angvel[:, :2]), axis=-1)


def orientation(upvector: np.ndarray) -> np.ndarray:
    return np.sum(np.square(upvector[:, :2]), axis=-1)


def stand_still(command: np.ndarray, joint_pos: np.ndarray, home: np.ndarray, threshold: float) -> np.ndarray:
    idle = np.linalg.norm(command, axis=-1) < threshold
    return np.sum(np.abs(joint_pos - home), axis=-1) * idle


def termination(done: np.ndarray) -> np.ndarray:
    return done.astype(np.float64)


def pose(joint_pos: np.ndarray, home: np.ndarray) -> np.ndarray:
    return np.exp(-np.sum(np.square(joint_pos - home) * POSE_WEIGHTS, axis=-1))


def torques(force: np.ndarray) -> np.ndarray:
    return np.linalg.norm(force, axis=-1) + np.sum(np.abs(force), axis=-1)


def action_rate(action: np.ndarray, last_action: np.ndarray) -> np.ndarray:
    return np.sum(np.square(action - last_action), axis=-1)


def energy(joint_vel: np.ndarray, force: np.ndarray) -> np.ndarray:
    return np.sum(np.abs(joint_vel) * np.abs(force), axis=-1)


def dof_pos_limits(joint_pos: np.ndarray, soft_lower: np.ndarray, soft_upper: np.ndarray) -> np.ndarray:
    below = -np.minimum(joint_pos - soft_lower, 0.0)
    above = np.maximum(joint_pos - soft_upper, 0.0)
    return np.sum(below + above, axis=-1)


def feet_slip(command: np.ndarray, feet_vel: np.ndarray, contact: np.ndarray, threshold: float) -> np.ndarray:
    """feet_vel (N, 4, 3) world frame; contact (N, 4) bool."""
    moving = np.linalg.norm(command, axis=-1) > threshold
    speed_sq = np.sum(np.square(feet_vel[..., :2]), axis=-1)
    return np.sum(speed_sq * contact, axis=-1) * moving


def feet_clearance(feet_vel: np.ndarray, feet_z: np.ndarray, max_foot_height: float) -> np.ndarray:
    # Height error counts in proportion to the square root of the foot's planar speed.
    speed = np.linalg.norm(feet_vel[..., :2], axis=-1)
    return np.sum(np.abs(feet_z - max_foot_height) * np.sqrt(speed), axis=-1)


def feet_height(
    command: np.ndarray, swing_peak: np.ndarray, first_contact: np.ndarray, max_foot_height: float, threshold: float
) -> np.ndarray:
    moving = np.linalg.norm(command, axis=-1) > threshold
    error = swing_peak / max_foot_height - 1.0
    return np.sum(np.square(error) * first_contact, axis=-1) * moving


def feet_air_time(
    command: np.ndarray, air_time: np.ndarray, first_contact: np.ndarray, offset: float, threshold: float
) -> np.ndarray:
    moving = np.linalg.norm(command, axis=-1) > threshold
    return np.sum((air_time - offset) * first_contact, axis=-1) * moving
