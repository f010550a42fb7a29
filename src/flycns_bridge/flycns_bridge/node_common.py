"""Small pieces every FlyCNS ROS node shares: parameters, QoS by name, stamps, acks, readiness.

Imported only by the ROS nodes (it needs rclpy); the logic they wrap lives in ROS-free modules.
"""
from __future__ import annotations

import sys
from typing import Any, Callable

import rclpy
from flycns_msgs.msg import BusSlot, SlotAck
from rclpy.node import Node

from . import qos as qos_names
from . import wire

# Slots reach only the nodes that act on them: every delivery costs a wake-up of a process.
SLOT_TOPIC = "/bus/slot"  # EPISODE_START, STOP: every node
SENSE_SLOT_TOPIC = "/bus/slot_sense"  # SENSE (a step opens; lockstep: step 0 only): the sim
DESCEND_SLOT_TOPIC = "/bus/slot_descend"  # DESCEND (realtime: ascending slot closed): the coordinator
ACT_SLOT_TOPIC = "/bus/slot_act"  # ACT (realtime: descending slot closed): the limbs
SLOT_TOPICS = (SLOT_TOPIC, SENSE_SLOT_TOPIC, DESCEND_SLOT_TOPIC, ACT_SLOT_TOPIC)
# BusSlot.PHASE_SENSE, PHASE_DESCEND, PHASE_ACT
_PHASE_TOPIC = {1: SENSE_SLOT_TOPIC, 3: DESCEND_SLOT_TOPIC, 4: ACT_SLOT_TOPIC}
# Acks go where someone acts on them: a limb that sent nothing tells the coordinator as well as
# the bus, and a coordinator that skipped a limb tells the limbs, so a receiver closes its own
# slot from the senders' reports, without waiting for the bus to relay them.
ACK_TOPIC = "/bus/ack"  # EPISODE_START (every node) and SENSE (the sim): the bus
ASCEND_ACK_TOPIC = "/bus/ack_ascend"  # ASCEND, a limb that sent no packet: the bus and the coordinator
DESCEND_ACK_TOPIC = "/bus/ack_descend"  # DESCEND, a coordinator that did not send to every limb: bus, limbs
ACK_TOPICS = (ACK_TOPIC, ASCEND_ACK_TOPIC, DESCEND_ACK_TOPIC)
_PHASE_ACK_TOPIC = {2: ASCEND_ACK_TOPIC, 3: DESCEND_ACK_TOPIC}  # BusSlot.PHASE_ASCEND, PHASE_DESCEND
STATS_TOPIC = "/bus/stats"


def slot_topic(phase: int) -> str:
    """The topic a slot of `phase` (a BusSlot.PHASE_* value) is published on."""
    return _PHASE_TOPIC.get(int(phase), SLOT_TOPIC)


def ack_topic(phase: int) -> str:
    """The topic an ack of `phase` (a BusSlot.PHASE_* value) is published on."""
    return _PHASE_ACK_TOPIC.get(int(phase), ACK_TOPIC)


def limb_topic(limb: int, leaf: str) -> str:
    """/limb_<i>/<leaf>: state, command, ascending, descending."""
    return f"/limb_{limb}/{leaf}"


def param(node: Node, name: str, default: Any, description: str = "") -> Any:
    """Declare a parameter and return its value, converted to the type of `default`.

    Dynamic typing lets `-p episodes:=3` (which YAML reads as an integer) set a string
    parameter; a value that does not convert raises ValueError naming the parameter.
    """
    from rcl_interfaces.msg import ParameterDescriptor

    value = node.declare_parameter(
        name, default, ParameterDescriptor(description=description, dynamic_typing=True)).value
    if isinstance(default, bool):
        if isinstance(value, str) and value.lower() in ("true", "false"):
            return value.lower() == "true"
        if not isinstance(value, bool):
            raise ValueError(f"parameter {name}={value!r} is not a boolean")
        return value
    try:
        return type(default)(value)
    except (TypeError, ValueError):
        raise ValueError(f"parameter {name}={value!r} is not a {type(default).__name__}") from None


class QosChooser:
    """QoS by name: the node's `qos` parameter, overridden per topic by `qos_overrides`."""

    def __init__(self, node: Node) -> None:
        self.default = param(node, "qos", qos_names.DEFAULT_PROFILE,
                             "QoS profile of the bus topics: reliable | best_effort | throttled_<B/s>")
        self.overrides = qos_names.parse_overrides(
            param(node, "qos_overrides", "", "per-topic profiles: /topic=profile,/topic=profile"))
        qos_names.parse_profile(self.default)

    def __call__(self, topic: str):
        return qos_names.qos_profile(self.overrides.get(topic, self.default))


