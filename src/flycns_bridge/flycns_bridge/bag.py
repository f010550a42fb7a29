"""rosbag2-compatible MCAP bags: a folder with `<name>_0.mcap` and `metadata.yaml` (version 9).

Written from raw serialized (CDR) messages, so what is stored is byte for byte what crossed DDS.
The writer keeps chunks small and rewrites metadata.yaml as it goes, so a killed recorder
leaves a bag whose complete chunks can still be read (`read_messages` reports a truncated tail
instead of failing). ROS-free: schemas come from the .msg files found on AMENT_PREFIX_PATH.
"""
from __future__ import annotations

import os
import pathlib
import re
from dataclasses import dataclass, field
from typing import Iterator

from mcap.writer import CompressionType, Writer

from .files import atomic_write

BAG_VERSION = 9
_BUILTIN = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
            "uint32", "int64", "uint64", "string", "wstring"}
_SEPARATOR = "=" * 80 + "\n"


class BagError(RuntimeError):
    """A bag folder that cannot be read, with the reason."""


def _msg_file(type_name: str) -> pathlib.Path:
    pkg, _, name = type_name.partition("/msg/")
    for prefix in filter(None, os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)):
        path = pathlib.Path(prefix) / "share" / pkg / "msg" / f"{name}.msg"
        if path.is_file():
            return path
    raise BagError(f"no definition of {type_name} on AMENT_PREFIX_PATH (source the workspace env)")


def message_definition(type_name: str) -> str:
    """The ros2msg schema text of a type: its .msg file, then each nested type's, as rosbag2 stores it."""
    pkg = type_name.partition("/msg/")[0]
    main = _msg_file(type_name).read_text()
    seen: list[str] = []

    def nested(text: str, package: str) -> None:
        for line in text.splitlines():
            parts = line.split("#", 1)[0].split()
            if len(parts) < 2 or "=" in parts[1]:  # blank, comment or constant
                continue
            field_type = re.sub(r"\[.*?\]$", "", parts[0])
            if field_type in _BUILTIN or re.match(r"^(string|wstring)<=\d+$", field_type):
                continue
            full = field_type.replace("/", "/msg/") if "/" in field_type else f"{package}/msg/{field_type}"
            if full not in seen:
                seen.append(full)
                nested(_msg_file(full).read_text(), full.partition("/msg/")[0])

    nested(main, pkg)
    return main + "".join(f"{_SEPARATOR}MSG: {t.replace('/msg/', '/')}\n{_msg_file(t).read_text()}" for t in seen)


@dataclass
class _Topic:
    name: str
    type: str
    qos: str
    channel: int
    count: int = 0


@dataclass
class BagWriter:
    """Append raw CDR messages to a new bag folder; `close` (or a crash) leaves it readable."""

    folder: pathlib.Path
    chunk_size: int = 64 * 1024
    topics: dict[str, _Topic] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.folder = pathlib.Path(self.folder)
        if self.folder.exists() and any(self.folder.iterdir()):
            raise BagError(f"{self.folder}: exists and is not empty; refusing to overwrite a bag")
        self.folder.mkdir(parents=True, exist_ok=True)
        self.file_name = f"{self.folder.name}_0.mcap"
        self._stream = open(self.folder / self.file_name, "wb")
        self._writer = Writer(self._stream, chunk_size=self.chunk_size, compression=CompressionType.NONE)
        self._writer.start(profile="ros2", library="flycns_bridge")
        self._schemas: dict[str, int] = {}
        self.first_ns: int | None = None
        self.last_ns = 0
        self.closed = False
        self.write_metadata()

    def add_topic(self, name: str, type_name: str, qos_yaml: str = "") -> None:
        if name in self.topics:
            return
        if type_name not in self._schemas:
            self._schemas[type_name] = self._writer.register_schema(
                name=type_name, encoding="ros2msg",
                data=message_definition(type_name).encode())
        channel = self._writer.register_channel(
            topic=name, message_encoding="cdr", schema_id=self._schemas[type_name],
            metadata={"offered_qos_profiles": qos_yaml})
        self.topics[name] = _Topic(name, type_name, qos_yaml, channel)

    def write(self, topic: str, raw: bytes, log_time_ns: int) -> None:
        t = self.topics[topic]
        self._writer.add_message(channel_id=t.channel, log_time=log_time_ns, data=bytes(raw),
                                 publish_time=log_time_ns, sequence=t.count)
        t.count += 1
        self.first_ns = log_time_ns if self.first_ns is None else min(self.first_ns, log_time_ns)
        self.last_ns = max(self.last_ns, log_time_ns)

    def flush(self) -> None:
        """Make everything written so far durable (the open chunk is closed first)."""
        self._writer.flush()  # closes the open chunk
        self._stream.flush()
        os.fsync(self._stream.fileno())
        self.write_metadata()

    def close(self) -> None:
        if self.closed:
            return
        self._writer.finish()
        self._stream.close()
        self.closed = True
        self.write_metadata()

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.topics.values())

    def write_metadata(self) -> None:
        start = self.first_ns or 0
        duration = max(self.last_ns - start, 0)
        topics = "".join(
            "    - topic_metadata:\n"
            f"        name: {t.name}\n"
            f"        type: {t.type}\n"
            "        serialization_format: cdr\n"
            f"        offered_qos_profiles: {_yaml_block(t.qos, 10)}\n"
            "        type_description_hash: \"\"\n"
            f"      message_count: {t.count}\n"
            for t in self.topics.values()
        ) or "    []\n"
        text = (
            "rosbag2_bagfile_information:\n"
            f"  version: {BAG_VERSION}\n"
            "  storage_identifier: mcap\n"
            f"  duration:\n    nanoseconds: {duration}\n"
            f"  starting_time:\n    nanoseconds_since_epoch: {start}\n"
            f"  message_count: {self.message_count}\n"
            f"  topics_with_message_count:\n{topics}"
            "  compression_format: \"\"\n"
            "  compression_mode: \"\"\n"
            f"  relative_file_paths:\n    - {self.file_name}\n"
            "  files:\n"
            f"    - path: {self.file_name}\n"
            f"      starting_time:\n        nanoseconds_since_epoch: {start}\n"
            f"      duration:\n        nanoseconds: {duration}\n"
            f"      message_count: {self.message_count}\n"
            "  custom_data: ~\n"
            "  ros_distro: jazzy\n"
        )
        atomic_write(self.folder / "metadata.yaml", lambda f: f.write(text.encode()))


