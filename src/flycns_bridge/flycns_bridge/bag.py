"""rosbag2-compatible MCAP bags: a folder with `<name>_0.mcap` and `metadata.yaml` (version 9).

Written from raw serialized (CDR) messages, so what is stored is byte for byte what crossed DDS.
The writer keeps chunks small and rewrites metadata.yaml as it goes, so a killed recorder
leaves a file whose whole records can still be read: `read_messages` reads them and reports the
truncated tail instead of failing, and `repair` (`scripts/record --repair BAG`) rewrites them
into a complete file that any MCAP or rosbag2 reader opens. A chunk whose CRC fails or whose
fields do not parse (bytes changed on disk, not cut) is reported by its offset and skipped: the
chunks after it are kept. A complete file is read by the summary's chunk index (under the
summary's CRC), as a seeking MCAP reader reads it: a chunk whose record head alone is damaged
is read by the index's length (its records still pass their CRC) and rewritten by `repair`, and
between chunks only the records a chunked file holds there are read; anything else there is
skipped to the next chunk and noted (`McapScan.skipped`). A complete file whose index the MCAP reader cannot follow is read record by record,
and reported, and `repair` rebuilds it.
ROS-free: schemas come from the .msg files found on AMENT_PREFIX_PATH.
"""
from __future__ import annotations

import argparse
import dataclasses
import datetime
import io
import json
import os
import pathlib
import re
import struct
import sys
import zlib
from collections import Counter
from dataclasses import dataclass, field
from typing import BinaryIO, Callable, NamedTuple

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, ChunkIndex, Header, McapRecord, Message, Schema
from mcap.stream_reader import CRCValidationError, breakup_chunk
from mcap.writer import CompressionType, Writer

from .files import atomic_write

BAG_VERSION = 9
CHUNK_SIZE = 64 * 1024  # small chunks: a kill loses at most the one being filled
_BUILTIN = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
            "uint32", "int64", "uint64", "string", "wstring"}
_SEPARATOR = "=" * 80 + "\n"


class BagError(RuntimeError):
    """A bag command that cannot run (a bag folder that cannot be read, or the key to check it
    with), with the reason."""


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
    chunk_size: int = CHUNK_SIZE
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
        write_metadata(self.folder, self.file_name, list(self.topics.values()), self.first_ns or 0, self.last_ns)


def write_metadata(folder: pathlib.Path, file_name: str, topics: list[_Topic], start_ns: int, end_ns: int) -> None:
    """metadata.yaml (rosbag2 version 9) of a one-file bag holding `topics` from start_ns to end_ns."""
    duration = max(end_ns - start_ns, 0)
    count = sum(t.count for t in topics)
    listed = "".join(
        "    - topic_metadata:\n"
        f"        name: {t.name}\n"
        f"        type: {t.type}\n"
        "        serialization_format: cdr\n"
        f"        offered_qos_profiles: {_yaml_block(t.qos, 10)}\n"
        "        type_description_hash: \"\"\n"
        f"      message_count: {t.count}\n"
        for t in topics
    ) or "    []\n"
    text = (
        "rosbag2_bagfile_information:\n"
        f"  version: {BAG_VERSION}\n"
        "  storage_identifier: mcap\n"
        f"  duration:\n    nanoseconds: {duration}\n"
        f"  starting_time:\n    nanoseconds_since_epoch: {start_ns}\n"
        f"  message_count: {count}\n"
        f"  topics_with_message_count:\n{listed}"
        "  compression_format: \"\"\n"
        "  compression_mode: \"\"\n"
        f"  relative_file_paths:\n    - {file_name}\n"
        "  files:\n"
        f"    - path: {file_name}\n"
        f"      starting_time:\n        nanoseconds_since_epoch: {start_ns}\n"
        f"      duration:\n        nanoseconds: {duration}\n"
        f"      message_count: {count}\n"
        "  custom_data: ~\n"
        "  ros_distro: jazzy\n"
    )
    atomic_write(folder / "metadata.yaml", lambda f: f.write(text.encode()))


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


