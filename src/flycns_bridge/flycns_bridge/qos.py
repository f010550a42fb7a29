"""Named QoS profiles for the FlyCNS topics, including bandwidth-throttled ones.

Profile names, selectable per node (parameter `qos`) or per topic (`qos_overrides`):
  reliable            RELIABLE, KEEP_LAST(depth 64), VOLATILE  (default: lockstep needs every packet)
  best_effort         BEST_EFFORT, KEEP_LAST(depth 8)
  throttled_<BPS>     reliable, published through a Fast DDS flow controller that lets at most
                      BPS bytes per second onto the wire (e.g. throttled_20000)

`qos` sets the bus topics (the packet topics; a node also uses it for the data topics it wires,
except a throttle, which is the bus's: under one, the data topics are reliable); `qos_overrides`
sets any packet or data topic of the topic table, a throttle included. Slots, acks and
statistics are always reliable, and the viewer topics keep their own QoS, so overriding them is
refused.

A throttle is not expressible in rclpy QoS: Fast DDS reads it from an XML profile file named by
FASTRTPS_DEFAULT_PROFILES_FILE when the process creates its DDS participant, and its writers
must publish asynchronously. `throttle_env` writes that file for the throttled topics of one
process and returns the environment to start that process with (see docs/toolchain.md: the
profile name is the ROS topic name); `throttle_problem` tells a node whose environment lacks
the throttles it was given.
"""
from __future__ import annotations

import pathlib
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Mapping
from xml.sax.saxutils import escape

from .topics import BY_NAME, Kind, written_by

DEFAULT_PROFILE = "reliable"
# A period short enough that a 20 ms control step sees a smooth rate, long enough that one
# period's allowance still holds a whole packet plus RTPS overhead (docs/toolchain.md). The flow
# controller counts every delivery, and a packet goes to each of its readers (receiver, bus,
# recorder), so one period must hold several copies of a ~250-byte RTPS sample.
THROTTLE_PERIOD_MS = 100
MIN_BYTES_PER_PERIOD = 1000
_THROTTLED = re.compile(r"^throttled_(\d+)$")
OVERRIDABLE = (Kind.PACKET, Kind.DATA)  # the kinds a node wires with the profile it is given
PROFILES_ENV = "FASTRTPS_DEFAULT_PROFILES_FILE"  # Fast DDS 2.x ignores FASTDDS_DEFAULT_PROFILES_FILE
MODE_ENV = "RMW_FASTRTPS_PUBLICATION_MODE"
_NS = {"f": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}


@dataclass(frozen=True)
class ProfileSpec:
    name: str
    reliable: bool
    depth: int
    bytes_per_second: int | None = None  # set for throttled profiles

    @property
    def bytes_per_period(self) -> int | None:
        if self.bytes_per_second is None:
            return None
        return self.bytes_per_second * THROTTLE_PERIOD_MS // 1000


def parse_profile(name: str) -> ProfileSpec:
    """The spec of a named profile; ValueError names the accepted forms."""
    if name == "reliable":
        return ProfileSpec(name, reliable=True, depth=64)
    if name == "best_effort":
        return ProfileSpec(name, reliable=False, depth=8)
    match = _THROTTLED.match(name)
    if match:
        spec = ProfileSpec(name, reliable=True, depth=64, bytes_per_second=int(match.group(1)))
        if spec.bytes_per_period < MIN_BYTES_PER_PERIOD:
            raise ValueError(
                f"QoS profile {name!r}: {spec.bytes_per_period} B per {THROTTLE_PERIOD_MS} ms period "
                f"cannot carry one packet; use at least "
                f"throttled_{MIN_BYTES_PER_PERIOD * 1000 // THROTTLE_PERIOD_MS}"
            )
        return spec
    raise ValueError(
        f"unknown QoS profile {name!r}: use 'reliable', 'best_effort' or 'throttled_<bytes per second>'"
    )


