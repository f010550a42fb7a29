"""Sim node: one Go1 of the flycns_sim environment, playing the robot on the bus.

Publishes per control step /limb_i/state (local wiring to each limb), /body/state (to the
coordinator), /joint_states, /odom (ground truth) and /clock; applies /limb_i/command.
Commands come from the official generator, the scripted schedule, or /cmd_vel (clamped to the
trained range, with a warning). Timing follows the bus (/bus/slot, /bus/slot_sense):
  lockstep  state(0) on SENSE(0), then each step as soon as the four commands of the step are in;
  realtime  each SENSE(k) tick steps with the newest commands (a missing one counts as a miss).
Each finished episode's metrics (flycns_sim.evaluation.EpisodeRecorder, as in the in-process
evaluator) go to `result_path` (JSON) and its per-step trace to `trace_path` (npz).
"""
from __future__ import annotations

import json

import numpy as np
from flycns_msgs.msg import BusSlot, LimbCommand, SlotAck
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from visualization_msgs.msg import MarkerArray

from flycns_bridge import state_msgs
from flycns_bridge.files import atomic_write
from flycns_bridge.bus_spec import JOINTS_PER_LIMB, NUM_LIMBS
from flycns_bridge.node_common import BusReporter, Wiring, param, spin, stamp
from flycns_bridge.topics import (ARCHITECTURES, BODY_TOPIC, COMMAND_SOURCES, SENSE_SLOT_TOPIC, SLOT_TOPIC,
                                  limb_topic)
from flycns_sim import viewer
from flycns_sim.episode import EpisodeRecorder, episode_env
from flycns_sim.latency import SenseActClock
from flycns_sim.observation import split_observation


