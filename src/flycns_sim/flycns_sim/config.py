"""Every constant of the Go1 joystick task, named in one place (values follow Playground's
Go1JoystickFlatTerrain default_config; the flags below it default to Playground's defaults)."""
from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class NoiseScales:
    """Half-widths of the uniform observation noise at noise_level 1.0."""

    linvel: float = 0.1
    gyro: float = 0.2
    gravity: float = 0.05
    joint_pos: float = 0.03
    joint_vel: float = 1.5


@dataclass(frozen=True)
class RewardScales:
    """Weights of the reward terms; total reward = clip(sum(scale * term) * ctrl_dt, 0, reward_clip)."""

    tracking_lin_vel: float = 1.0
    tracking_ang_vel: float = 0.5
    lin_vel_z: float = -0.5
    ang_vel_xy: float = -0.05
    orientation: float = -5.0
    dof_pos_limits: float = -1.0
    pose: float = 0.5
    termination: float = -1.0
    stand_still: float = -1.0
    torques: float = -0.0002
    action_rate: float = -0.01
    energy: float = -0.001
    feet_clearance: float = -2.0
    feet_height: float = -0.2
    feet_slip: float = -0.1
    feet_air_time: float = 0.1


@dataclass(frozen=True)
class PushConfig:
    """Playground's velocity kicks on the torso (a half-sine force pulse), off by default."""

    enable: bool = False
    velocity_kick: tuple[float, float] = (0.0, 3.0)  # m/s, drawn once per episode
    kick_durations: tuple[float, float] = (0.05, 0.2)  # s, drawn once per episode
    kick_wait_times: tuple[float, float] = (1.0, 3.0)  # s, drawn once per episode


@dataclass(frozen=True)
class DomainRandomizationConfig:
    """Playground's Go1 dynamics randomization, redrawn per episode here; off by default."""

    enable: bool = False
    floor_friction: tuple[float, float] = (0.4, 1.0)
    frictionloss_scale: tuple[float, float] = (0.9, 1.1)
    armature_scale: tuple[float, float] = (1.0, 1.05)
    torso_com_offset: float = 0.05  # m, each axis
    body_mass_scale: tuple[float, float] = (0.9, 1.1)
    torso_added_mass: tuple[float, float] = (-1.0, 1.0)  # kg
    qpos0_offset: float = 0.05  # rad, each leg joint


@dataclass(frozen=True)
class Go1EnvConfig:
    ctrl_dt: float = 0.02
    sim_dt: float = 0.004
    episode_length: int = 1000
    Kp: float = 35.0
    Kd: float = 0.5
    action_scale: float = 0.5  # joint targets = home + action_scale * action
    # Actions outside +-action_limit (and NaN) are clipped and counted. Playground's policies
    # are tanh-squashed, so +-1 removes nothing a trained policy produces.
    action_limit: float = 1.0
    soft_joint_pos_limit_factor: float = 0.95
    ccd_iterations: int = 20
    # Constraint solver (Newton) iterations and line-search iterations per substep. None keeps the
    # model's own values, 1 and 5 (Playground's Go1 XML, for speed): every substep stops after one
    # iteration. Walking, Newton reaches its tolerance in 2.7 iterations on average, at most 8, so
    # the held-out "solver converged" condition's 50 / 50 never binds: 50, 100 and 200 give the
    # same S bit for bit (docs/experiments.md, "Solver iterations").
    solver_iterations: int | None = None
    solver_ls_iterations: int | None = None

    noise_level: float = 1.0  # 1.0 = Playground's default, 0.0 = noise off
    noise_scales: NoiseScales = field(default_factory=NoiseScales)

    # False skips the reward terms (reward 0, no reward_terms): evaluation scores tracking, and
    # the terms are a third of a single environment's step.
    rewards: bool = True
    reward_scales: RewardScales = field(default_factory=RewardScales)
    tracking_sigma: float = 0.25
    max_foot_height: float = 0.1  # m
    reward_clip: float = 1e4
    # Playground gates stand_still, feet_slip, feet_height and feet_air_time on this |command| threshold.
    zero_command_norm: float = 0.01
    air_time_offset: float = 0.1  # s, feet_air_time rewards swings longer than this

    command_a: tuple[float, float, float] = (1.5, 0.8, 1.2)  # vx, vy, yaw-rate amplitudes
    command_b: tuple[float, float, float] = (0.9, 0.25, 0.5)  # P(new component is non-zero)
    command_keep_prob: float = 0.5  # P(a component keeps its value at a resample)
    command_resample_mean_s: float = 5.0  # mean of the exponential time between resamples
    # False freezes the generator: commands then come only from set_command (a ROS /cmd_vel,
    # the scripted evaluation schedule).
    resample_commands: bool = True

    reset_xy: float = 0.5  # m, +- uniform offset of the home position
    reset_yaw: float = 3.14  # rad, +- uniform heading (Playground's value)
    reset_base_vel: float = 0.5  # +- uniform base linear and angular velocity

    # An environment is declared unstable (reset and reported) beyond this |qvel|.
    unstable_qvel: float = 1000.0

    pushes: PushConfig = field(default_factory=PushConfig)
    domain_randomization: DomainRandomizationConfig = field(default_factory=DomainRandomizationConfig)

    @property
    def n_substeps(self) -> int:
        return int(round(self.ctrl_dt / self.sim_dt))
