"""The ROS side every FlyCNS node shares: parameters, its wiring to the topic table (QoS by name,
readiness), flat publishers and subscriptions, acks to the bus, and the spin loop.

Imported only by the ROS nodes (it needs rclpy); the logic they wrap lives in ROS-free modules.
"""
from __future__ import annotations

import contextlib
import faulthandler
import gc
import heapq
import importlib
import itertools
import os
import pathlib
import sys
import tempfile
import threading
import time
from types import SimpleNamespace
from typing import Any, Callable

import rclpy
from flycns_msgs.msg import BusSlot
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from . import auth, ros_args, topics, wire
from . import qos as qos_names
from .link_faults import LinkFault, parse_link_faults
from .topics import ACK_TOPIC, Kind, ack_topic

# Slots and acks steer the run, states and commands the robot: each carries a MAC over all its
# bytes (flycns_bridge.auth.sign_raw, checked by the subscriptions). Packets carry one over their
# freshness and logical content (auth.sign_packet, checked by flycns_bridge.admission). The bus's
# statistics are signed like slots, for the audit of a bag to tell the bus's count from a forged
# one (no node acts on them); the viewers' topics are for people, and ROS tools must be able to
# publish /cmd_vel.
SIGNED_WHOLE = (Kind.CONTROL, Kind.DATA)
Signer = Callable[[wire.FlatCodec, bytes, bytes | None], bytes]
SIGNERS: dict[Kind, Signer] = {Kind.CONTROL: auth.sign_raw, Kind.DATA: auth.sign_raw, Kind.STATS: auth.sign_raw,
                               Kind.PACKET: auth.sign_packet}
# /bus/stats: the steps a slow listener may lag before it loses one. A sample the transport drops
# is resent only after the reader answers a heartbeat (Fast DDS's periodic one comes every 3 s by
# default), so the writer must still hold it then: 1000 steps are 5 s of lockstep at 200 steps/s.
STATS_DEPTH = 1000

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
    """QoS by name: the node's `qos` parameter, overridden per topic by `qos_overrides`, as
    flycns_bridge.qos.topic_profile applies them."""

    def __init__(self, node: Node) -> None:
        self.default = param(node, "qos", qos_names.DEFAULT_PROFILE,
                             "QoS profile of the bus topics: reliable | best_effort | throttled_<B/s>")
        self.overrides = qos_names.parse_overrides(
            param(node, "qos_overrides", "", "per-topic profiles: /topic=profile,/topic=profile"))
        qos_names.parse_profile(self.default)

    def name(self, topic: str) -> str:
        return qos_names.topic_profile(topic, self.default, self.overrides)


class FlatPublisher:
    """Publisher of a control-loop message as raw CDR (flycns_bridge.wire): same type on the wire,
    without rclpy's per-field conversion. `new()` gives a message to fill, `publish` stamps and sends it,
    signed by `sign` (one of SIGNERS) under `key` if it has both."""

    def __init__(self, node: Node, msg_type: Any, topic: str, qos, key: bytes | None = None,
                 sign: Signer | None = None) -> None:
        self.node, self.codec, self.key, self.sign = node, wire.codec(msg_type), key, sign
        self.pub = node.create_publisher(msg_type, topic, qos)

    def new(self, **fields: Any) -> SimpleNamespace:
        msg = self.codec.new()
        for name, value in fields.items():
            if not hasattr(msg, name):  # a typo would otherwise be dropped silently by serialize
                raise AttributeError(f"{self.codec.name} has no field {name!r}")
            setattr(msg, name, value)
        return msg

    def publish(self, msg: SimpleNamespace, stamped: bool = True) -> None:
        if stamped:
            stamp(self.node, msg.header)
        self.pub.publish(self.encode(msg))

    def encode(self, msg: SimpleNamespace) -> bytes:
        """The bytes of `msg` as they go out: its CDR, signed on these very bytes (as a receiver
        checks them), so no field is converted a second time for the MAC."""
        raw = self.codec.serialize(msg)
        return raw if self.sign is None else self.sign(self.codec, raw, self.key)

    def get_subscription_count(self) -> int:
        return self.pub.get_subscription_count()