def _yaml_block(text: str, indent: int) -> str:
    if not text:
        return "\"\""
    pad = " " * indent
    return "|\n" + "".join(f"{pad}{line}\n" for line in text.splitlines()).rstrip("\n")


def qos_yaml(reliable: bool, depth: int) -> str:
    """offered_qos_profiles text in rosbag2's format for one writer."""
    return (
        f"- history: keep_last\n  depth: {depth}\n  reliability: {'reliable' if reliable else 'best_effort'}\n"
        "  durability: volatile\n  deadline:\n    sec: 0\n    nsec: 0\n  lifespan:\n    sec: 0\n    nsec: 0\n"
        "  liveliness: automatic\n  liveliness_lease_duration:\n    sec: 0\n    nsec: 0\n"
        "  avoid_ros_namespace_conventions: false"
    )


@dataclass
class BagMessage:
    topic: str
    type: str
    log_time_ns: int
    data: bytes


@dataclass
class BagContents:
    messages: list[BagMessage]
    truncated: str | None  # why reading stopped early, or None for a complete file


def read_messages(folder: str | pathlib.Path) -> BagContents:
    """Every message of a bag folder in file order; a truncated tail is reported, not raised."""
    from mcap.reader import make_reader
    from mcap.stream_reader import StreamReader

    folder = pathlib.Path(folder)
    if not folder.is_dir():
        raise BagError(f"{folder}: no such bag folder")
    files = sorted(folder.glob("*.mcap"))
    if not files:
        raise BagError(f"{folder}: no .mcap file in the bag folder")
    messages: list[BagMessage] = []
    truncated = None
    for path in files:
        with open(path, "rb") as f:
            try:  # a complete file: the indexed reader
                found = [BagMessage(channel.topic, schema.name, message.log_time, message.data)
                         for schema, channel, message in make_reader(f).iter_messages(log_time_order=False)]
            except Exception as exc:  # no summary or footer: stream the records that are whole
                truncated = f"{path.name}: {exc.__class__.__name__}: {exc}"
                found = list(_stream_records(path, StreamReader))
        messages.extend(found)
    return BagContents(messages, truncated)


def _stream_records(path: pathlib.Path, stream_reader_cls) -> Iterator[BagMessage]:
    from mcap.records import Channel, Message, Schema

    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    with open(path, "rb") as f:
        try:
            for record in stream_reader_cls(f, skip_magic=False).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record.name
                elif isinstance(record, Channel):
                    channels[record.id] = (record.topic, schemas.get(record.schema_id, ""))
                elif isinstance(record, Message) and record.channel_id in channels:
                    topic, type_name = channels[record.channel_id]
                    yield BagMessage(topic, type_name, record.log_time, record.data)
        except Exception:
            return  # the torn record at the end of a killed recording