@dataclass(frozen=True)
class DamagedChunk:
    """A whole chunk record whose content fails its CRC or does not parse: its messages are not read."""

    file: str
    offset: int  # of the chunk record in the file
    length: int  # bytes of the whole record
    why: str
    # The log times of its first and last message, as the file's trusted chunk index says, else as
    # its header says within what its whole neighbours allow (_bounded_times); None: unknown.
    start_ns: int | None = None
    end_ns: int | None = None

    def as_dict(self) -> dict:
        return {"file": self.file, "offset": self.offset, "bytes": self.length, "why": self.why,
                "start_ns": self.start_ns, "end_ns": self.end_ns}


@dataclass
class BagContents:
    messages: list[BagMessage]
    truncated: str | None  # why the recording ends early (a torn or a repaired file), or None
    dropped_bytes: int = 0  # the torn tail and the damaged chunks (of the original, once repaired)
    repaired: bool = False  # complete now: `repair` rewrote it from a cut or damaged recording
    damaged: list[DamagedChunk] = field(default_factory=list)  # skipped, with later chunks still read
    orphaned: int = 0  # later messages on channels defined only in a damaged chunk: not read either
    index_unreadable: str | None = None  # why the MCAP reader refused a complete, undamaged file


# --- Reading a torn file record by record (MCAP spec: https://mcap.dev/spec) ---------------------

_MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEAD = struct.Struct("<BQ")  # opcode, content length
_CHUNK_FIXED = 8 + 8 + 8 + 4  # a chunk's message start/end times, uncompressed size and CRC
_FOOTER = struct.Struct("<BQQQI")  # its record head, summary start, summary offset start, summary CRC
_PARSE_ERRORS = (McapError, struct.error, UnicodeDecodeError)  # what the mcap library raises on bad fields
REPAIR_RECORD = "flycns_bridge.repair"  # the MCAP metadata record a repaired file carries


class _WholeChunk(NamedTuple):
    """A chunk that passed its CRC, and the log times of its first and last message."""

    offset: int
    first_ns: int
    last_ns: int


@dataclass
class McapScan:
    """The readable part of one .mcap file, read record by record (no summary needed)."""

    path: pathlib.Path
    size: int
    good_bytes: int  # the readable records end here; what follows is the torn tail
    profile: str = ""
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[Message] = field(default_factory=list)
    complete: bool = False  # data end, summary, footer and closing magic are all whole
    stopped: str | None = None  # why the file ends short of complete
    damaged: list[DamagedChunk] = field(default_factory=list)
    orphaned: int = 0  # messages after a damaged chunk on a channel only that chunk defined
    whole_chunks: list[_WholeChunk] = field(default_factory=list)  # those holding messages, in file order
    # chunks whose record head alone is damaged (their records read by the index, CRC checked):
    # every reader that follows the index reads them; `repair` rewrites the head for those that stream
    damaged_heads: list[str] = field(default_factory=list)
    # (offset, bytes) between indexed chunks that are no record a chunked file holds there, or do not
    # parse: skipped to the next chunk, as no indexed reader reads them (message indexes are rebuilt)
    skipped: list[tuple[int, int]] = field(default_factory=list)

    @property
    def torn_bytes(self) -> int:
        """What follows the readable records of a file cut short (of a complete one: its summary)."""
        return 0 if self.complete else self.size - self.good_bytes

    @property
    def dropped_bytes(self) -> int:
        return self.torn_bytes + sum(d.length for d in self.damaged)

    def add(self, record: McapRecord) -> None:
        if isinstance(record, Schema):
            self.schemas[record.id] = record
        elif isinstance(record, Channel):
            self.channels[record.id] = record
        elif isinstance(record, Message):
            if record.channel_id not in self.channels:
                if self.damaged:  # its channel record may have been in the damaged chunk
                    self.orphaned += 1
                    return
                # Never so in a file only cut short: it is damaged.
                raise BagError(f"{self.path}: a message on channel {record.channel_id} before that channel's record")
            self.messages.append(record)


def _record_at(buf: bytes, pos: int, end: int) -> tuple[int, int, int] | None:
    """(opcode, content start, content end) of the whole record at `pos`, None if it runs past `end`."""
    if pos + _RECORD_HEAD.size > end:
        return None
    opcode, length = _RECORD_HEAD.unpack_from(buf, pos)
    start = pos + _RECORD_HEAD.size
    # Opcode 0 is no record: a zero-filled tail is as torn as a short one.
    return (opcode, start, start + length) if opcode and start + length <= end else None