RECORDER_SCOPES = ("none", "bus", "all")


def recorder_readers(node: Node) -> tuple[int, int]:
    """Extra readers a recorder adds, from the node's `recorder` parameter: (on the bus topics
    (packets, slots, acks, stats), on the other data topics (states, commands))."""
    scope = param(node, "recorder", "none", "a recorder reads: none | bus (the bus topics) | all (every topic)")
    if scope not in RECORDER_SCOPES:
        raise ValueError(f"parameter recorder={scope!r} is not one of {RECORDER_SCOPES}")
    return int(scope != "none"), int(scope == "all")


def control_qos():
    """Slots and acks must never be lost, whatever the data topics use."""
    return qos_names.qos_profile("reliable")


class FlatPublisher:
    """Publisher of a control-loop message as raw CDR (flycns_bridge.wire): same type on the wire,
    without rclpy's per-field conversion. `new()` gives a message to fill, `publish` stamps and sends it."""

    def __init__(self, node: Node, msg_type: Any, topic: str, qos) -> None:
        self.node, self.codec = node, wire.codec(msg_type)
        self.pub = node.create_publisher(msg_type, topic, qos)

    def new(self, **fields: Any):
        msg = self.codec.new()
        for name, value in fields.items():
            if not hasattr(msg, name):  # a typo would otherwise be dropped silently by serialize
                raise AttributeError(f"{self.codec.name} has no field {name!r}")
            setattr(msg, name, value)
        return msg

    def publish(self, msg, stamped: bool = True) -> None:
        if stamped:
            stamp(self.node, msg.header)
        self.pub.publish(self.codec.serialize(msg))

    def get_subscription_count(self) -> int:
        return self.pub.get_subscription_count()


def subscribe_flat(node: Node, msg_type: Any, topic: str, callback: Callable[[Any], None], qos,
                   on_malformed: Callable[[str], None]):
    """Subscribe to a control-loop topic as raw CDR; `callback` gets a wire message (the type's
    fields as attributes), `on_malformed` a description of bytes that do not decode."""
    codec = wire.codec(msg_type)

    def handle(raw: bytes) -> None:
        try:
            msg = codec.deserialize(raw)
        except wire.WireError as exc:
            on_malformed(f"malformed message on {topic}: {exc}")
            return
        callback(msg)

    return node.create_subscription(msg_type, topic, handle, qos, raw=True)


class BusReporter:
    """A node's link to one bus: which bus's slots it follows, and its acks (on /bus/ack, and on
    the topic of the phase it reports every step), with the bad packets it refused since the
    last one (the bus counts bad packets itself too).

    A node follows the bus whose EPISODE_START it heard first, for its whole life (it exits at
    that bus's STOP). Another bus on the same domain, a second graph started by mistake, can
    then neither reset this node nor count it as one of its own. An observer that attaches to a
    running graph (`joins_late`, e.g. scripts/record) follows the bus of the first slot it hears.
    """

    def __init__(self, node: Node, role: int, limb: int = 0, step_phase: int | None = None,
                 joins_late: bool = False) -> None:
        self.node, self.role, self.limb, self.joins_late = node, role, limb, joins_late
        self.pub = FlatPublisher(node, SlotAck, ACK_TOPIC, control_qos())
        # The phase this node reports every step, if its acks have a topic of their own.
        self.step_pub = self.pub if step_phase is None or ack_topic(step_phase) == ACK_TOPIC \
            else FlatPublisher(node, SlotAck, ack_topic(step_phase), control_qos())
        self._pubs = {ACK_TOPIC: self.pub}
        if step_phase is not None:
            self._pubs[ack_topic(step_phase)] = self.step_pub
        self.rejected = 0
        self.bus_id: int | None = None
        self.episode: int | None = None  # of the last EPISODE_START taken
        self.start_acked: int | None = None  # the episode whose EPISODE_START this node acked

    def new_episode(self, slot) -> bool:
        """Whether an EPISODE_START begins a new episode for this node. The bus repeats it until
        every node has answered: a node that has begun is not reset, and acks again if it had
        acked (its ack may have been lost)."""
        episode = int(slot.episode)
        if episode == self.episode:
            if self.start_acked == episode:
                self.ack_start(episode)
            return False
        self.episode = episode
        return True

    def ack_start(self, episode: int) -> None:
        self.start_acked = episode
        self.ack(episode, 0, BusSlot.PHASE_EPISODE_START)

    def same_bus(self, ack) -> bool:
        """Whether an ack another node sent is from a node of the bus this one follows."""
        return self.bus_id is not None and ack.bus_id == self.bus_id

    def follows(self, slot) -> bool:
        """Whether to act on `slot`; binds to its bus on the first EPISODE_START (any slot if joining late)."""
        if slot.bus_id == self.bus_id:
            return True
        if self.bus_id is None and (self.joins_late or slot.phase == BusSlot.PHASE_EPISODE_START):
            self.bus_id = int(slot.bus_id)
            return True
        if self.bus_id is not None:
            self.node.get_logger().warning(
                f"ignoring slots of bus {slot.bus_id:08x}: this node follows bus {self.bus_id:08x}",
                throttle_duration_sec=5.0)
        return False

    def reject(self, why: str) -> None:
        self.rejected += 1
        self.node.get_logger().warning(why, throttle_duration_sec=1.0)

    def ack(self, episode: int | None, step: int, phase: int, sent_mask: int = 0, refused_mask: int = 0,
            episode_over: bool = False) -> None:
        msg = self.pub.new(bus_id=self.bus_id or 0, role=self.role, limb=self.limb, episode=episode or 0,
                           step=int(step), phase=phase, sent_mask=sent_mask, refused_mask=refused_mask,
                           rejected=self.rejected, episode_over=episode_over)
        self.rejected = 0
        pub = self._pubs.get(ack_topic(phase))
        if pub is None:
            raise ValueError(f"this node reports phase {phase} on no topic of its own")
        pub.publish(msg)