class FaultyPublisher:
    """A FlatPublisher behind a faulty link (flycns_bridge.link_faults): each message is lost or
    held for its delay by one background thread, in due order."""

    def __init__(self, pub: FlatPublisher, fault: LinkFault, seed: int) -> None:
        self.pub, self.fault, self.seed = pub, fault, seed
        self.new, self.get_subscription_count = pub.new, pub.get_subscription_count
        self.lost = 0
        self._due: list[tuple[float, int, bytes]] = []
        self._order = itertools.count()
        self._wake = threading.Condition()
        threading.Thread(target=self._deliver, daemon=True).start()

    def publish(self, msg: SimpleNamespace, stamped: bool = True) -> None:
        if stamped:
            stamp(self.pub.node, msg.header)
        hold = self.fault.fate(self.pub.pub.topic_name, self.seed, int(msg.episode), int(msg.step))
        if hold is None:
            self.lost += 1
            return
        data = self.pub.encode(msg)
        if hold <= 0.0:
            self.pub.pub.publish(data)
            return
        with self._wake:
            heapq.heappush(self._due, (time.monotonic() + hold, next(self._order), data))
            self._wake.notify()

    def _deliver(self) -> None:
        with self._wake:
            while True:
                while not self._due or self._due[0][0] > time.monotonic():
                    self._wake.wait(timeout=None if not self._due else self._due[0][0] - time.monotonic())
                _, _, data = heapq.heappop(self._due)
                self.pub.pub.publish(data)


class Throttled:
    """Warnings at most once per `period` seconds per key, each saying how many were held back.

    rclpy's own throttle (throttle_duration_sec) costs about 0.35 ms a call even when it prints
    nothing (timeit of get_logger().warning("x", throttle_duration_sec=1.0) in a bare rclpy node),
    so a flood of refused packets logged that way stalls the node.
    """

    def __init__(self, node: Node, period: float = 1.0) -> None:
        self.logger, self.period = node.get_logger(), period
        self._last: dict[str, tuple[float, int]] = {}  # key -> (when last printed, held back since)

    def warn(self, key: str, text: str) -> None:
        now = time.monotonic()
        last, held = self._last.get(key, (-self.period, 0))
        if now - last < self.period:
            self._last[key] = (last, held + 1)
            return
        self._last[key] = (now, 0)
        self.logger.warning(f"{text} (and {held} more since the last)" if held else text)


def bus_key(node: Node) -> bytes | None:
    """The run's packet key from the environment (flycns_bridge.auth); without one, a warning."""
    key = auth.key_from_env()
    if key is None:
        node.get_logger().warning(f"no bus key ({auth.KEY_ENV} or {auth.KEY_FILE_ENV}): packets are not "
                                  "authenticated, and any process on this domain can forge them")
    return key


def message_class(type_name: str) -> type:
    """The Python class of the ROS message type "package/msg/Name"."""
    package, _, name = type_name.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


