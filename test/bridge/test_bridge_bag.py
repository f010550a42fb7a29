"""rosbag2-compatible MCAP bags: written from raw CDR, read back by us and by `rosbags`; a bag cut
short (as a killed recorder leaves it) read as far as it is whole and repaired."""
import json
import pathlib
import re
import shutil
import struct

import numpy as np
import pytest
from mcap.opcode import Opcode

rclpy = pytest.importorskip("rclpy", reason="run inside the workspace env (scripts/test)")
from flycns_msgs.msg import BusPacket  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from flycns_bridge import codec  # noqa: E402
from flycns_bridge import bag as bag_module  # noqa: E402
from flycns_bridge.bag import (BagError, BagWriter, message_definition, qos_yaml, read_messages,  # noqa: E402
                               repair, scan_mcap)
from flycns_bridge.bus_spec import Direction  # noqa: E402

TYPE = "flycns_msgs/msg/BusPacket"


def _write(folder: pathlib.Path, n: int, close: bool = True, chunk_size: int = 64 * 1024) -> BagWriter:
    bag = BagWriter(folder, chunk_size=chunk_size)
    bag.add_topic("/limb_2/ascending", TYPE, qos_yaml(True, 64))
    for step in range(n):
        msg = codec.encode(BusPacket, np.full(32, step, np.float32), episode=0, step=step, limb=2,
                           direction=Direction.ASCENDING)
        bag.write("/limb_2/ascending", serialize_message(msg), 1_000_000_000 + step * 20_000_000)
    if close:
        bag.close()
    return bag


def test_schema_text_includes_nested_types():
    text = message_definition(TYPE)
    assert text.startswith("# One FlyCNS packet")
    assert "MSG: std_msgs/Header" in text and "MSG: builtin_interfaces/Time" in text


def test_a_bag_round_trips_and_reads_with_rosbags(tmp_path):
    folder = tmp_path / "bag"
    _write(folder, 50)
    meta = (folder / "metadata.yaml").read_text()
    assert "version: 9" in meta and "storage_identifier: mcap" in meta and "message_count: 50" in meta
    contents = read_messages(folder)
    assert contents.truncated is None and len(contents.messages) == 50
    assert deserialize_message(contents.messages[7].data, BusPacket).step == 7

    from rosbags.highlevel import AnyReader

    with AnyReader([folder]) as reader:
        (conn,) = reader.connections
        assert (conn.topic, conn.msgtype, conn.msgcount) == ("/limb_2/ascending", TYPE, 50)
        steps = [reader.deserialize(raw, conn.msgtype).step for _, _, raw in reader.messages()]
    assert steps == list(range(50))


def test_a_torn_bag_keeps_its_complete_chunks(tmp_path):
    folder = tmp_path / "bag"
    bag = _write(folder, 400, close=False, chunk_size=4096)
    bag.flush()
    flushed = bag.message_count
    torn = tmp_path / "torn"
    shutil.copytree(folder, torn)  # what a SIGKILL leaves: no summary, no footer
    mcap = next(torn.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[:-100])
    contents = read_messages(torn)
    assert contents.truncated is not None
    assert 0 < len(contents.messages) <= flushed
    steps = [deserialize_message(m.data, BusPacket).step for m in contents.messages]
    assert steps == list(range(len(steps)))  # nothing corrupt, nothing out of order
    bag.close()


def test_an_existing_bag_is_never_overwritten(tmp_path):
    folder = tmp_path / "bag"
    _write(folder, 3)
    before = (folder / "metadata.yaml").read_text()
    with pytest.raises(BagError, match="refusing to overwrite"):
        BagWriter(folder)
    assert (folder / "metadata.yaml").read_text() == before


def test_reading_a_missing_bag_says_so(tmp_path):
    with pytest.raises(BagError, match="no such bag folder"):
        read_messages(tmp_path / "nothing")


# --- cut short and repaired ---------------------------------------------------------------------
# The expected survivors of a cut are worked out from the complete file's own index (read by the
# mcap library) and the MCAP spec's record layout, not by the code under test.
N, TOPIC = 400, "/limb_2/ascending"
RECORD_HEAD = 1 + 8  # opcode, length
CHUNK_HEAD = RECORD_HEAD + 8 + 8 + 8 + 4 + 4 + 8  # times, sizes, CRC, empty compression string, records length
FOOTER = RECORD_HEAD + 8 + 8 + 4