def stamp(node: Node, header) -> None:
    header.stamp.sec, header.stamp.nanosec = divmod(node.get_clock().now().nanoseconds, 1_000_000_000)


def when_ready(node: Node, ready: Callable[[], bool], callback: Callable[[], None], period: float = 0.05) -> None:
    """Call `callback` once `ready()` holds: now, or by polling every `period` seconds."""
    if ready():
        callback()
        return

    def retry() -> None:
        node.destroy_timer(timer)
        when_ready(node, ready, callback, period)

    timer = node.create_timer(period, retry)


def when_matched(node: Node, readers: list[tuple[Any, int]], callback: Callable[[], None],
                 sources: list[tuple[Any, int]] = ()) -> None:
    """Call `callback` once each publisher has at least its number of matched subscriptions and
    each subscription in `sources` at least its number of matched publishers.

    Reliable but volatile topics drop what is published before a reader matches, so a node
    reports itself ready only when every reader that acts on it can hear it. Counts are lower
    bounds (anyone may listen in), so the node also waits until it hears its own sources: an
    extra reader cannot then stand in for the one that matters.
    """
    when_ready(node, lambda: all(pub.get_subscription_count() >= n for pub, n in readers)
               and all(sub.get_publisher_count() >= n for sub, n in sources), callback)


FINISH_POLL_S = 0.05


def spin(node_factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """Run a node with the events executor until it asks to stop or is interrupted.

    A node that cannot start (bad parameter, missing policy) raises from its constructor:
    the message is printed and the process exits with status 2, without a traceback.
    """
    rclpy.init(args=args)
    node = None
    try:
        try:
            node = node_factory()
        except Exception as exc:  # bad parameter, missing or corrupt policy, unusable folder
            print(f"[flycns] cannot start: {exc}", file=sys.stderr)
            return 2
        from rclpy.clock import Clock, ClockType
        from rclpy.experimental import EventsExecutor
        from rclpy.task import Future

        executor = EventsExecutor()
        executor.add_node(node)
        # The executor's own loop runs the callbacks; a Python loop around spin_once costs a few
        # per cent of a node's CPU in its checks. A slow timer watches for the node to finish.
        done = Future()

        def watch() -> None:
            if getattr(node, "finished", False) and not done.done():
                done.set_result(None)
                executor.wake()

        node.create_timer(FINISH_POLL_S, watch, clock=Clock(clock_type=ClockType.STEADY_TIME))  # sim time may stop
        while rclpy.ok() and not done.done():
            executor.spin_until_future_complete(done, 1.0)
        return int(getattr(node, "exit_code", 0)) if done.done() else 130
    except KeyboardInterrupt:
        return 130
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if close:
                close()
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