def _schema_channel_or_message(opcode: int, body: ReadDataStream, length: int) -> McapRecord | None:
    if opcode == Opcode.SCHEMA:
        return Schema.read(body)
    if opcode == Opcode.CHANNEL:
        return Channel.read(body)
    return Message.read(body, length) if opcode == Opcode.MESSAGE else None


def scan_mcap(path: pathlib.Path) -> McapScan:
    """Read one .mcap file front to back as far as its records are whole (a killed writer leaves
    no summary or footer, and a torn last record). Where its summary can be trusted
    (`_trusted_chunk_indexes`), its chunk indexes, not the chunks' own length fields (which no
    CRC covers), say where each chunk ends and what time range a damaged one held."""
    buf = path.read_bytes()
    if not buf.startswith(_MAGIC):
        raise BagError(f"{path}: not an MCAP file (it does not start with the MCAP magic)")
    scan = McapScan(path, len(buf), good_bytes=len(_MAGIC))
    if (trusted := _trusted_chunk_indexes(buf)) is not None:
        _walk_indexed(buf, scan, *trusted)
        return scan
    _walk(buf, scan)
    for i, chunk in enumerate(scan.damaged):
        start, end = _bounded_times(scan, chunk)
        scan.damaged[i] = dataclasses.replace(chunk, start_ns=start, end_ns=end)
    return scan


_DATA_END_BYTES = _RECORD_HEAD.size + 4  # a DataEnd record: its head and the data section's CRC
_BETWEEN_CHUNKS = (Opcode.MESSAGE_INDEX, Opcode.METADATA, Opcode.ATTACHMENT, Opcode.SCHEMA, Opcode.CHANNEL)


def _walk_indexed(buf: bytes, scan: McapScan, chunks: list[ChunkIndex], data_end: int) -> None:
    """Read a complete file by its trusted chunk index, as a seeking MCAP reader does: every
    chunk it lists (by the index's offsets and lengths, not the chunks' own length fields), and
    between them only the records a chunked file holds there. Anything else there, or a record
    running into the next chunk, is skipped to that chunk and noted (`scan.skipped`): no
    indexed reader reads such bytes either."""
    pos = len(_MAGIC)
    for limit, entry in [*((c.chunk_start_offset, c) for c in chunks), (data_end, None)]:
        while pos < limit:
            record = _record_at(buf, pos, limit)
            opcode = record[0] if record else None
            if opcode == Opcode.HEADER and pos == len(_MAGIC) or opcode in _BETWEEN_CHUNKS:
                try:
                    body = ReadDataStream(io.BytesIO(buf[record[1]:record[2]]))
                    if opcode == Opcode.HEADER:
                        scan.profile = Header.read(body).profile
                    elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
                        scan.add(_schema_channel_or_message(opcode, body, record[2] - record[1]))
                    pos = record[2]
                    continue
                except _PARSE_ERRORS:
                    pass
            scan.skipped.append((pos, limit - pos))
            pos = limit
        if entry is not None:
            pos = _read_indexed_chunk(buf, pos, entry, scan)
    scan.good_bytes, scan.complete = data_end + _DATA_END_BYTES, True


def _walk(buf: bytes, scan: McapScan) -> None:
    """Read the records of `buf` (a file with no trusted summary) into `scan` until its data end
    or the first record that is torn or does not parse."""
    pos = len(_MAGIC)
    while (record := _record_at(buf, pos, len(buf))) is not None:
        opcode, start, stop = record
        body = ReadDataStream(io.BytesIO(buf[start:stop]))
        if opcode == Opcode.DATA_END:
            scan.good_bytes = stop
            scan.complete = _summary_is_whole(buf, stop)
            scan.stopped = None if scan.complete else f"the summary after byte {stop} is torn"
            return
        if opcode == Opcode.CHUNK:
            _read_chunk(scan, buf[start:stop], pos, stop)
        else:
            try:
                if opcode == Opcode.HEADER:
                    scan.profile = Header.read(body).profile
                elif (r := _schema_channel_or_message(opcode, body, stop - start)) is not None:
                    scan.add(r)  # schemas, channels and messages outside chunks
            except _PARSE_ERRORS as exc:
                # Bytes changed on disk, or a damaged length that landed the scan mid-record: nothing
                # after it can be told from garbage without an index, so the file is torn from here.
                scan.stopped = f"the record at byte {pos} does not parse ({_describe(exc)})"
                return
        # Message indexes, attachments and metadata: the repair rebuilds the indexes; our bags have no others.
        scan.good_bytes = pos = stop
    if pos == len(buf):  # the kill fell between two records
        scan.stopped = f"the file ends after a whole record, at byte {pos}, with no summary or footer"
    else:
        before = len(scan.messages)
        _salvage_torn_chunk(buf, pos, scan)
        scan.stopped = f"the record at byte {pos} is cut short by the end of the file at byte {len(buf)}"
        if len(scan.messages) > before:
            scan.stopped += f"; {len(scan.messages) - before} whole messages taken from that torn chunk"


