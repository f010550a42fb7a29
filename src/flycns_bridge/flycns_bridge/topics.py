"""Every topic of the FlyCNS graph in one table: its message type, its writers and its readers.

The nodes' topic names, the readers each node waits to match before it reports ready, the
writers the bus must hear before it starts, what a recorder records and which topics a node
writes (so only its own writers are throttled) are all read from this table.

Writers and readers are node names: "bus", "sim", "limb_0".."limb_3", "coordinator" (modular
graph), "central" (Central baseline), "recorder". A name that is not in a graph's architecture
drops out, so one row serves both architectures. A recorder reads what its scope covers.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from .bus_spec import NUM_LIMBS, Direction, Phase

LIMBS = tuple(f"limb_{i}" for i in range(NUM_LIMBS))
ARCHITECTURES = ("modular", "central")
# The other choices of a graph, defined once for the nodes, scripts/start_graph and the launch file.
TIMINGS = ("lockstep", "realtime")
COMMAND_SOURCES = ("official", "scripted", "cmd_vel")  # what drives the sim's velocity command
RECORDER_SCOPES = ("none", "bus", "all")
_NODES = {"modular": ("sim", *LIMBS, "coordinator"), "central": ("sim", "central")}
_ANY_NODE = ("sim", *LIMBS, "coordinator", "central")


class Kind(Enum):
    CONTROL = "control"  # slots and acks: always reliable, whatever the data topics use
    PACKET = "packet"  # the eight bus topics, metered by the bus
    STATS = "stats"
    DATA = "data"  # local wiring between the sim and the controllers
    VIEW = "view"  # for people and tools: joint states, odometry, clock, velocity commands


BUS_KINDS = (Kind.CONTROL, Kind.PACKET, Kind.STATS)  # what a bus-scope recorder (and an audit) needs


@dataclass(frozen=True)
class Topic:
    name: str
    type: str  # package/msg/Name
    writers: tuple[str, ...]
    readers: tuple[str, ...]
    kind: Kind


def limb_topic(limb: int, leaf: str) -> str:
    """/limb_<i>/<leaf>: state, command, ascending, descending."""
    return f"/limb_{limb}/{leaf}"


def packet_topic(direction: Direction, limb: int) -> str:
    return limb_topic(limb, "ascending" if direction == Direction.ASCENDING else "descending")


# Slots reach only the nodes that act on them: every delivery wakes a process.
SLOT_TOPIC = "/bus/slot"  # EPISODE_START, STOP: every node
SENSE_SLOT_TOPIC = "/bus/slot_sense"  # SENSE (a step opens; lockstep: step 0 only): the sim
DESCEND_SLOT_TOPIC = "/bus/slot_descend"  # DESCEND (realtime: ascending slot closed): the coordinator
ACT_SLOT_TOPIC = "/bus/slot_act"  # ACT (realtime: descending slot closed): the limbs
# Acks go where someone acts on them: a limb that sent nothing tells the coordinator as well as
# the bus, and a coordinator that skipped a limb tells the limbs, so a receiver closes its own
# slot from the senders' reports without waiting for the bus to relay them.
ACK_TOPIC = "/bus/ack"  # EPISODE_START (every node) and SENSE (the sim): the bus
ASCEND_ACK_TOPIC = "/bus/ack_ascend"  # ASCEND, a limb that sent no packet: the bus and the coordinator
DESCEND_ACK_TOPIC = "/bus/ack_descend"  # DESCEND, a coordinator that did not send to every limb
STATS_TOPIC = "/bus/stats"
BODY_TOPIC = "/body/state"

_SLOT, _ACK, _PACKET = "flycns_msgs/msg/BusSlot", "flycns_msgs/msg/SlotAck", "flycns_msgs/msg/BusPacket"
TOPICS: tuple[Topic, ...] = (
    Topic(SLOT_TOPIC, _SLOT, ("bus",), _ANY_NODE, Kind.CONTROL),
    Topic(SENSE_SLOT_TOPIC, _SLOT, ("bus",), ("sim",), Kind.CONTROL),
    Topic(DESCEND_SLOT_TOPIC, _SLOT, ("bus",), ("coordinator",), Kind.CONTROL),
    Topic(ACT_SLOT_TOPIC, _SLOT, ("bus",), LIMBS, Kind.CONTROL),
    Topic(ACK_TOPIC, _ACK, (*_ANY_NODE, "recorder"), ("bus",), Kind.CONTROL),
    Topic(ASCEND_ACK_TOPIC, _ACK, LIMBS, ("bus", "coordinator"), Kind.CONTROL),
    Topic(DESCEND_ACK_TOPIC, _ACK, ("coordinator",), ("bus", *LIMBS), Kind.CONTROL),
    Topic(STATS_TOPIC, "flycns_msgs/msg/BusStats", ("bus",), (), Kind.STATS),
    *(Topic(limb_topic(i, "ascending"), _PACKET, (LIMBS[i],), ("bus", "coordinator"), Kind.PACKET)
      for i in range(NUM_LIMBS)),
    *(Topic(limb_topic(i, "descending"), _PACKET, ("coordinator",), ("bus", LIMBS[i]), Kind.PACKET)
      for i in range(NUM_LIMBS)),
    *(Topic(limb_topic(i, "state"), "flycns_msgs/msg/LimbState", ("sim",), (LIMBS[i], "central"), Kind.DATA)
      for i in range(NUM_LIMBS)),
    *(Topic(limb_topic(i, "command"), "flycns_msgs/msg/LimbCommand", (LIMBS[i], "central"), ("sim",), Kind.DATA)
      for i in range(NUM_LIMBS)),
    Topic(BODY_TOPIC, "flycns_msgs/msg/BodyState", ("sim",), ("coordinator", "central"), Kind.DATA),
    Topic("/joint_states", "sensor_msgs/msg/JointState", ("sim",), (), Kind.VIEW),
    Topic("/odom", "nav_msgs/msg/Odometry", ("sim",), (), Kind.VIEW),
    Topic("/clock", "rosgraph_msgs/msg/Clock", ("sim",), (), Kind.VIEW),
    Topic("/viewer/markers", "visualization_msgs/msg/MarkerArray", ("sim",), (), Kind.VIEW),  # flycns_sim.viewer
    Topic("/cmd_vel", "geometry_msgs/msg/Twist", (), ("sim",), Kind.VIEW),
)
BY_NAME = {t.name: t for t in TOPICS}
SLOT_TOPICS = tuple(t.name for t in TOPICS if t.type == _SLOT)
ACK_TOPICS = tuple(t.name for t in TOPICS if t.type == _ACK)
CONTROL_TOPICS = frozenset(t.name for t in TOPICS if t.kind == Kind.CONTROL)
PACKET_TOPICS = tuple(t.name for t in TOPICS if t.kind == Kind.PACKET)
PACKET_CHANNELS = {packet_topic(d, i): (d, i) for d in Direction for i in range(NUM_LIMBS)}  # topic -> channel
_PHASE_SLOT = {Phase.SENSE: SENSE_SLOT_TOPIC, Phase.DESCEND: DESCEND_SLOT_TOPIC, Phase.ACT: ACT_SLOT_TOPIC}
_PHASE_ACK = {Phase.ASCEND: ASCEND_ACK_TOPIC, Phase.DESCEND: DESCEND_ACK_TOPIC}


def slot_topic(phase: int) -> str:
    """The topic a slot of `phase` (a BusSlot.PHASE_* value) is published on."""
    return _PHASE_SLOT.get(Phase(phase), SLOT_TOPIC)


def ack_topic(phase: int) -> str:
    """The topic an ack of `phase` (a BusSlot.PHASE_* value) is published on."""
    return _PHASE_ACK.get(Phase(phase), ACK_TOPIC)


def graph_nodes(architecture: str) -> tuple[str, ...]:
    """The nodes a graph of `architecture` runs besides the bus (and a recorder)."""
    if architecture not in _NODES:
        raise ValueError(f"architecture {architecture!r} is not one of {ARCHITECTURES}")
    return _NODES[architecture]


def _check_scope(recorder: str) -> None:
    if recorder not in RECORDER_SCOPES:
        raise ValueError(f"recorder scope {recorder!r} is not one of {RECORDER_SCOPES}")


def recorded(recorder: str) -> tuple[Topic, ...]:
    """The topics a recorder of scope `recorder` ("none", "bus" or "all") records."""
    _check_scope(recorder)
    if recorder == "none":
        return ()
    return tuple(t for t in TOPICS if recorder == "all" or t.kind in BUS_KINDS)


def table_nodes(architecture: str, recorder: str = "none", absent: frozenset[str] = frozenset()) -> set[str]:
    """Every node the table names for a graph of `architecture` (a recorder of scope `recorder`),
    less those named in `absent`."""
    _check_scope(recorder)
    return {"bus", *graph_nodes(architecture), *(("recorder",) if recorder != "none" else ())} - absent


def readers(topic: str, architecture: str, recorder: str = "none", absent: frozenset[str] = frozenset()) -> int:
    """How many of the graph's nodes read `topic`, a recorder of scope `recorder` included;
    the nodes named in `absent` (gone from a running graph) drop out."""
    t = BY_NAME[topic]
    present = table_nodes(architecture, recorder, absent)
    count = sum(name in present for name in t.readers)
    return count + int("recorder" in present and t in recorded(recorder))


def writers(topic: str, architecture: str, recorder: str = "none", absent: frozenset[str] = frozenset()) -> int:
    """How many of the graph's nodes write `topic`, less those named in `absent`."""
    present = table_nodes(architecture, recorder, absent)
    return sum(name in present for name in BY_NAME[topic].writers)


def written_by(node: str) -> set[str]:
    """The topics node `node` writes, in any architecture."""
    return {t.name for t in TOPICS if node in t.writers}
