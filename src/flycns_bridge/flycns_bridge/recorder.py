"""Recorder node: the bus topics (or all FlyCNS topics) into a rosbag2-compatible MCAP bag.

Raw subscriptions hand over the CDR bytes as they crossed DDS, and those bytes go into the bag
unchanged. The recorder joins the bus handshake (it acks EPISODE_START once all its readers are
matched), so a run does not start before it can hear everything. SIGINT or the bus's STOP slot
closes the bag cleanly; if the process is killed instead, every flushed chunk stays readable.
"""
from __future__ import annotations

import time

from flycns_msgs.msg import BodyState, BusPacket, BusSlot, BusStats, LimbCommand, LimbState, SlotAck
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from . import qos as qos_names
from .bag import BagWriter, qos_yaml
from .bus_spec import NUM_LIMBS
from .node_common import (
    ACK_TOPICS,
    SLOT_TOPIC,
    SLOT_TOPICS,
    STATS_TOPIC,
    BusReporter,
    QosChooser,
    control_qos,
    limb_topic,
    param,
    spin,
    when_ready,
)

FLUSH_PERIOD_S = 1.0


def bus_topics() -> dict[str, type]:
    """The bus traffic and its control: what an audit needs."""
    topics: dict[str, type] = {STATS_TOPIC: BusStats, **{t: SlotAck for t in ACK_TOPICS},
                               **{t: BusSlot for t in SLOT_TOPICS}}
    for i in range(NUM_LIMBS):
        topics[limb_topic(i, "ascending")] = BusPacket
        topics[limb_topic(i, "descending")] = BusPacket
    return topics


def all_topics() -> dict[str, type]:
    topics = bus_topics()
    for i in range(NUM_LIMBS):
        topics[limb_topic(i, "state")] = LimbState
        topics[limb_topic(i, "command")] = LimbCommand
    topics.update({"/body/state": BodyState, "/joint_states": JointState, "/odom": Odometry,
                   "/clock": Clock, "/cmd_vel": Twist})
    return topics


def _type_name(cls: type) -> str:
    module = cls.__module__.split(".")[0]
    return f"{module}/msg/{cls.__name__}"


class RecorderNode(Node):
    def __init__(self) -> None:
        super().__init__("recorder")
        folder = param(self, "bag", "", "bag folder to create (must not exist or be empty)")
        if not folder:
            raise ValueError("parameter 'bag' (the output folder) is required")
        everything = bool(param(self, "all", False, "record every FlyCNS topic, not only the bus"))
        self.handshake = bool(param(self, "handshake", True, "join the bus start handshake"))
        self.modular = param(self, "architecture", "modular", "modular | central: which writers to wait for") == "modular"
        choose = QosChooser(self)
        self.bag = BagWriter(folder)
        self.subs = []
        for topic, cls in (all_topics() if everything else bus_topics()).items():
            control = topic in (*SLOT_TOPICS, *ACK_TOPICS)
            profile = "reliable" if control else choose.overrides.get(topic, choose.default)
            spec = qos_names.parse_profile(profile)
            self.bag.add_topic(topic, _type_name(cls), qos_yaml(spec.reliable, spec.depth))
            qos = control_qos() if control else choose(topic)
            self.subs.append(self.create_subscription(
                cls, topic, lambda raw, t=topic: self.bag.write(t, raw, time.time_ns()), qos, raw=True))
        self.create_subscription(BusSlot, SLOT_TOPIC, self.on_slot, control_qos())
        self.bus = BusReporter(self, SlotAck.ROLE_RECORDER, joins_late=not self.handshake)
        self.create_timer(FLUSH_PERIOD_S, self.bag.flush)
        self.finished = False
        self.get_logger().info(f"recording {len(self.subs)} topics into {self.bag.folder}")

    def on_slot(self, slot: BusSlot) -> None:
        if not self.bus.follows(slot):
            return
        if slot.phase == BusSlot.PHASE_EPISODE_START and self.handshake and self.bus.new_episode(slot):
            self._ack_when_hearing(slot)
        elif slot.phase == BusSlot.PHASE_STOP:
            # The stats of the last step and the STOP slot itself are in; let stragglers land.
            self.create_timer(0.2, self._done)

    def _ack_when_hearing(self, slot: BusSlot) -> None:
        when_ready(self, self._hearing, lambda: self.bus.ack_start(int(slot.episode)))

    def _hearing(self) -> bool:
        """Every topic that must have a writer in this architecture has a matched one."""
        return all(s.get_publisher_count() > 0 for s in self.subs
                   if s.topic_name == STATS_TOPIC
                   or (self.modular and s.topic_name.endswith(("ascending", "descending"))))

    def _done(self) -> None:
        self.finished = True

    def close(self) -> None:
        self.bag.close()
        self.get_logger().info(f"bag closed: {self.bag.message_count} messages in {self.bag.folder}")


def main(args: list[str] | None = None) -> int:
    return spin(RecorderNode, args)


if __name__ == "__main__":
    raise SystemExit(main())