def _trusted_chunk_indexes(buf: bytes) -> tuple[list[ChunkIndex], int] | None:
    """The chunk indexes, in file order, and the DataEnd record's offset, of a file whose footer
    is whole (the closing magic, and a whole Footer record before it) and whose summary can be
    trusted: the footer's summary CRC, unless the writer left it 0, matches (it covers the
    summary and the footer up to the CRC), the summary's records parse, it lists chunks, and they
    lie in order, apart, before the DataEnd record that ends the data section right before the
    summary. None otherwise: a torn file has no footer, and a summary that fails these places
    no chunk."""
    footer = len(buf) - len(_MAGIC) - _FOOTER.size
    if footer < len(_MAGIC) or not buf.endswith(_MAGIC):
        return None
    opcode, length, summary_start, _, crc = _FOOTER.unpack_from(buf, footer)
    if (opcode, length) != (Opcode.FOOTER, _FOOTER.size - _RECORD_HEAD.size):
        return None
    if not len(_MAGIC) <= summary_start <= footer:  # 0: the file has no summary
        return None
    if crc and zlib.crc32(buf[summary_start:footer + _FOOTER.size - 4]) != crc:
        return None
    indexes, pos = [], summary_start
    while pos < footer:
        if (record := _record_at(buf, pos, footer)) is None:
            return None
        opcode, start, pos = record
        if opcode == Opcode.CHUNK_INDEX:
            try:
                indexes.append(ChunkIndex.read(ReadDataStream(io.BytesIO(buf[start:pos]))))
            except _PARSE_ERRORS:
                return None
    indexes.sort(key=lambda c: c.chunk_start_offset)
    end, data_end = len(_MAGIC), summary_start - _DATA_END_BYTES
    for entry in indexes:
        if entry.chunk_start_offset < end or entry.chunk_length < _RECORD_HEAD.size:
            return None
        end = entry.chunk_start_offset + entry.chunk_length
    if not indexes or end > data_end or buf[data_end] != Opcode.DATA_END:
        return None
    return indexes, data_end


def _read_indexed_chunk(buf: bytes, pos: int, entry: ChunkIndex, scan: McapScan) -> int:
    """Read the chunk a trusted index puts at `pos` into `scan`; where it ends, as the index says."""
    stop = pos + entry.chunk_length
    times = entry.message_start_time, entry.message_end_time
    opcode, length = _RECORD_HEAD.unpack_from(buf, pos)
    damaged = len(scan.damaged)
    # The CRC covers the chunk's records, not its record head: read by the index's length, a
    # chunk whose head alone was damaged still proves its messages whole.
    _read_chunk(scan, buf[pos + _RECORD_HEAD.size:stop], pos, stop, times)
    if opcode == Opcode.CHUNK and _RECORD_HEAD.size + length == entry.chunk_length:
        return stop
    if opcode != Opcode.CHUNK:
        why = f"is no chunk record where its index puts one (its opcode is {opcode:#04x}): its record head is damaged"
    else:
        why = (f"has a damaged record length field (it says {length} bytes, "
               f"its index {entry.chunk_length - _RECORD_HEAD.size})")
    if len(scan.damaged) > damaged:  # its content is damaged too: both said
        scan.damaged[-1] = dataclasses.replace(scan.damaged[-1], why=f"{why}, and {scan.damaged[-1].why}")
    else:
        scan.damaged_heads.append(f"the chunk at byte {pos} {why}; its records pass their CRC")
    return stop


