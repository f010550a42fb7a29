"""rosbag2-compatible MCAP bags: written from raw CDR, read back by us and by `rosbags`."""
import pathlib
import shutil

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy", reason="run inside the workspace env (scripts/test)")
from flycns_msgs.msg import BusPacket  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from flycns_bridge import codec  # noqa: E402
from flycns_bridge.bag import BagError, BagWriter, message_definition, qos_yaml, read_messages  # noqa: E402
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