class Wiring:
    """A node's place in the topic table (flycns_bridge.topics): its publishers and subscriptions,
    with the QoS the table and the node's parameters give, and when it may report ready.

    Reliable but volatile topics drop what is published before a reader matches, so a node is
    ready only when each of its publishers has matched as many readers as the table names for
    the graph (a recorder included). Counts are lower bounds (anyone may listen in), so it also
    waits until each of its subscriptions hears as many writers as the table names: an extra
    reader cannot then stand in for the one that matters.
    """

    def __init__(self, node: Node, name: str, architecture: str, recorder: str | None = None) -> None:
        self.node, self.name, self.architecture = node, name, architecture
        topics.graph_nodes(architecture)
        self.recorder = recorder if recorder is not None else param(
            node, "recorder", "none", "a recorder reads: none | bus (the bus topics) | all (every topic)")
        topics.recorded(self.recorder)  # a bad scope raises here, naming the accepted ones
        self.choose = QosChooser(node)
        # A throttle given without its Fast DDS profile would silently be plain reliable QoS.
        problem = qos_names.throttle_problem(
            qos_names.written_profiles(name, self.choose.default, self.choose.overrides), os.environ)
        if problem:
            raise ValueError(problem)
        self.log = Throttled(node)
        self.faults = parse_link_faults(param(node, "link_faults", "", "packet loss/delay in this node's sends, "
                                              "e.g. *=loss:0.1;delay_ms:5 (flycns_bridge.link_faults)"))
        self.fault_seed = int(param(node, "link_fault_seed", 0, "seed of the link-fault draws"))
        self.key = bus_key(node)
        self._writes: list[tuple[Any, str]] = []
        self._reads: list[tuple[Any, str]] = []
        self._was_ready = False  # before the first start every node of the table is waited for

    def profile(self, topic: str) -> qos_names.ProfileSpec:
        return qos_names.parse_profile(self.choose.name(topic))

    def qos(self, topic: str):
        profile = qos_names.qos_profile(self.profile(topic).name)
        if topics.BY_NAME[topic].kind is Kind.STATS:
            profile.depth = STATS_DEPTH
        return profile

    def publisher(self, topic: str) -> FlatPublisher:
        if self.name not in topics.BY_NAME[topic].writers:
            raise ValueError(f"the topic table names no writer {self.name!r} of {topic}")
        pub = FlatPublisher(self.node, message_class(topics.BY_NAME[topic].type), topic, self.qos(topic),
                            self.key, SIGNERS.get(topics.BY_NAME[topic].kind))
        if topic in self.faults:
            pub = FaultyPublisher(pub, self.faults[topic], self.fault_seed)
        self._writes.append((pub, topic))
        return pub

    def subscribe(self, topic: str, callback: Callable[[Any], None],
                  on_malformed: Callable[[str], None] | None = None, raw: bool = False):
        """A subscription to `topic`: `callback` gets the raw CDR bytes if `raw`, else a wire
        message (a message that does not decode goes to `on_malformed`)."""
        entry = topics.BY_NAME[topic]
        if self.name not in entry.readers and self.name != "recorder":
            raise ValueError(f"the topic table names no reader {self.name!r} of {topic}")
        handle = callback if raw else self.opener(topic, callback, on_malformed)
        sub = self.node.create_subscription(message_class(entry.type), topic, handle, self.qos(topic), raw=True)
        self._reads.append((sub, topic))
        return sub

    def opener(self, topic: str, callback: Callable[[Any], None],
               on_malformed: Callable[[str], None] | None = None) -> Callable[[bytes], None]:
        """What a subscription to `topic` does with the raw CDR it gets: the wire message (the
        type's fields as attributes) to `callback` if auth.open_signed takes it (with the run's
        key, for the kinds signed whole), else why not to `on_malformed`."""
        entry = topics.BY_NAME[topic]
        codec, key = wire.codec(message_class(entry.type)), self.key if entry.kind in SIGNED_WHOLE else None
        refuse = on_malformed or self._warn

        def handle(raw: bytes) -> None:
            try:
                msg = auth.open_signed(codec, raw, key)
            except wire.WireError as exc:
                refuse(f"malformed message on {topic}: {exc}")
            except auth.MacMismatch as exc:
                refuse(f"unauthenticated message on {topic}: {exc}")
            else:  # outside the try: the callback's own errors are no refusal
                callback(msg)

        return handle

    def _warn(self, why: str) -> None:
        self.log.warn("malformed", why)

    def ready(self) -> bool:
        """Every reader of this node's topics has matched, and every writer of the ones it reads.

        Once that has held, a node that has since left the ROS graph (a dead recorder, or in
        realtime a dead limb or coordinator: the bus runs the next episode without them) is no
        longer waited for, else no survivor would answer the next episode's start. A killed node
        whose DDS lease has not yet run out is still listed, and so are its endpoints."""
        if self._matched(frozenset()):
            self._was_ready = True
            return True
        return self._was_ready and self._matched(self.gone())

    def _matched(self, absent: frozenset[str]) -> bool:
        a, r = self.architecture, self.recorder
        return (all(pub.get_subscription_count() >= topics.readers(t, a, r, absent) for pub, t in self._writes)
                and all(sub.get_publisher_count() >= topics.writers(t, a, r, absent) for sub, t in self._reads))

    def gone(self) -> frozenset[str]:
        """The table's nodes of this graph that the ROS graph no longer lists."""
        listed = set(self.node.get_node_names())
        return frozenset(topics.table_nodes(self.architecture, self.recorder) - listed - {self.name})

    def when_ready(self, callback: Callable[[], None]) -> None:
        when_ready(self.node, self.ready, callback)


class BusReporter:
    """A node's link to one bus: which bus's slots it follows, and its acks (on /bus/ack, and on
    the topic of the phase it reports every step), with the bad packets it refused since the
    last one (the bus counts bad packets itself too).

    A node follows the bus whose EPISODE_START it heard first, for its whole life (it exits at
    that bus's STOP). Another bus on the same domain, a second graph started by mistake, can
    then neither reset this node nor count it as one of its own. An observer that attaches to a
    running graph (`joins_late`, e.g. scripts/record) follows the bus of the first slot it hears.
    """

    def __init__(self, wiring: Wiring, role: int, limb: int = 0, step_phase: int | None = None,
                 joins_late: bool = False) -> None:
        self.node, self.role, self.limb, self.joins_late = wiring.node, role, limb, joins_late
        self.log = wiring.log
        self.pub = wiring.publisher(ACK_TOPIC)
        # The phase this node reports every step, if its acks have a topic of their own.
        self.step_pub = self.pub if step_phase is None or ack_topic(step_phase) == ACK_TOPIC \
            else wiring.publisher(ack_topic(step_phase))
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
            self.log.warn("other bus", f"ignoring slots of bus {slot.bus_id:08x}: this node follows bus "
                                       f"{self.bus_id:08x}")
        return False

    def takes(self, slot) -> bool:
        """Whether to act on `slot`: it is the followed bus's, and an EPISODE_START begins a new episode."""
        if not self.follows(slot):
            return False
        return slot.phase != BusSlot.PHASE_EPISODE_START or self.new_episode(slot)

    def reject(self, why: str) -> None:
        self.rejected += 1
        self.log.warn("rejected", why)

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