def _read_chunk(scan: McapScan, content: bytes, pos: int, stop: int,
                times: tuple[int, int] | None = None) -> None:
    """Add the records of the chunk record from `pos` to `stop` (`content`: its bytes after the
    record's head) to `scan`, or note it damaged if its CRC fails or a length or name in it does
    not parse (other bytes in it than were written, not a cut): the scan goes on after it, for
    one bad chunk must not cost every good one behind it. `times`: its range as a trusted index
    says, else its header's (bounded later, by `_bounded_times`)."""
    try:
        chunk = Chunk.read(ReadDataStream(io.BytesIO(content)))
        records = breakup_chunk(chunk, validate_crc=True)
    except CRCValidationError as exc:
        why = f"fails its CRC ({exc})"
    except _PARSE_ERRORS as exc:
        why = f"does not parse ({_describe(exc)})"
    except Exception as exc:  # noqa: BLE001 - the decompressors' own errors (zstd, lz4) on a damaged compression field
        why = f"does not decompress as {chunk.compression!r} ({_describe(exc)})"
    else:
        if logged := [r.log_time for r in records if isinstance(r, Message)]:
            scan.whole_chunks.append(_WholeChunk(pos, min(logged), max(logged)))
        for r in records:
            scan.add(r)
        return
    scan.damaged.append(DamagedChunk(scan.path.name, pos, stop - pos, why, *(times or _chunk_times(content))))


def _chunk_times(content: bytes) -> tuple[int | None, int | None]:
    """The log-time range a chunk's header states (its first two fields, which its CRC does not cover)."""
    return struct.unpack_from("<QQ", content) if len(content) >= 16 else (None, None)


def _bounded_times(scan: McapScan, chunk: DamagedChunk) -> tuple[int | None, int | None]:
    """The time range (start_ns, end_ns) to trust of a damaged chunk that no trusted index covers.

    The audit excuses what was lost between these times, and the range the chunk's header
    states is in bytes its CRC does not cover: a damaged header could excuse a whole run. A
    recorder logs in file order, so the chunk held what was logged between the whole chunks
    beside it (the nearest before and after it that passed their CRC and hold messages): the
    stated range is clipped to that gap, from the last message before it to the first after it
    (where there is one). A stated range that is unreadable, runs backwards or lies wholly
    outside the gap is replaced by the gap if both neighbours exist; else the range is unknown
    (None)."""
    before = next((c for c in reversed(scan.whole_chunks) if c.offset < chunk.offset), None)
    after = next((c for c in scan.whole_chunks if c.offset > chunk.offset), None)
    low, high = before.last_ns if before else None, after.first_ns if after else None
    if low is not None and high is not None and low > high:  # logged out of file order: no gap to trust
        return None, None
    start, end = chunk.start_ns, chunk.end_ns
    if start is not None and end is not None and start <= end:
        start, end = max(start, low) if low is not None else start, min(end, high) if high is not None else end
        if start <= end:
            return start, end
    return (low, high) if low is not None and high is not None else (None, None)


def _describe(exc: BaseException) -> str:
    return f"{exc.__class__.__name__}: {exc}" if str(exc) else exc.__class__.__name__


def _salvage_torn_chunk(buf: bytes, pos: int, scan: McapScan) -> None:
    """Take the whole records out of a torn uncompressed chunk at `pos`: they are the bytes the
    writer wrote before it was killed (the chunk's CRC covers all of it, so it cannot be checked)."""
    head = pos + _RECORD_HEAD.size + _CHUNK_FIXED
    if buf[pos:pos + 1] != bytes([Opcode.CHUNK]) or head + 4 > len(buf):
        return
    (compression_length,) = struct.unpack_from("<I", buf, head)
    if compression_length:  # a compressed chunk cut short cannot be decompressed
        return
    inner = head + 4 + 8  # past the empty compression string and the records' length
    while (record := _record_at(buf, inner, len(buf))) is not None:
        opcode, start, stop = record
        body = ReadDataStream(io.BytesIO(buf[start:stop]))
        try:
            r = _schema_channel_or_message(opcode, body, stop - start)
        except _PARSE_ERRORS:  # the torn chunk was damaged as well: what follows is not the writer's
            return
        if r is None:
            return  # a chunk holds only schemas, channels and messages: anything else is not ours
        scan.add(r)
        scan.good_bytes = inner = stop