def qos_profile(name: str):
    """The rclpy QoSProfile of a named profile (a throttle also needs `throttle_env`)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    spec = parse_profile(name)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=spec.depth,
        reliability=ReliabilityPolicy.RELIABLE if spec.reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.VOLATILE,
    )


def parse_overrides(text: str) -> dict[str, str]:
    """Per-topic profiles from "topic=profile,topic=profile"; ValueError for a malformed item, an
    unknown profile, or a topic the table does not have or that takes no override."""
    out: dict[str, str] = {}
    for item in filter(None, (part.strip() for part in text.split(","))):
        topic, sep, profile = item.partition("=")
        if not sep or not topic.startswith("/"):
            raise ValueError(f"QoS override {item!r} is not '/topic=profile'")
        _check_overridable(topic)
        parse_profile(profile)
        out[topic] = profile
    return out


def _check_overridable(topic: str) -> None:
    # An override that names no wired topic would be accepted and silently do nothing.
    entry = BY_NAME.get(topic)
    if entry is None:
        raise ValueError(f"QoS override for {topic}: no such topic in the topic table (flycns_bridge.topics)")
    if entry.kind not in OVERRIDABLE:
        kinds = " and ".join(k.value for k in OVERRIDABLE)
        raise ValueError(f"QoS override for {topic}: a {entry.kind.value} topic keeps its own QoS; "
                         f"only {kinds} topics take an override")


def topic_profile(topic: str, default: str, overrides: Mapping[str, str]) -> str:
    """The profile a node wires `topic` with under `qos` (`default`) and `qos_overrides`.

    A throttled default limits the bus, i.e. the packet topics; the data topics, the sim's
    local wiring, then stay reliable (an override may still throttle one). Slots, acks and
    statistics are always reliable."""
    kind = BY_NAME[topic].kind
    if kind in (Kind.CONTROL, Kind.STATS):
        return DEFAULT_PROFILE
    if topic in overrides:
        return overrides[topic]
    if kind is not Kind.PACKET and parse_profile(default).bytes_per_second:
        return DEFAULT_PROFILE
    return default


def written_profiles(node: str, default: str, overrides: Mapping[str, str]) -> dict[str, str]:
    """The profile of each topic node `node` (a topic-table name) writes that `qos` (`default`) or
    `qos_overrides` sets, as topic_profile wires it: what its Fast DDS profile file must carry."""
    wired = {t: topic_profile(t, default, overrides) for t in written_by(node) if BY_NAME[t].kind in OVERRIDABLE}
    return {t: p for t, p in wired.items() if t in overrides or parse_profile(p).bytes_per_second}


def provided_throttles(xml_path: str | pathlib.Path) -> dict[str, tuple[int, int]]:
    """(bytes per period, period ms) of each writer profile's flow controller in a Fast DDS file."""
    root = ET.parse(xml_path).getroot()
    controllers = {
        c.findtext("f:name", namespaces=_NS): (int(c.findtext("f:max_bytes_per_period", "0", _NS)),
                                               int(c.findtext("f:period_ms", "0", _NS)))
        for c in root.iterfind(".//f:flow_controller_descriptor", _NS)}
    return {w.get("profile_name"): controllers.get(w.findtext(".//f:flow_controller_name", namespaces=_NS))
            for w in root.iterfind("f:data_writer", _NS)}


def throttle_problem(profiles: Mapping[str, str], env: Mapping[str, str]) -> str | None:
    """Why the throttled ones of `profiles` are not in force in a process started with `env`
    (None when they are, or none is throttled)."""
    throttled = {t: parse_profile(p) for t, p in profiles.items() if parse_profile(p).bytes_per_second}
    if not throttled:
        return None
    path = env.get(PROFILES_ENV, "")
    try:
        provided = provided_throttles(path) if path and env.get(MODE_ENV) == "ASYNCHRONOUS" else {}
    except (OSError, ET.ParseError, ValueError):
        provided = {}
    missing = sorted(t for t, spec in throttled.items() if provided.get(t) != (spec.bytes_per_period,
                                                                                THROTTLE_PERIOD_MS))
    if not missing:
        return None
    asked = ", ".join(f"{t}={throttled[t].name}" for t in missing)
    return (f"QoS {asked} needs its Fast DDS flow controller set up before the node starts, and "
            f"{PROFILES_ENV}={path or '(unset)'} with {MODE_ENV}={env.get(MODE_ENV, '(unset)')} does not "
            f"provide it: give qos/qos_overrides on the command line (--ros-args -p qos:=...) or in a "
            f"--params-file under /**, where the node finds them before it starts, with {PROFILES_ENV} "
            f"unset; or start the graph with scripts/start_graph")


def fastdds_xml(throttled_topics: dict[str, str]) -> str:
    """A Fast DDS profiles document with one flow controller per throttled topic."""
    controllers, writers = [], []
    for i, (topic, profile) in enumerate(sorted(throttled_topics.items())):
        spec = parse_profile(profile)
        if spec.bytes_per_second is None:
            continue
        name = f"flycns_throttle_{i}"
        controllers.append(
            "        <flow_controller_descriptor>\n"
            f"          <name>{name}</name>\n"
            "          <scheduler>FIFO</scheduler>\n"
            f"          <max_bytes_per_period>{spec.bytes_per_period}</max_bytes_per_period>\n"
            f"          <period_ms>{THROTTLE_PERIOD_MS}</period_ms>\n"
            "        </flow_controller_descriptor>\n"
        )
        writers.append(
            f'  <data_writer profile_name="{escape(topic)}">\n'
            "    <qos>\n"
            "      <publishMode>\n"
            "        <kind>ASYNCHRONOUS</kind>\n"
            f"        <flow_controller_name>{name}</flow_controller_name>\n"
            "      </publishMode>\n"
            "    </qos>\n"
            "  </data_writer>\n"
        )
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        '<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">\n'
        '  <participant profile_name="flycns_participant" is_default_profile="true">\n'
        "    <rtps>\n"
        "      <flow_controller_descriptor_list>\n"
        + "".join(controllers)
        + "      </flow_controller_descriptor_list>\n"
        "    </rtps>\n"
        "  </participant>\n" + "".join(writers) + "</profiles>\n"
    )


def throttle_env(throttled_topics: dict[str, str], xml_path: str | pathlib.Path) -> dict[str, str]:
    """Write the XML for the throttled topics of one process; return the env vars it needs.

    Empty when no topic is throttled, so an unthrottled process keeps synchronous publishing.
    """
    throttled = {t: p for t, p in throttled_topics.items() if parse_profile(p).bytes_per_second}
    if not throttled:
        return {}
    path = pathlib.Path(xml_path)
    path.write_text(fastdds_xml(throttled))
    return {PROFILES_ENV: str(path), MODE_ENV: "ASYNCHRONOUS"}
