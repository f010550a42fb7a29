"""Each reward term on a small case computed by hand."""
import math

import numpy as np

from flycns_sim import rewards

HOME = np.array([0.1, 0.9, -1.8, -0.1, 0.9, -1.8, 0.1, 0.9, -1.8, -0.1, 0.9, -1.8])
MOVE = np.array([[0.5, 0.0, 0.0]])
IDLE = np.zeros((1, 3))


def test_tracking_terms_are_gaussian_in_the_error():
    v = np.array([[0.3, 0.1, 9.0]])
    assert math.isclose(rewards.tracking_lin_vel(MOVE, v, 0.25)[0], math.exp(-(0.04 + 0.01) / 0.25))
    gyro = np.array([[0.0, 0.0, 0.4]])
    cmd = np.array([[0.0, 0.0, 1.0]])
    assert math.isclose(rewards.tracking_ang_vel(cmd, gyro, 0.25)[0], math.exp(-0.36 / 0.25))


def test_base_motion_costs():
    assert rewards.lin_vel_z(np.array([[1.0, 2.0, 0.3]]))[0] == 0.3**2
    assert math.isclose(rewards.ang_vel_xy(np.array([[0.1, 0.2, 5.0]]))[0], 0.05)
    assert math.isclose(rewards.orientation(np.array([[0.1, -0.2, 0.97]]))[0], 0.05)


def test_stand_still_only_when_command_is_zero():
    q = (HOME + 0.1)[None]
    assert math.isclose(rewards.stand_still(IDLE, q, HOME, 0.01)[0], 1.2)
    assert rewards.stand_still(MOVE, q, HOME, 0.01)[0] == 0.0


def test_pose_weights_knees_a_tenth():
    q = HOME.copy()
    q[0] += 0.1  # abduction: weight 1
    q[2] += 1.0  # knee: weight 0.1
    assert math.isclose(rewards.pose(q[None], HOME)[0], math.exp(-(0.01 + 0.1)))


def test_termination_torques_energy_action_rate():
    assert rewards.termination(np.array([True, False])).tolist() == [1.0, 0.0]
    force = np.zeros((1, 12))
    force[0, :2] = [3.0, -4.0]
    assert math.isclose(rewards.torques(force)[0], 5.0 + 7.0)
    qvel = np.zeros((1, 12))
    qvel[0, :2] = [2.0, 1.0]
    assert math.isclose(rewards.energy(qvel, force)[0], 6.0 + 4.0)
    a, last = np.full((1, 12), 0.5), np.zeros((1, 12))
    assert math.isclose(rewards.action_rate(a, last)[0], 12 * 0.25)


def test_dof_pos_limits_counts_distance_outside_soft_range():
    lower, upper = np.full(12, -1.0), np.full(12, 1.0)
    q = np.zeros((1, 12))
    q[0, 0], q[0, 1] = -1.5, 1.2
    assert math.isclose(rewards.dof_pos_limits(q, lower, upper)[0], 0.5 + 0.2)


def test_feet_terms():
    feet_vel = np.zeros((1, 4, 3))
    feet_vel[0, 0] = [0.3, 0.4, 9.0]  # planar speed 0.5
    contact = np.array([[True, False, False, False]])
    assert math.isclose(rewards.feet_slip(MOVE, feet_vel, contact, 0.01)[0], 0.25)
    assert rewards.feet_slip(IDLE, feet_vel, contact, 0.01)[0] == 0.0

    feet_z = np.array([[0.04, 0.0, 0.0, 0.0]])
    assert math.isclose(rewards.feet_clearance(feet_vel, feet_z, 0.1)[0], 0.06 * math.sqrt(0.5))

    peak = np.array([[0.05, 0.2, 0.1, 0.1]])
    first = np.array([[True, True, False, False]])
    assert math.isclose(rewards.feet_height(MOVE, peak, first, 0.1, 0.01)[0], 0.25 + 1.0)

    air = np.array([[0.3, 0.05, 0.5, 0.0]])
    assert math.isclose(rewards.feet_air_time(MOVE, air, first, 0.1, 0.01)[0], 0.2 - 0.05)
    assert rewards.feet_air_time(IDLE, air, first, 0.1, 0.01)[0] == 0.0