def _summary_is_whole(buf: bytes, pos: int) -> bool:
    while (record := _record_at(buf, pos, len(buf))) is not None:
        if record[0] == Opcode.FOOTER:
            return buf[record[2]:] == _MAGIC
        pos = record[2]
    return False


def _bag_files(folder: str | pathlib.Path) -> list[pathlib.Path]:
    folder = pathlib.Path(folder)
    if not folder.is_dir():
        raise BagError(f"{folder}: no such bag folder")
    files = sorted(folder.glob("*.mcap"))
    if not files:
        raise BagError(f"{folder}: not a bag folder (no .mcap file in it)")
    return files


def read_messages(folder: str | pathlib.Path) -> BagContents:
    """Every message of a bag folder in file order; a truncated tail or a damaged chunk is
    reported, not raised."""
    contents = BagContents([], None)
    for path in _bag_files(folder):
        part = _read_file(path)
        contents.messages.extend(part.messages)
        contents.truncated = part.truncated or contents.truncated
        contents.dropped_bytes += part.dropped_bytes
        contents.repaired |= part.repaired
        contents.damaged.extend(part.damaged)
        contents.orphaned += part.orphaned
        contents.index_unreadable = part.index_unreadable or contents.index_unreadable
    return contents


def _read_indexed(path: pathlib.Path) -> tuple[list[BagMessage], dict[str, str] | None]:
    """A complete file's messages through its index, checking CRCs, and its repair note if any."""
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        found = [BagMessage(channel.topic, schema.name, message.log_time, message.data)
                 for schema, channel, message in reader.iter_messages(log_time_order=False)]
        return found, next((m.metadata for m in reader.iter_metadata() if m.name == REPAIR_RECORD), None)


def _index_error(path: pathlib.Path) -> str | None:
    """Why the indexed reader refuses a file the scan found complete and undamaged, or None."""
    try:
        _read_indexed(path)
    except Exception as exc:  # whatever it is, even a bug: said, and the repair rebuilds the file
        return _describe(exc)
    return None


def _read_file(path: pathlib.Path) -> BagContents:
    try:
        found, note = _read_indexed(path)
    except Exception as exc:  # no summary or footer, a damaged chunk, or an index it cannot follow
        return _read_scanned(path, _describe(exc))
    if note is None:
        return BagContents(found, None)
    # Complete now, but the recording it holds was cut or damaged: the note says how.
    damaged = [_noted_damage(path.name, entry) for entry in json.loads(note.get("damaged_chunks", "[]"))]
    torn = int(note.get("torn_bytes", note["dropped_bytes"]))  # notes of older repairs: only torn tails
    cut = note["complete"] == "false" if "complete" in note else torn or not damaged  # older: no "complete"
    return BagContents(found, f"{path.name}: repaired; {note['why']}" if cut else None, int(note["dropped_bytes"]),
                       True, damaged, int(note.get("orphaned_messages", 0)))


def _read_scanned(path: pathlib.Path, error: str) -> BagContents:
    """A file the indexed reader refused (`error`), read record by record. Whole to its footer
    and undamaged, it still was refused: its index is what cannot be read, and that is said."""
    scan = scan_mcap(path)
    truncated = None if scan.complete else f"{path.name}: {error}; {scan.stopped}"
    unreadable = f"{path.name}: {error}" if scan.complete and not scan.damaged else None
    return BagContents([_bag_message(scan, m) for m in scan.messages], truncated, scan.dropped_bytes,
                       damaged=scan.damaged, orphaned=scan.orphaned, index_unreadable=unreadable)


def _noted_damage(file: str, entry: dict | list) -> DamagedChunk:
    """A damaged chunk as a repair note lists it (older repairs: [offset, length] of a failed CRC)."""
    if isinstance(entry, list):
        return DamagedChunk(file, entry[0], entry[1], "failed its CRC (found by the repair)")
    return DamagedChunk(file, entry["offset"], entry["bytes"], f"{entry['why']} (found by the repair)",
                        entry["start_ns"], entry["end_ns"])