class SimNode(Node):
    def __init__(self) -> None:
        super().__init__("sim")
        self.source = param(self, "command_source", "official", " | ".join(COMMAND_SOURCES))
        if self.source not in COMMAND_SOURCES:
            raise ValueError(f"command_source {self.source!r} is not one of {COMMAND_SOURCES}")
        self.steps = int(param(self, "steps", 1000, "control steps per episode"))
        self.seed = int(param(self, "seed", 0, "environment seed"))
        noise = bool(param(self, "noise", True, "observation noise as in training (Playground default)"))
        self.realtime = param(self, "timing", "lockstep", "lockstep | realtime") == "realtime"
        self.result_path = param(self, "result_path", "", "JSON file for per-episode metrics")
        self.trace_path = param(self, "trace_path", "", "npz file for per-step traces")
        architecture = param(self, "architecture", "modular", "modular | central: who reads the states")
        if architecture not in ARCHITECTURES:
            raise ValueError(f"architecture {architecture!r} is not one of {ARCHITECTURES}")
        wiring = self.wiring = Wiring(self, "sim", architecture)
        self.env = episode_env(self.source, noise=noise, seed=self.seed)
        self.cmd_range = np.asarray(self.env.config.command_a, dtype=np.float64)

        self.pub_limb = [wiring.publisher(limb_topic(i, "state")) for i in range(NUM_LIMBS)]
        self.pub_body = wiring.publisher(BODY_TOPIC)
        self.pub_joints = self.create_publisher(JointState, "/joint_states", 10)
        self.pub_odom = self.create_publisher(Odometry, "/odom", 10)
        self.pub_clock = self.create_publisher(Clock, "/clock", 10)
        self.pub_markers = self.create_publisher(MarkerArray, viewer.MARKERS_TOPIC, 10)
        self.bus = BusReporter(wiring, SlotAck.ROLE_SIM)
        reject = self.bus.reject
        for i in range(NUM_LIMBS):  # the four limbs' commands (the central node's in the Central baseline)
            wiring.subscribe(limb_topic(i, "command"), lambda m, i=i: self.on_command(i, m), reject)
        for topic in (SLOT_TOPIC, SENSE_SLOT_TOPIC):
            wiring.subscribe(topic, self.on_slot, reject)
        self.create_subscription(Twist, "/cmd_vel", self.on_cmd_vel, 10)
        m = self.env.model
        self.joint_names = [m.joint(j).name for j in range(1, m.njnt)]
        self.robot_markers = viewer.RobotMarkers(m)

        self.episode: int | None = None
        self.t = 0
        self.actions = np.zeros((NUM_LIMBS, JOINTS_PER_LIMB), np.float32)
        self.have = np.zeros(NUM_LIMBS, dtype=bool)
        self.cmd_vel: np.ndarray | None = None
        self.recorder: EpisodeRecorder | None = None
        self.results: list[dict] = []
        self.traces: dict[str, np.ndarray] = {}
        self.latency = SenseActClock()
        self.misses = 0
        self.finished = False
        self.get_logger().info(f"sim ready: {self.source} commands, {self.steps} steps per episode, "
                               f"{'realtime' if self.realtime else 'lockstep'}")

    # -- bus slots -----------------------------------------------------------------------------
    def on_slot(self, slot: BusSlot) -> None:
        if not self.bus.takes(slot):
            return
        if slot.phase == BusSlot.PHASE_EPISODE_START:
            self.episode, self.t = int(slot.episode), 0
            self.recorder = EpisodeRecorder(self.env, self.source, episode=self.episode)
            self.have[:] = False
            self.actions[:] = 0.0
            self.wiring.when_ready(lambda: self.bus.ack_start(self.episode))
        elif slot.phase == BusSlot.PHASE_SENSE and slot.episode == self.episode:
            if slot.step == 0:
                self._publish_state()
            elif self.realtime and slot.step == self.t + 1 and self.t < self.steps:
                self.misses += int(NUM_LIMBS - self.have.sum())
                self._advance()
        elif slot.phase == BusSlot.PHASE_STOP:
            self._flush()
            self.finished = True

    # -- commands ------------------------------------------------------------------------------
    def on_command(self, limb: int, msg: LimbCommand) -> None:
        if self.t >= self.steps:
            return  # the episode is over; a realtime straggler
        if self.realtime and msg.episode == self.episode and msg.limb == limb and msg.step == self.t - 1:
            self.latency.command_in(msg.step, limb)  # late and unused, but the slow tail is what p99 is for
        if msg.episode != self.episode or msg.step != self.t or msg.limb != limb:
            self.wiring.log.warn("command", f"command for limb {msg.limb} episode {msg.episode} step {msg.step} "
                                            f"ignored (at limb {limb}, episode {self.episode}, step {self.t})")
            return
        self.actions[limb] = np.asarray(msg.action, np.float32)
        self.latency.command_in(self.t, limb)
        self.have[limb] = True
        if not self.realtime and self.have.all():
            self._advance()

    def on_cmd_vel(self, msg: Twist) -> None:
        if self.source != "cmd_vel":
            return
        wanted = np.array([msg.linear.x, msg.linear.y, msg.angular.z])
        clamped = np.clip(np.nan_to_num(wanted, nan=0.0), -self.cmd_range, self.cmd_range)
        if not np.array_equal(clamped, wanted):
            self.wiring.log.warn("cmd_vel", f"/cmd_vel {wanted.round(3).tolist()} outside the trained range "
                                            f"+-{self.cmd_range.tolist()}: using {clamped.round(3).tolist()}")
        self.cmd_vel = clamped

    # -- stepping ------------------------------------------------------------------------------
    def _advance(self) -> None:
        self.recorder.step(self.actions.reshape(1, -1))
        self.t += 1
        self.have[:] = False
        if self.t >= self.steps:
            self._finish_episode()
            return
        self._publish_state()

    def _publish_state(self) -> None:
        if self.source == "cmd_vel" and self.cmd_vel is not None:
            self.env.set_command(self.cmd_vel.reshape(1, 3))
        obs = self.recorder.observe(self.t)["state"]
        limb, glob = split_observation(obs[0])
        self.latency.state_out(self.t)  # before publishing, so that counts in sense->act
        body = state_msgs.fill_body_state(self.pub_body.new(episode=self.episode, step=self.t), glob)
        stamp(self, body.header)
        for i in range(NUM_LIMBS):
            msg = state_msgs.fill_limb_state(self.pub_limb[i].new(episode=self.episode, step=self.t, limb=i), limb[i])
            msg.header.stamp = body.header.stamp
            self.pub_limb[i].publish(msg, stamped=False)
        self.pub_body.publish(body, stamped=False)
        self.bus.ack(self.episode, self.t, BusSlot.PHASE_SENSE)
        self._publish_ground_truth()

    def _publish_ground_truth(self) -> None:
        # Observers only: skip the work while nobody listens (the control loop does not need it).
        if not any(p.get_subscription_count() for p in (self.pub_clock, self.pub_joints, self.pub_odom,
                                                        self.pub_markers)):
            return
        env = self.env
        qpos, qvel, linvel = env.qpos[0], env.qvel[0], self.recorder.base_linvel_local()
        now = viewer.sim_stamp(self.t, env.config.ctrl_dt)  # sim time, as on /clock
        self.pub_clock.publish(Clock(clock=now))
        self.pub_joints.publish(viewer.joint_state(self.joint_names, qpos, qvel, env.actuator_force[0], now))
        # the free joint's angular velocity is in the body frame
        self.pub_odom.publish(viewer.odometry(qpos, linvel, qvel[3:6], now))
        if self.pub_markers.get_subscription_count():
            velocity = np.array([linvel[0], linvel[1], qvel[5]])
            self.pub_markers.publish(viewer.marker_array(self.robot_markers, qpos, env.command[0], velocity, now))

    def _finish_episode(self) -> None:
        result = self.recorder.finish()
        result.update(episode=self.episode, command_source=self.source, steps=self.steps,
                      realtime=self.realtime, missed_commands=self.misses)
        result.update(self.latency.summary())
        self.results.append(result)
        for key, value in self.recorder.trace().items():
            self.traces[f"episode_{self.episode}/{key}"] = value
        self.misses = 0
        self.get_logger().info(f"episode {self.episode} done: S {result['S']:.3f}, "
                               f"{'fell' if not result['completed'] else 'no fall'}")
        self._flush()
        self.bus.ack(self.episode, self.t, BusSlot.PHASE_SENSE, episode_over=True)

    def _flush(self) -> None:
        # Write to a temporary name and rename, so a reader never sees half a file.
        if self.result_path:
            atomic_write(self.result_path, lambda f: f.write(json.dumps(self.results, indent=1).encode()))
        if self.trace_path and self.traces:
            atomic_write(self.trace_path, lambda f: np.savez(f, **self.traces))

    def close(self) -> None:
        # Stopped mid-episode (SIGINT, or the bus gave up): keep the steps it ran, marked partial.
        if self.recorder is not None and 0 < self.t < self.steps and not self._episode_recorded():
            result = self.recorder.finish()
            result.update(episode=self.episode, command_source=self.source, steps=self.t, partial=True,
                          realtime=self.realtime, missed_commands=self.misses)
            self.results.append(result)
            self._flush()
        self.env.close()

    def _episode_recorded(self) -> bool:
        return any(r["episode"] == self.episode for r in self.results)


def main(args: list[str] | None = None) -> int:
    return spin(SimNode, args, "sim")


if __name__ == "__main__":
    raise SystemExit(main())