def _layout(folder: pathlib.Path):
    """(chunk indexes by offset, one message record's size, the summary's start) of a complete bag."""
    from mcap.reader import make_reader

    path = next(folder.glob("*.mcap"))
    with open(path, "rb") as f:
        reader = make_reader(f)
        chunks = sorted(reader.get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
        size = RECORD_HEAD + 2 + 4 + 8 + 8 + len(next(reader.iter_messages())[2].data)
    data = path.read_bytes()
    (summary_start,) = struct.unpack_from("<Q", data, len(data) - 8 - FOOTER + RECORD_HEAD)
    return chunks, size, summary_start


def _in(chunk, n: int = N) -> int:
    """Messages in a chunk: every message has its own log time (1 s + 20 ms per step)."""
    return sum(chunk.message_start_time <= 1_000_000_000 + s * 20_000_000 <= chunk.message_end_time for s in range(n))


def _outside(chunk) -> list[int]:
    """The steps of the messages not in a chunk."""
    return [s for s in range(N)
            if not chunk.message_start_time <= 1_000_000_000 + s * 20_000_000 <= chunk.message_end_time]


def _cuts(folder: pathlib.Path) -> dict[str, tuple[int, int, int]]:
    """name -> (cut at byte, messages that survive it, where the readable part ends)."""
    chunks, message, summary_start = _layout(folder)
    last = chunks[-1]  # not the first chunk: no schema or channel record before its messages
    before = sum(_in(c) for c in chunks[:-1])
    records = last.chunk_start_offset + CHUNK_HEAD
    size = next(folder.glob("*.mcap")).stat().st_size
    return {
        "in a chunk's header": (last.chunk_start_offset + 20, before, last.chunk_start_offset),
        "mid-message": (records + 3 * message + message // 2, before + 3, records + 3 * message),
        "mid-chunk on a record boundary": (records + 5 * message, before + 5, records + 5 * message),
        "in a message index": (last.chunk_start_offset + last.chunk_length + 5, N,
                               last.chunk_start_offset + last.chunk_length),
        "in the summary": (summary_start + 10, N, summary_start),
        "in the closing magic": (size - 3, N, summary_start),
    }


@pytest.fixture(scope="module")
def complete_bag(tmp_path_factory) -> pathlib.Path:
    folder = tmp_path_factory.mktemp("complete") / "bag"
    _write(folder, N, chunk_size=4096)
    return folder


@pytest.mark.parametrize("where", ["in a chunk's header", "mid-message", "mid-chunk on a record boundary",
                                   "in a message index", "in the summary", "in the closing magic"])
def test_repair_keeps_exactly_the_whole_records_before_a_cut(complete_bag, tmp_path, where):
    cut, survivors, good = _cuts(complete_bag)[where]
    folder = tmp_path / "bag"
    shutil.copytree(complete_bag, folder)
    mcap = next(folder.glob("*.mcap"))
    original = mcap.read_bytes()[:cut]
    mcap.write_bytes(original)

    report = repair(folder)

    assert report["repaired"] and report["messages"] == survivors
    assert (report["good_bytes"], report["dropped_bytes"]) == (good, cut - good)
    assert report["last_good_log_time_ns"] == 1_000_000_000 + (survivors - 1) * 20_000_000
    assert (folder / report["kept_original"]).read_bytes() == original  # the torn file, byte for byte
    assert sorted(p.name for p in folder.iterdir()) == ["bag_0.mcap", "bag_0.mcap.truncated", "metadata.yaml"]
    assert _steps_by_mcap(mcap) == _steps_by_rosbags(folder) == list(range(survivors))
    counts = re.findall(r"message_count: (\d+)", (folder / "metadata.yaml").read_text())
    assert counts == [str(survivors)] * 3  # the bag's, its topic's and its file's
    contents = read_messages(folder)  # complete now, but still says the recording was cut
    assert contents.truncated.startswith("bag_0.mcap: repaired") and contents.dropped_bytes == cut - good


def _steps_by_mcap(path: pathlib.Path) -> list[int]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [deserialize_message(m.data, BusPacket).step for _, _, m in make_reader(f).iter_messages()]


def _steps_by_rosbags(folder: pathlib.Path) -> list[int]:
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.EMPTY)
    with Reader(folder) as reader:
        for conn in reader.connections:
            store.register(get_types_from_msg(conn.msgdef.data, conn.msgtype))
        assert reader.message_count == sum(c.msgcount for c in reader.connections)
        return [store.deserialize_cdr(raw, c.msgtype).step for c, _, raw in reader.messages()]


def test_a_cut_bag_reads_as_far_as_it_is_whole_before_and_after_repair(complete_bag, tmp_path):
    cut, survivors, good = _cuts(complete_bag)["mid-message"]
    folder = tmp_path / "bag"
    shutil.copytree(complete_bag, folder)
    mcap = next(folder.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[:cut])
    torn = read_messages(folder)
    assert "whole messages taken from that torn chunk" in torn.truncated and torn.dropped_bytes == cut - good
    repair(folder)
    assert [m.data for m in read_messages(folder).messages] == [m.data for m in torn.messages]
    assert len(torn.messages) == survivors


def test_repairing_a_complete_bag_changes_nothing(complete_bag, tmp_path):
    folder = tmp_path / "bag"
    shutil.copytree(complete_bag, folder)
    before = {p.name: p.read_bytes() for p in folder.iterdir()}
    report = repair(folder)
    assert not report["repaired"] and report["messages"] == N
    assert {p.name: p.read_bytes() for p in folder.iterdir()} == before


def test_repair_refuses_a_bag_with_no_whole_message(complete_bag, tmp_path):
    folder = tmp_path / "bag"
    shutil.copytree(complete_bag, folder)
    mcap = next(folder.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[:200])  # the header and the start of the first chunk
    with pytest.raises(BagError, match="no readable message"):
        repair(folder)
    assert len(mcap.read_bytes()) == 200 and not (folder / "bag_0.mcap.truncated").exists()


def test_repair_refuses_what_is_not_a_bag(tmp_path):
    with pytest.raises(BagError, match="not a bag folder"):
        repair(tmp_path)
    (tmp_path / "x.mcap").write_bytes(b"not an mcap file")
    with pytest.raises(BagError, match="not an MCAP file"):
        repair(tmp_path)


def test_record_repair_prints_what_it_dropped_and_refuses_bad_input(complete_bag, tmp_path, capsys):
    cut, survivors, good = _cuts(complete_bag)["in a chunk's header"]
    folder = tmp_path / "bag"
    shutil.copytree(complete_bag, folder)
    mcap = next(folder.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[:cut])
    assert bag_module.main([str(folder)]) == 0
    out, err = capsys.readouterr()
    assert json.loads(out)["dropped_bytes"] == cut - good
    assert f"kept {survivors} messages" in err and f"dropped {cut - good} bytes" in err
    assert bag_module.main([str(tmp_path / "nothing")]) == 2
    assert "no such bag folder" in capsys.readouterr().err


# --- a chunk that fails its CRC -------------------------------------------------------------------

def _damage_a_chunk(complete_bag: pathlib.Path, folder: pathlib.Path, torn: bool):
    """A copy of the complete bag with one byte of a middle chunk's first message flipped (and,
    if `torn`, cut in its summary); (that chunk's index, the file's bytes as damaged)."""
    chunks, message, summary_start = _layout(complete_bag)
    bad = chunks[len(chunks) // 2]
    shutil.copytree(complete_bag, folder)
    mcap = next(folder.glob("*.mcap"))
    data = bytearray(mcap.read_bytes())
    data[bad.chunk_start_offset + CHUNK_HEAD + message // 2] ^= 0xFF  # in the payload: the framing is whole
    if torn:
        data = data[:summary_start + 10]
    mcap.write_bytes(bytes(data))
    return bad, bytes(data)


@pytest.mark.parametrize("torn", [True, False], ids=["torn file", "complete file"])
def test_a_chunk_that_fails_its_crc_is_skipped_and_the_chunks_after_it_are_kept(complete_bag, tmp_path, torn):
    folder = tmp_path / "bag"
    bad, damaged = _damage_a_chunk(complete_bag, folder, torn)
    lost = _in(bad)
    survivors = _outside(bad)
    assert len(survivors) == N - lost and survivors[-1] == N - 1  # good chunks after the bad one

    contents = read_messages(folder)
    assert [deserialize_message(m.data, BusPacket).step for m in contents.messages] == survivors
    assert [(d.offset, d.length) for d in contents.damaged] == [(bad.chunk_start_offset, bad.chunk_length)]
    assert (contents.truncated is not None) is torn

    report = repair(folder)
    assert report["repaired"] and report["messages"] == N - lost
    assert [(d["offset"], d["bytes"]) for d in report["damaged_chunks"]] == [(bad.chunk_start_offset, bad.chunk_length)]
    assert f"the chunk at byte {bad.chunk_start_offset}" in report["why"] and "fails its CRC" in report["why"]
    assert ("torn tail" in report["why"]) is torn
    assert report["kept_original"] == "bag_0.mcap" + (".truncated" if torn else ".damaged")
    assert (folder / report["kept_original"]).read_bytes() == damaged  # the original, byte for byte
    assert _steps_by_mcap(next(folder.glob("*.mcap"))) == _steps_by_rosbags(folder) == survivors
    after = read_messages(folder)  # complete now, and still says what the repair left out
    assert after.repaired and [d.offset for d in after.damaged] == [bad.chunk_start_offset]
    assert (after.truncated is not None) is torn


def test_record_repair_names_a_damaged_chunk_by_its_offset(complete_bag, tmp_path, capsys):
    folder = tmp_path / "bag"
    bad, _ = _damage_a_chunk(complete_bag, folder, torn=False)
    assert bag_module.main([str(folder)]) == 0
    err = capsys.readouterr().err
    assert f"1 damaged chunks (at byte {bad.chunk_start_offset}; {bad.chunk_length} bytes) whose CRC fails" in err
    assert "torn tail" not in err


def _with_bad_chunk_fields(data: bytearray, chunk, how: str) -> bytes:
    """`data` with the fields of `chunk` damaged (its own record length still whole): its
    compression name's length flipped high (the name then runs over binary bytes that are no
    UTF-8), or the chunk cut after its fixed fields or 4 bytes into its records' length."""
    at = chunk.chunk_start_offset + RECORD_HEAD + 8 + 8 + 8 + 4  # the compression name's length
    if how == "its name's length":
        data[at + 3] ^= 0xFF
        return bytes(data)
    if how in ("zstd", "lz4"):  # named a compression its records are not in, the record's length kept
        (size,) = struct.unpack_from("<Q", data, at + 4)
        records = data[at + 12:at + 12 + size - len(how)]
        data[at:at + 12 + size] = struct.pack("<I", len(how)) + how.encode() + struct.pack("<Q", len(records)) + records
        return bytes(data)
    fields = data[chunk.chunk_start_offset + RECORD_HEAD:at] + struct.pack("<I", 0)
    content = fields + (b"" if how == "ends in its fields" else b"\0" * 4)
    head = struct.pack("<BQ", data[chunk.chunk_start_offset], len(content))
    return bytes(data[:chunk.chunk_start_offset]) + head + content + bytes(data[chunk.chunk_start_offset + chunk.chunk_length:])


@pytest.mark.parametrize("how", ["its name's length", "ends in its fields", "ends in its records' length", "zstd", "lz4"])
def test_a_chunk_whose_fields_do_not_parse_is_skipped_like_one_that_fails_its_crc(complete_bag, tmp_path, how):
    chunks, _, _ = _layout(complete_bag)
    bad = chunks[len(chunks) // 2]
    folder = tmp_path / "bag"
    shutil.copytree(complete_bag, folder)
    mcap = next(folder.glob("*.mcap"))
    mcap.write_bytes(_with_bad_chunk_fields(bytearray(mcap.read_bytes()), bad, how))

    contents = read_messages(folder)
    assert [d.offset for d in contents.damaged] == [bad.chunk_start_offset]
    why = f"does not decompress as {how!r}" if how in ("zstd", "lz4") else "does not parse"
    assert why in contents.damaged[0].why and len(contents.messages) == N - _in(bad)
    report = repair(folder)
    assert report["repaired"] and report["messages"] == N - _in(bad)
    assert _steps_by_mcap(mcap) == [deserialize_message(m.data, BusPacket).step for m in contents.messages]


def test_messages_orphaned_by_a_damaged_chunk_are_counted_when_read_and_repaired(complete_bag, tmp_path):
    chunks, message, _ = _layout(complete_bag)
    first = chunks[0]  # it holds the channel record: every later message is orphaned
    folder = tmp_path / "bag"
    shutil.copytree(complete_bag, folder)
    mcap = next(folder.glob("*.mcap"))
    data = bytearray(mcap.read_bytes())
    data[first.chunk_start_offset + first.chunk_length - message // 2] ^= 0xFF  # in its last message
    mcap.write_bytes(bytes(data))
    contents = read_messages(folder)
    assert contents.messages == [] and contents.orphaned == N - _in(first)
    with pytest.raises(BagError, match="no readable message"):  # nothing is left to write
        repair(folder)


def test_a_complete_file_whose_index_cannot_be_read_is_reported_and_repair_rebuilds_it(complete_bag, tmp_path):
    chunks, _, summary_start = _layout(complete_bag)
    folder = tmp_path / "bag"
    shutil.copytree(complete_bag, folder)
    mcap = next(folder.glob("*.mcap"))
    data = bytearray(mcap.read_bytes())
    # The first chunk index's chunk_start_offset (after its two times), one byte off: the reader
    # seeks into the wrong bytes; the records themselves are whole and undamaged.
    at = _first_record(data, summary_start, 0x08) + RECORD_HEAD + 16
    struct.pack_into("<Q", data, at, chunks[0].chunk_start_offset + 1)
    mcap.write_bytes(bytes(data))

    contents = read_messages(folder)
    assert contents.index_unreadable.startswith("bag_0.mcap: ") and contents.truncated is None
    assert contents.damaged == [] and len(contents.messages) == N  # every message, read record by record
    report = repair(folder)
    assert report["repaired"] and report["messages"] == N and report["kept_original"] == "bag_0.mcap.damaged"
    assert "could not read its index" in report["why"]
    assert _steps_by_mcap(mcap) == _steps_by_rosbags(folder) == list(range(N))
    after = read_messages(folder)
    assert after.repaired and after.index_unreadable is None and after.truncated is None and after.damaged == []


def _first_record(data: bytes, pos: int, opcode: int) -> int:
    """Where the first record with `opcode` at or after `pos` starts."""
    while data[pos] != opcode:
        pos += RECORD_HEAD + struct.unpack_from("<Q", data, pos + 1)[0]
    return pos


# --- a chunk whose own record length is damaged ---------------------------------------------------

def _with_a_damaged_chunk_length(complete_bag, tmp_path, length: str, records_too: bool = False):
    """A copy of `complete_bag` whose middle chunk's record length says `length` ("past the end
    of the file" or "mid-chunk"), and with `records_too` a byte of its last record flipped:
    (folder, its .mcap, the chunk's index entry, the length written)."""
    chunks, _, _ = _layout(complete_bag)
    bad = chunks[len(chunks) // 2]
    folder = tmp_path / "bag"
    shutil.copytree(complete_bag, folder)
    mcap = next(folder.glob("*.mcap"))
    data = bytearray(mcap.read_bytes())
    wrong = len(data) if length == "past the end of the file" else bad.chunk_length // 2
    struct.pack_into("<Q", data, bad.chunk_start_offset + 1, wrong)
    if records_too:
        data[bad.chunk_start_offset + bad.chunk_length - 3] ^= 0xFF
    mcap.write_bytes(bytes(data))
    return folder, mcap, bad, wrong


@pytest.mark.parametrize("length", ["past the end of the file", "mid-chunk"])
def test_a_chunk_whose_record_length_alone_is_damaged_is_read_by_the_index_of_a_complete_file(
        complete_bag, tmp_path, length):
    folder, mcap, bad, wrong = _with_a_damaged_chunk_length(complete_bag, tmp_path, length)

    scan = scan_mcap(mcap)
    assert scan.complete and scan.stopped is None and scan.torn_bytes == 0 and scan.damaged == []
    assert [deserialize_message(m.data, BusPacket).step for m in scan.messages] == list(range(N))
    assert len(scan.damaged_heads) == 1 and f"damaged record length field (it says {wrong} bytes" in scan.damaged_heads[0]
    report = repair(folder)
    assert report["repaired"] and report["messages"] == N and report["damaged_chunks"] == []
    assert report["kept_original"] == "bag_0.mcap.damaged" and "rewritten, its messages kept" in report["why"]
    assert _steps_by_mcap(mcap) == _steps_by_rosbags(folder) == list(range(N))
    assert repair(folder)["repaired"] is False  # the rewritten file needs nothing more


def test_a_chunk_whose_record_length_and_records_are_damaged_is_skipped_by_the_index_of_a_complete_file(
        complete_bag, tmp_path):
    folder, mcap, bad, _ = _with_a_damaged_chunk_length(complete_bag, tmp_path, "past the end of the file",
                                                        records_too=True)

    scan = scan_mcap(mcap)
    assert scan.complete and scan.damaged_heads == []
    assert [deserialize_message(m.data, BusPacket).step for m in scan.messages] == _outside(bad)
    assert [(d.offset, d.length) for d in scan.damaged] == [(bad.chunk_start_offset, bad.chunk_length)]
    assert "damaged record length field" in scan.damaged[0].why and "fails its CRC" in scan.damaged[0].why
    report = repair(folder)
    assert report["repaired"] and report["messages"] == N - _in(bad)
    assert _steps_by_mcap(mcap) == _steps_by_rosbags(folder) == _outside(bad)


def test_a_record_between_chunks_whose_length_runs_into_the_next_indexed_chunk_is_skipped_to_that_chunk(
        complete_bag, tmp_path):
    chunks, _, _ = _layout(complete_bag)
    middle = len(chunks) // 2
    folder = tmp_path / "bag"
    shutil.copytree(complete_bag, folder)
    mcap = next(folder.glob("*.mcap"))
    data = bytearray(mcap.read_bytes())
    after = chunks[middle].chunk_start_offset + chunks[middle].chunk_length  # the chunk's message index
    assert data[after] == Opcode.MESSAGE_INDEX
    struct.pack_into("<Q", data, after + 1, len(data))
    mcap.write_bytes(bytes(data))

    scan = scan_mcap(mcap)
    assert scan.complete and scan.damaged == [] and scan.stopped is None
    assert scan.skipped == [(after, chunks[middle + 1].chunk_start_offset - after)]
    assert [deserialize_message(m.data, BusPacket).step for m in scan.messages] == list(range(N))
    report = repair(folder)
    assert report["repaired"] and report["messages"] == N and "skipped to the next chunk" in report["why"]
    assert _steps_by_mcap(mcap) == _steps_by_rosbags(folder) == list(range(N))


@pytest.mark.parametrize("opcode", [Opcode.CHUNK, Opcode.DATA_END, Opcode.MESSAGE, Opcode.SCHEMA])
def test_a_message_index_whose_opcode_is_damaged_is_skipped_and_makes_no_phantom_record(complete_bag, tmp_path,
                                                                                     opcode):
    chunks, _, _ = _layout(complete_bag)
    middle = len(chunks) // 2
    mcap = tmp_path / "bag_0.mcap"
    data = bytearray(next(complete_bag.glob("*.mcap")).read_bytes())
    after = chunks[middle].chunk_start_offset + chunks[middle].chunk_length
    assert data[after] == Opcode.MESSAGE_INDEX
    data[after] = opcode  # one flipped byte: a chunk, a data end, a message or a schema, as it would read
    mcap.write_bytes(bytes(data))

    scan = scan_mcap(mcap)
    assert scan.complete and scan.damaged == [] and scan.damaged_heads == []
    assert scan.skipped == [(after, chunks[middle + 1].chunk_start_offset - after)]
    assert [deserialize_message(m.data, BusPacket).step for m in scan.messages] == list(range(N))


def test_a_damaged_message_index_after_the_last_chunk_leaves_a_complete_file_complete(complete_bag, tmp_path):
    chunks, _, summary_start = _layout(complete_bag)
    mcap = tmp_path / "bag_0.mcap"
    data = bytearray(next(complete_bag.glob("*.mcap")).read_bytes())
    after = chunks[-1].chunk_start_offset + chunks[-1].chunk_length
    assert data[after] == Opcode.MESSAGE_INDEX
    struct.pack_into("<Q", data, after + 1, len(data))
    mcap.write_bytes(bytes(data))

    scan = scan_mcap(mcap)
    assert scan.complete and scan.torn_bytes == 0 and scan.damaged == []
    data_end = summary_start - 13  # the DataEnd record: its head and a CRC
    assert scan.skipped == [(after, data_end - after)]
    assert len(scan.messages) == N


def test_a_torn_file_whose_damaged_chunk_length_lands_on_bytes_that_do_not_parse_is_torn_there(
        complete_bag, tmp_path):
    chunks, message, summary_start = _layout(complete_bag)
    middle = len(chunks) // 2
    bad = chunks[middle]
    folder = tmp_path / "bag"
    shutil.copytree(complete_bag, folder)
    mcap = next(folder.glob("*.mcap"))
    data = bytearray(mcap.read_bytes()[:summary_start + 10])  # no footer: no index to trust
    landing = bad.chunk_start_offset + CHUNK_HEAD + message // 2  # in its first message's payload
    struct.pack_into("<Q", data, bad.chunk_start_offset + 1, landing - bad.chunk_start_offset - RECORD_HEAD)
    # A channel record too short for its ids: the mcap library raises on it.
    data[landing:landing + RECORD_HEAD + 3] = struct.pack("<BQ", Opcode.CHANNEL, 3) + b"\xff" * 3
    mcap.write_bytes(bytes(data))

    contents = read_messages(folder)
    assert f"; the record at byte {landing} does not parse (" in contents.truncated
    assert [d.offset for d in contents.damaged] == [bad.chunk_start_offset]
    assert len(contents.messages) == sum(_in(c) for c in chunks[:middle])
    report = repair(folder)
    assert report["repaired"] and report["good_bytes"] == landing and report["messages"] == len(contents.messages)
    assert report["kept_original"] == "bag_0.mcap.truncated"


@pytest.mark.parametrize("stated", [(0, 2**63), (2**63, 2**64 - 1)], ids=["every time", "after the run"])
@pytest.mark.parametrize("torn", [True, False], ids=["torn file", "complete file"])
def test_a_damaged_chunk_s_stated_time_range_is_bounded_by_its_index_or_its_whole_neighbours(
        complete_bag, tmp_path, torn, stated):
    chunks, _, _ = _layout(complete_bag)
    folder = tmp_path / "bag"
    bad, _ = _damage_a_chunk(complete_bag, folder, torn)
    mcap = next(folder.glob("*.mcap"))
    data = bytearray(mcap.read_bytes())
    struct.pack_into("<QQ", data, bad.chunk_start_offset + RECORD_HEAD, *stated)  # fields its CRC does not cover
    mcap.write_bytes(bytes(data))
    before, after = chunks[chunks.index(bad) - 1], chunks[chunks.index(bad) + 1]
    # Complete: its index's range. Torn: clipped to, or (stated wholly outside it) replaced by, the
    # gap from the last message before it to the first after it, which holds its own range.
    expected = (bad.message_start_time, bad.message_end_time) if not torn else \
        (before.message_end_time, after.message_start_time)
    assert expected[0] <= bad.message_start_time <= bad.message_end_time <= expected[1]

    (damaged,) = read_messages(folder).damaged
    assert (damaged.start_ns, damaged.end_ns) == expected
    repair(folder)
    (noted,) = read_messages(folder).damaged  # the repair's note keeps that range
    assert (noted.start_ns, noted.end_ns) == expected