def _bag_message(scan: McapScan, m: Message) -> BagMessage:
    channel = scan.channels[m.channel_id]
    schema = scan.schemas.get(channel.schema_id)
    return BagMessage(channel.topic, schema.name if schema else "", m.log_time, m.data)


# --- Repair ----------------------------------------------------------------------------------------

def repair(folder: str | pathlib.Path) -> dict:
    """Make the bag of a killed recorder a complete one, in place: its readable messages are
    written into a new file beside the torn one, which is kept as `<name>.mcap.truncated` (a hard
    link, made before the swap) while the new file is renamed over `<name>.mcap`; metadata.yaml is
    written anew from what the repaired file holds. A chunk whose CRC fails is left out (the
    chunks after it are kept) and named by its offset; a complete file with such a chunk is
    repaired the same way, its original kept as `<name>.mcap.damaged`, and so is one whose index
    the MCAP reader cannot follow (its messages all kept). A complete bag that reads is left as it
    is. The original file's bytes are never changed."""
    files = _bag_files(folder)
    if len(files) != 1:
        raise BagError(f"{folder}: {len(files)} .mcap files; a recorder writes one, so this repairs only such bags")
    path = files[0]
    scan = scan_mcap(path)
    report: dict = {"bag": str(folder), "file": path.name, "repaired": False, "messages": len(scan.messages)}
    unreadable = _index_error(path) if scan.complete and not scan.damaged else None
    if scan.complete and not (scan.damaged or scan.damaged_heads or scan.skipped) and unreadable is None:
        return report | {"why": "complete: nothing to repair"}
    if not scan.messages:
        raise BagError(f"{path}: no readable message before byte {scan.good_bytes} ({_what_is_lost(scan)}); "
                       "nothing to repair")
    kept = path.with_name(path.name + (".damaged" if scan.complete else ".truncated"))
    if kept.exists() and not kept.samefile(path):  # the same inode: an earlier repair stopped before its swap
        raise BagError(f"{kept} exists and is not {path.name}; move it away before repairing again")
    last_ns = max(m.log_time for m in scan.messages)
    why = _what_is_lost(scan, unreadable)
    damaged = [d.as_dict() for d in scan.damaged]
    note = {"why": why, "dropped_bytes": str(scan.dropped_bytes), "torn_bytes": str(scan.torn_bytes),
            "damaged_chunks": json.dumps(damaged), "damaged_heads": json.dumps(scan.damaged_heads),
            "orphaned_messages": str(scan.orphaned),
            "complete": str(scan.complete).lower(), "good_bytes": str(scan.good_bytes),
            "original_bytes": str(scan.size), "last_good_log_time_ns": str(last_ns), "original": kept.name}
    if not kept.exists():
        os.link(path, kept)
    atomic_write(path, lambda f: _write_mcap(f, scan, note))  # a new inode: the kept original is untouched
    topics = _topics(scan)
    write_metadata(path.parent, path.name, topics, min(m.log_time for m in scan.messages), last_ns)
    return report | {
        "repaired": True, "why": why, "dropped_bytes": scan.dropped_bytes, "torn_bytes": scan.torn_bytes,
        "damaged_chunks": damaged, "damaged_heads": scan.damaged_heads, "skipped_between_chunks": scan.skipped,
        "orphaned_messages": scan.orphaned,
        "index_unreadable": unreadable,
        "good_bytes": scan.good_bytes, "original_bytes": scan.size, "last_good_log_time_ns": last_ns,
        "kept_original": kept.name, "messages_per_topic": {t.name: t.count for t in topics},
    }


def _what_is_lost(scan: McapScan, unreadable: str | None = None) -> str:
    """What a repair of `scan` leaves out, in words: each damaged chunk, then the torn tail (or,
    of a file whose index could not be read, `unreadable`, that it left out nothing)."""
    if unreadable is not None:
        return f"the MCAP reader could not read its index ({unreadable}): rebuilt, every message kept"
    parts = [f"{head}: rewritten, its messages kept" for head in scan.damaged_heads]
    parts += [f"{n} bytes between chunks at byte {at} are no record a chunked file holds there, or do not parse: "
              "skipped to the next chunk (message indexes rebuilt)" for at, n in scan.skipped]
    parts += [f"the chunk at byte {d.offset} ({d.length} bytes) {d.why}: its messages dropped, the chunks "
              "after it kept" for d in scan.damaged]
    if scan.orphaned:
        parts.append(f"{scan.orphaned} later messages on channels defined only in a damaged chunk dropped")
    if not scan.complete:
        parts.append(f"{scan.stopped}; {scan.torn_bytes} bytes of torn tail after byte {scan.good_bytes} dropped")
    return "; ".join(parts)