FINISH_POLL_S = 0.05


def command_line_parameters(args: list[str] | None = None) -> dict[str, Any]:
    """The parameters this process's command line (`args`, else sys.argv) gives every node."""
    return ros_args.cli_parameters(sys.argv if args is None else args)


def prepare_throttle(graph_name: str, args: list[str] | None = None) -> pathlib.Path | None:
    """Write the Fast DDS profile file of the throttled topics node `graph_name` (its name in the
    topic table) is given on the command line, and point this process at it; the file, if any.

    Fast DDS reads the file when the process creates its participant, i.e. its first node, so
    this must run before that. A file already named in the environment (scripts/start_graph
    writes one per node) is left as it is; the node checks either against its parameters."""
    if qos_names.PROFILES_ENV in os.environ:
        return None
    cli = command_line_parameters(args)
    try:
        profiles = qos_names.written_profiles(graph_name, str(cli.get("qos", qos_names.DEFAULT_PROFILE)),
                                              qos_names.parse_overrides(str(cli.get("qos_overrides", ""))))
    except ValueError:
        return None  # the node refuses the value, naming its parameter, once it declares it
    if not any(qos_names.parse_profile(p).bytes_per_second for p in profiles.values()):
        return None  # an unthrottled process keeps synchronous publishing
    fd, name = tempfile.mkstemp(prefix=f"flycns_fastdds_{graph_name}_", suffix=".xml")
    os.close(fd)
    os.environ.update(qos_names.throttle_env(profiles, name))
    return pathlib.Path(name)


def spin(node_factory: Callable[[], Node], args: list[str] | None = None, graph_name: str | None = None) -> int:
    """Run a node with the events executor until it asks to stop or is interrupted.

    `graph_name`, the node's name in the topic table, lets a throttled `qos` given on the command
    line take effect (prepare_throttle). A node that cannot start (bad parameter, missing policy)
    raises from its constructor: the message is printed and the process exits with status 2,
    without a traceback.
    """
    # A crash in a C extension (rclpy's executor, MuJoCo, torch) then leaves every thread's Python
    # stack in the node's log, which the launcher quotes when it reports the node's death.
    faulthandler.enable()
    # Every step of the clean-up runs, in reverse, even if an earlier one raises: a node whose
    # close() fails is still destroyed, rclpy still shut down, its profile file still removed.
    with contextlib.ExitStack() as cleanup:
        try:
            return _start_and_spin(node_factory, args, graph_name, cleanup)
        except (KeyboardInterrupt, ExternalShutdownException):  # SIGINT, or SIGTERM through rclpy's handler
            return 130


def _shutdown() -> None:
    if rclpy.ok():  # a signal handler may have shut rclpy down already
        rclpy.shutdown()


def _start_and_spin(node_factory: Callable[[], Node], args: list[str] | None, graph_name: str | None,
                    cleanup: contextlib.ExitStack) -> int:
    profiles_file = prepare_throttle(graph_name, args) if graph_name else None
    if profiles_file is not None:
        cleanup.callback(profiles_file.unlink, missing_ok=True)
    rclpy.init(args=args)
    cleanup.callback(_shutdown)
    try:
        node = node_factory()
    except Exception as exc:  # bad parameter, missing or corrupt policy, unusable folder
        if not rclpy.ok():  # a signal during start-up, not a reason the node cannot start
            return 130
        print(f"[flycns] cannot start: {exc}", file=sys.stderr)
        return 2
    cleanup.callback(node.destroy_node)
    if getattr(node, "close", None):
        cleanup.callback(node.close)
    from rclpy.clock import Clock, ClockType
    from rclpy.experimental import EventsExecutor
    from rclpy.task import Future

    executor = EventsExecutor()
    executor.add_node(node)
    # The policy, torch and rclpy leave some 10^5 long-lived objects that the cyclic collector
    # would otherwise rescan at each full collection the control loop's small allocations
    # trigger (a few per cent of a limb's CPU under perf): move them out of its reach.
    gc.freeze()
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