def _write_mcap(stream: BinaryIO, scan: McapScan, note: dict[str, str]) -> None:
    writer = Writer(stream, chunk_size=CHUNK_SIZE, compression=CompressionType.NONE)
    # a bag folder's files are ros2 (rosbags refuses another): a damaged Header leaves no profile
    writer.start(profile=scan.profile or "ros2", library="flycns_bridge repair")
    schema_ids = {0: 0} | {s.id: writer.register_schema(s.name, s.encoding, s.data) for s in scan.schemas.values()}
    channel_ids = {c.id: writer.register_channel(c.topic, c.message_encoding, schema_ids[c.schema_id], c.metadata)
                   for c in scan.channels.values()}
    for m in scan.messages:
        writer.add_message(channel_ids[m.channel_id], m.log_time, m.data, m.publish_time, m.sequence)
    writer.add_metadata(REPAIR_RECORD, note)
    writer.finish()


def _topics(scan: McapScan) -> list[_Topic]:
    counts = Counter(m.channel_id for m in scan.messages)
    topics = []
    for c in scan.channels.values():
        schema = scan.schemas.get(c.schema_id)
        topics.append(_Topic(c.topic, schema.name if schema else "", c.metadata.get("offered_qos_profiles", ""),
                             c.id, counts[c.id]))
    return topics


def bag_command(prog: str, description: str | None, run: Callable[[pathlib.Path, argparse.Namespace], dict],
                argv: list[str] | None,
                options: Callable[[argparse.ArgumentParser], None] | None = None) -> tuple[pathlib.Path, dict] | None:
    """The shell of a command on one bag folder (and the `options` it adds): parse it, run,
    print the JSON report; None (the reason said on stderr) when the folder is not a readable bag."""
    ap = argparse.ArgumentParser(prog=prog, description=description)
    ap.add_argument("bag", type=pathlib.Path, help="bag folder (metadata.yaml + .mcap)")
    if options is not None:
        options(ap)
    args = ap.parse_args(argv)
    try:
        report = run(args.bag, args)
    except BagError as exc:
        print(f"[{prog}] {exc}", file=sys.stderr)
        return None
    print(json.dumps(report, indent=1))
    return args.bag, report


def main(argv: list[str] | None = None) -> int:
    done = bag_command("record --repair", repair.__doc__, lambda bag, _: repair(bag), argv)
    if done is None:
        return 2
    bag, report = done
    if report["repaired"]:
        last = datetime.datetime.fromtimestamp(report["last_good_log_time_ns"] / 1e9, datetime.timezone.utc)
        damaged = report["damaged_chunks"]
        lost = [f"{len(damaged)} damaged chunks (at byte {', '.join(str(d['offset']) for d in damaged)}; "
                f"{sum(d['bytes'] for d in damaged)} bytes) whose CRC fails, that do not parse or whose "
                "record head is damaged"] if damaged else []
        if report["orphaned_messages"]:
            lost.append(f"{report['orphaned_messages']} messages on channels only those chunks defined")
        if report["torn_bytes"]:
            lost.append(f"{report['torn_bytes']} bytes of torn tail")
        if report["index_unreadable"]:
            lost.append("nothing: it rebuilt the index the MCAP reader could not read")
        if skipped := report["skipped_between_chunks"]:
            lost.append(f"{sum(n for _, n in skipped)} unreadable bytes between chunks (which no indexed reader "
                        "reads; it rebuilt the message indexes)")
        if report["damaged_heads"] and not lost:
            lost.append(f"nothing: it rewrote {len(report['damaged_heads'])} damaged chunk record heads")
        print(f"[record --repair] {bag}: kept {report['messages']} messages (the last logged at "
              f"{last.isoformat()}), dropped {' and '.join(lost) or 'nothing but the missing summary'}; "
              f"the original file is {bag / report['kept_original']}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
