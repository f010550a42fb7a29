"""The audit of a recording that holds part of a run: the steps its start or end cut short are
truncation, anything else a mismatch; rejections compare over the span it holds; it says
whether it checked MACs."""
import dataclasses
import pathlib
import struct

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy", reason="run inside the workspace env (scripts/test)")
from flycns_msgs.msg import BusPacket, BusSlot, BusStats, SlotAck  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402

from flycns_bridge import audit as audit_module, auth, codec, wire  # noqa: E402
from flycns_bridge.audit import audit, main  # noqa: E402
from flycns_bridge.bag import CHUNK_SIZE, BagWriter, qos_yaml, read_messages, repair  # noqa: E402
from flycns_bridge.bus_spec import BITS_PER_PACKET, NUM_LIMBS, Direction  # noqa: E402
from flycns_bridge.topics import ACK_TOPIC, SLOT_TOPIC, STATS_TOPIC  # noqa: E402

STEPS = 10
FIRST = 3  # the first step a late recording holds
LAG = 4  # the steps a lagging recorder held before it wrote them
KEY = bytes(range(32))
BUS = 0xB05


@pytest.fixture(autouse=True)
def _no_key_in_the_environment(monkeypatch):
    """The audit falls back on FLYCNS_BUS_KEY(_FILE): a shell that exports either must not change these tests."""
    for name in (auth.KEY_ENV, auth.KEY_FILE_ENV):
        monkeypatch.delenv(name, raising=False)


def _record(folder: pathlib.Path, *, start: str = "at the episode start", end: str = "after the stats",
            lost: set[tuple[int, int]] = frozenset(), refused: dict[int, bool] = {}, malformed: set[int] = frozenset(),
            lost_refused: set[int] = frozenset(), earlier_rejections: int = 0,
            key: bytes | None = None, forged_mac: set[tuple[int, int]] = frozenset(),
            forged_stats: set[int] = frozenset(), forged_acks: set[int] = frozenset(), forged_ahead: bool = False,
            malformed_stats: set[int] = frozenset(), stats_before_mac: bool = False,
            lagging: bool = False,
            recorder_ack: bool = False, complete: bool = False, chunk_size: int = CHUNK_SIZE) -> None:
    """A lockstep recording of one episode of STEPS steps (EPISODE_START; per step the sim's sense
    ack, all four limbs ascending, the bus's stats; then STOP), cut as a recorder would cut it.

    `start`: "at the episode start" (it heard EPISODE_START), or it joined late, its first step
    FIRST: "before the stats" (two of that step's packets in, not its stats) or "before a packet"
    (its stats and three packets in, limb 0's packet was sent before that topic matched).
    `end`: "at the stop" (the last stats, then STOP), "after the stats" of the last step (no
    STOP), "before the stats" (two of its packets in, no stats), "before the last packet" (its
    stats came in before limb 3's packet did). `lost` (step, limb): packets missing from the
    recording itself. `refused` step -> whether the bus counted it: a packet on limb 0's topic
    naming limb 1, refused by any reader (logged 6 ms into its step); `lost_refused` steps: that
    refused packet is missing from the recording itself. `malformed` steps: 30 bytes of a packet
    on limb 0's topic, which the bus counted as refused. `earlier_rejections`: the bus's total before the
    recording began. `key`: packets, slots and acks signed; `forged_mac` (step, limb): that
    packet's MAC is wrong, and the bus (with the key) refused it. `forged_stats` steps: after the
    bus's stats, a second /bus/stats of that step claiming no packet, with a wrong MAC (stamped,
    and logged, 5 steps ahead with `forged_ahead`); `forged_acks` steps: after the sim's sense ack,
    a second one, of the step 5 steps ahead, with a wrong MAC (stamped and logged as that of
    `forged_stats`);
    `malformed_stats` steps: the bus's stats cut to 20 bytes; `stats_before_mac`: every stats
    message as an older version wrote it, without the trailing mac (CDR padding added). `lagging`: the recorder, busy
    starting, held the first LAG steps' messages in its topics' queues, then wrote each topic's
    in turn (their stamps say when they were sent; otherwise stamp and log time agree).
    `recorder_ack`: another recorder's ack of EPISODE_START, heard at the episode start.
    `complete`: the file was closed (Ctrl-C, STOP), else it is what a kill after the last flush
    leaves. `chunk_size`: the writer's."""
    bag = BagWriter(folder, chunk_size=chunk_size)
    for limb in range(NUM_LIMBS):
        bag.add_topic(f"/limb_{limb}/ascending", "flycns_msgs/msg/BusPacket", qos_yaml(True, 64))
    for topic, type_name in ((STATS_TOPIC, "BusStats"), (ACK_TOPIC, "SlotAck"), (SLOT_TOPIC, "BusSlot")):
        bag.add_topic(topic, f"flycns_msgs/msg/{type_name}", qos_yaml(True, 64))
    late = start != "at the episode start"
    if not late:
        bag.write(SLOT_TOPIC, _control(BusSlot(bus_id=BUS, phase=BusSlot.PHASE_EPISODE_START), key, _at(-1)), _at(-1))
    if recorder_ack:
        ack = SlotAck(bus_id=BUS, role=SlotAck.ROLE_RECORDER, phase=BusSlot.PHASE_EPISODE_START, episode=0)
        bag.write(ACK_TOPIC, _control(ack, key, _at(-1, 5)), _at(-1, 5))
    total_rejected, held = earlier_rejections, []
    first = FIRST if late else 0
    for step in range(first, STEPS):
        raws = [_packet(step, limb, key, forged=(step, limb) in forged_mac, stamp_ns=_at(step, 1 + limb))
                for limb in range(NUM_LIMBS)]
        counted = [limb for limb in range(NUM_LIMBS) if (step, limb) not in forged_mac]
        rejected = (len(forged_mac & {(step, limb) for limb in range(NUM_LIMBS)}) + int(refused.get(step, False))
                    + int(step in malformed))
        total_rejected += rejected
        stats = BusStats(episode=0, step=step, ascending_bits=len(counted) * BITS_PER_PACKET,
                         ascending_packets=len(counted), ascending_wire_bytes=sum(len(raws[i]) for i in counted),
                         ascending_sent_mask_limbs=[int(i in counted) for i in range(NUM_LIMBS)],
                         rejected_packets=rejected, total_rejected=total_rejected, authenticated=key is not None)
        writes = [(f"/limb_{limb}/ascending", raw) for limb, raw in enumerate(raws) if (step, limb) not in lost]
        if step in refused and step not in lost_refused:
            writes.append(("/limb_0/ascending", _packet(step, 1, key, stamp_ns=_at(step, 6))))
        if step in malformed:
            writes.append(("/limb_0/ascending", _packet(step, 0, key, stamp_ns=_at(step, 6))[:30]))
        if late and step == FIRST and start == "before the stats":
            writes = writes[2:]
        elif late and step == FIRST:
            writes = writes[1:] + [(STATS_TOPIC, _control(stats, key, _at(step, 8)))]
        elif step == STEPS - 1 and end == "before the stats":
            writes = writes[:2]
        elif step == STEPS - 1 and end == "before the last packet":
            writes = writes[:3] + [(STATS_TOPIC, _control(stats, key, _at(step, 8)))]
        else:
            writes.append((STATS_TOPIC, _control(stats, key, _at(step, 8))))
        if step in malformed_stats:
            writes = [(t, raw[:20] if t == STATS_TOPIC else raw) for t, raw in writes]
        if stats_before_mac:
            writes = [(t, _without_mac(raw) if t == STATS_TOPIC else raw) for t, raw in writes]
        if step in forged_stats:
            forged = BusStats(episode=0, step=step, total_rejected=total_rejected, authenticated=key is not None)
            forged.mac = np.full(8, 0xAA, np.uint8)
            writes.append((STATS_TOPIC, _control(forged, None, _at(step + 5 if forged_ahead else step, 9))))
        sensed = SlotAck(bus_id=BUS, role=SlotAck.ROLE_SIM, phase=BusSlot.PHASE_SENSE, episode=0, step=step)
        sent = [(ACK_TOPIC, _control(sensed, key, _at(step)))] + writes
        if step in forged_acks:
            forged = SlotAck(bus_id=BUS, role=SlotAck.ROLE_SIM, phase=BusSlot.PHASE_SENSE, episode=0, step=step + 5)
            forged.mac = np.full(8, 0xAA, np.uint8)
            sent.insert(1, (ACK_TOPIC, _control(forged, None, _at(step + 5 if forged_ahead else step))))
        if lagging and step < first + LAG:
            held += sent
            if step == first + LAG - 1:  # the recorder spins at last: one topic's queue, then the next
                for n, (topic, raw) in enumerate(sorted(held, key=lambda w: w[0] != STATS_TOPIC)):
                    bag.write(topic, raw, _at(step, 9) + n)
            continue
        for topic, raw in sent:
            bag.write(topic, raw, _sent_ns(raw))
    if end == "at the stop":
        bag.write(SLOT_TOPIC, _control(BusSlot(bus_id=BUS, step=STEPS, phase=BusSlot.PHASE_STOP), key, _at(STEPS)),
                  _at(STEPS))
    if complete:
        bag.close()
    else:
        bag.flush()  # what a kill after the last flush leaves: no summary, no footer


def _without_mac(raw: bytes) -> bytes:
    old = raw[:-auth.MAC_BYTES]
    return old + bytes(-(len(old) - 4) % 4)


def _at(step: int, ms: int = 0) -> int:
    """The wall clock (ns) `ms` into a step of 10 ms."""
    return 1_000_000_000 + (step + 1) * 10_000_000 + ms * 1_000_000


def _sent_ns(raw: bytes) -> int:
    sec, nanosec = struct.unpack_from("<iI", raw, 4)
    return sec * 1_000_000_000 + nanosec


def _packet(step: int, limb: int, key: bytes | None, forged: bool = False, stamp_ns: int = 0, episode: int = 0) -> bytes:
    msg = codec.encode(BusPacket, np.full(32, step, np.float32), episode=episode, step=step, limb=limb,
                       direction=Direction.ASCENDING)
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    if forged:
        msg.mac = np.full(8, 0xAA, np.uint8)
        return serialize_message(msg)
    return auth.sign_packet(wire.codec(BusPacket), serialize_message(msg), key)


def _control(msg, key: bytes | None, stamp_ns: int) -> bytes:
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    return auth.sign_raw(wire.codec(type(msg)), serialize_message(msg), key)


def _steps(report: dict) -> list[int]:
    return [m["step"] for m in report["mismatches"]]


def _episodes(folder: pathlib.Path, extra: dict[tuple[int, int], list[tuple[int, int, int]]],
              late: bool = False, lost_start: int | None = None, *, key: bytes | None = None,
              opening: list[tuple[int, int, int]] = (), forged_slot_ahead: int | None = None) -> None:
    """A lockstep recording of episodes 0 and 1 of 3 steps each, to the STOP: each
    begins with its EPISODE_START (but for episode 0 if the recording joined `late`, and for
    episode `lost_start`, whose slot the recording lost), then per
    step the sim's sense ack, the four limbs' packets, the `extra` packets of (episode, step) as
    (limb, episode, step) they name, each refused by the bus, and the bus's stats. `key`: every
    message signed. `opening`: packets (limb, episode, step) sent right after episode 1's
    EPISODE_START, before its first step, each refused by the bus. `forged_slot_ahead`: just
    before episode 1's EPISODE_START, a slot the nodes refuse (with `key`, a wrong MAC; without,
    cut to 20 bytes), stamped, and logged, that many steps ahead."""
    bag = BagWriter(folder)
    for limb in range(NUM_LIMBS):
        bag.add_topic(f"/limb_{limb}/ascending", "flycns_msgs/msg/BusPacket", qos_yaml(True, 64))
    for topic, type_name in ((STATS_TOPIC, "BusStats"), (ACK_TOPIC, "SlotAck"), (SLOT_TOPIC, "BusSlot")):
        bag.add_topic(topic, f"flycns_msgs/msg/{type_name}", qos_yaml(True, 64))
    t, total_rejected, billed = 0, 0, 0  # t: the step's 10 ms of wall clock (_at); billed: refusals before step 0
    for episode in (0, 1):
        if episode and forged_slot_ahead is not None:
            forged = BusSlot(bus_id=BUS, episode=7, phase=BusSlot.PHASE_EPISODE_START)
            forged.mac = np.full(8, 0xAA, np.uint8)
            raw = _control(forged, None, _at(t + forged_slot_ahead))
            bag.write(SLOT_TOPIC, raw if key is not None else raw[:20], _at(t + forged_slot_ahead))
        if (episode or not late) and episode != lost_start:
            start = BusSlot(bus_id=BUS, episode=episode, phase=BusSlot.PHASE_EPISODE_START)
            bag.write(SLOT_TOPIC, _control(start, key, _at(t)), _at(t))
        if episode:
            for n, (limb, e, s) in enumerate(opening):
                bag.write(f"/limb_{limb}/ascending", _packet(s, limb, key, stamp_ns=_at(t, 5 + n), episode=e),
                          _at(t, 5 + n))
            billed = len(opening)
        for step in range(3):
            t += 1
            raws = [_packet(step, limb, key, stamp_ns=_at(t, 1 + limb), episode=episode) for limb in range(NUM_LIMBS)]
            more = [(f"/limb_{limb}/ascending", _packet(s, limb, key, stamp_ns=_at(t, 5 + n), episode=e))
                    for n, (limb, e, s) in enumerate(extra.get((episode, step), []))]
            total_rejected += len(more) + billed
            stats = BusStats(episode=episode, step=step, ascending_bits=NUM_LIMBS * BITS_PER_PACKET,
                             ascending_packets=NUM_LIMBS, ascending_wire_bytes=sum(map(len, raws)),
                             ascending_sent_mask_limbs=[1] * NUM_LIMBS, rejected_packets=len(more) + billed,
                             total_rejected=total_rejected, authenticated=key is not None)
            billed = 0
            sensed = SlotAck(bus_id=BUS, role=SlotAck.ROLE_SIM, phase=BusSlot.PHASE_SENSE, episode=episode, step=step)
            for topic, raw in ([(ACK_TOPIC, _control(sensed, key, _at(t)))]
                               + [(f"/limb_{limb}/ascending", raw) for limb, raw in enumerate(raws)]
                               + more + [(STATS_TOPIC, _control(stats, key, _at(t, 8)))]):
                bag.write(topic, raw, _sent_ns(raw))
        t += 1
    stop = BusSlot(bus_id=BUS, episode=1, step=3, phase=BusSlot.PHASE_STOP)
    bag.write(SLOT_TOPIC, _control(stop, key, _at(t)), _at(t))
    bag.close()


def _damage_a_chunk(folder: pathlib.Path, which: str, range_unreadable: bool = False):
    """Flip a byte mid-payload in the "first" or a "middle" chunk of a complete bag (its CRC
    fails), and with `range_unreadable` its header's first log time past its last; that chunk's
    index (the summary's, which still has its range)."""
    from mcap.reader import make_reader

    path = next(folder.glob("*.mcap"))
    with open(path, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    chunk = chunks[0 if which == "first" else len(chunks) // 2]
    data = bytearray(path.read_bytes())
    data[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0xFF
    if range_unreadable:  # after the record's opcode and length
        data[chunk.chunk_start_offset + 9:chunk.chunk_start_offset + 17] = struct.pack("<Q", 2 ** 64 - 1)
    path.write_bytes(bytes(data))
    return chunk


def _lost_with(chunk) -> tuple[set[int], set[int]]:
    """(steps that lost some of their messages to `chunk`, steps that lost all of them), as
    _record logs a whole step: its sim ack, four packets and stats."""
    logged = {step: [_at(step, ms) for ms in (0, 1, 2, 3, 4, 8)] for step in range(STEPS)}
    lost = {step: [chunk.message_start_time <= t <= chunk.message_end_time for t in times]
            for step, times in logged.items()}
    return {s for s, hit in lost.items() if any(hit) and not all(hit)}, {s for s, hit in lost.items() if all(hit)}


# --- the end of a recording ----------------------------------------------------------------------

@pytest.mark.parametrize("end", ["before the stats", "before the last packet"])
def test_a_step_cut_short_by_the_end_of_a_killed_recording_is_truncation(tmp_path, end):
    _record(tmp_path / "bag", end=end)
    report = audit(tmp_path / "bag")
    assert report["truncated"] and report["ended_before_stop"] and report["truncated_steps"] == 1
    assert (report["truncated_at_start"], report["truncated_at_end"]) == (0, 1)
    assert report["matches_bus_stats"] and report["mismatches"] == [] and report["rejected"] == 0
    assert report["steps"] == STEPS and report["whole_steps"] == STEPS - 1
    assert main([str(tmp_path / "bag")]) == 0


def test_a_repaired_bag_is_audited_as_the_cut_recording_it_holds(tmp_path):
    _record(tmp_path / "bag", end="before the stats")
    mcap = tmp_path / "bag" / "bag_0.mcap"
    mcap.write_bytes(mcap.read_bytes() + b"\x06\x10\x27\x00\x00\x00\x00")  # the first 7 bytes of the next chunk
    repair(tmp_path / "bag")
    report = audit(tmp_path / "bag")
    assert report["truncated"].startswith("bag_0.mcap: repaired") and report["dropped_bytes"] == 7
    assert report["truncated_steps"] == 1 and report["matches_bus_stats"]


def test_a_packet_lost_before_the_end_is_a_mismatch_even_in_a_cut_recording(tmp_path):
    _record(tmp_path / "bag", lost={(4, 2)}, end="before the stats")
    report = audit(tmp_path / "bag")
    assert report["truncated_steps"] == 1  # the last step still is truncation
    assert [(m["episode"], m["step"]) for m in report["mismatches"]] == [(0, 4)]
    assert not report["matches_bus_stats"] and main([str(tmp_path / "bag")]) == 1


def test_a_recording_closed_before_the_stop_is_cut_at_its_end_though_its_file_is_complete(tmp_path, capsys):
    _record(tmp_path / "bag", end="before the stats", complete=True)  # Ctrl-C mid-run
    report = audit(tmp_path / "bag")
    assert report["truncated"] is None and report["ended_before_stop"]
    assert (report["truncated_steps"], report["truncated_at_end"]) == (1, 1) and report["matches_bus_stats"]
    assert main([str(tmp_path / "bag")]) == 0
    assert "ended before the bus's STOP: 1 steps cut short" in capsys.readouterr().err


def test_a_recording_that_lasted_to_the_stop_has_no_truncated_steps(tmp_path):
    _record(tmp_path / "bag", end="at the stop", lost={(STEPS - 1, 3)}, complete=True)
    report = audit(tmp_path / "bag")
    assert not report["ended_before_stop"] and report["truncated_steps"] == 0
    assert _steps(report) == [STEPS - 1]
    assert main([str(tmp_path / "bag")]) == 1


# --- the start of a recording --------------------------------------------------------------------

@pytest.mark.parametrize("start", ["before the stats", "before a packet"])
def test_the_first_step_of_a_recording_that_joined_late_is_truncation(tmp_path, start):
    _record(tmp_path / "bag", start=start, end="at the stop", complete=True)
    report = audit(tmp_path / "bag")
    assert report["began_after_start_of_episodes"] == [0] and not report["ended_before_stop"]
    assert (report["truncated_steps"], report["truncated_at_start"], report["truncated_at_end"]) == (1, 1, 0)
    # Its steps are far ahead of step 0: no packet of them is taken for one from the future.
    assert report["rejected"] == 0 and report["mismatches"] == [] and report["matches_bus_stats"]
    assert report["steps"] == STEPS - FIRST and report["whole_steps"] == STEPS - FIRST - 1
    assert report["bits_per_step"] == NUM_LIMBS * BITS_PER_PACKET  # the cut step is not averaged in
    assert main([str(tmp_path / "bag")]) == 0


def test_a_packet_lost_after_the_start_of_a_late_recording_is_a_mismatch(tmp_path):
    _record(tmp_path / "bag", start="before the stats", lost={(FIRST + 2, 1)}, end="at the stop", complete=True)
    report = audit(tmp_path / "bag")
    assert report["truncated_at_start"] == 1 and _steps(report) == [FIRST + 2]
    assert main([str(tmp_path / "bag")]) == 1


def test_a_packet_lost_at_the_start_of_an_episode_the_recording_heard_begin_is_a_mismatch(tmp_path):
    _record(tmp_path / "bag", lost={(0, 0)}, end="at the stop", complete=True)
    report = audit(tmp_path / "bag")
    assert report["began_after_start_of_episodes"] == [] and report["truncated_steps"] == 0
    assert _steps(report) == [0]


@pytest.mark.parametrize("start", ["at the episode start", "before a packet"])
def test_a_recorder_that_wrote_its_first_steps_topic_by_topic_is_replayed_in_the_order_they_were_sent(
        tmp_path, start):
    _record(tmp_path / "bag", start=start, end="at the stop", lagging=True, complete=True)
    report = audit(tmp_path / "bag")
    assert report["rejected"] == 0 and report["mismatches"] == [] and report["matches_bus_stats"]
    assert report["truncated_steps"] == (0 if start == "at the episode start" else 1)


def test_a_lost_episode_start_is_followed_from_the_next_episode_s_genuine_reports(tmp_path):
    _episodes(tmp_path / "bag", {}, lost_start=1)
    report = audit(tmp_path / "bag")
    assert report["matches_bus_stats"] and report["rejected"] == 0, report["mismatches"]
    assert report["began_after_start_of_episodes"] == [1] and report["steps"] == 6


def test_a_straggler_of_an_earlier_episode_does_not_move_the_audit_back(tmp_path):
    _episodes(tmp_path / "bag", {(1, 1): [(2, 0, 2)]}, lost_start=1)  # episode 0's step 2 again, in episode 1
    report = audit(tmp_path / "bag")
    assert report["rejected"] == 1 and report["matches_bus_stats"], report["mismatches"]


def test_another_recorder_s_ack_of_the_episode_start_is_no_evidence_that_this_bag_heard_it(tmp_path):
    """start_graph's recorder acks the start; a scripts/record beside it whose /bus/ack matched
    first holds that ack but neither the slot nor the first packet on limb 0's topic."""
    _record(tmp_path / "bag", start="before a packet", end="at the stop", recorder_ack=True, complete=True)
    report = audit(tmp_path / "bag")
    assert report["began_after_start_of_episodes"] == [0] and report["truncated_at_start"] == 1
    assert report["mismatches"] == [] and report["matches_bus_stats"]


# --- the bus's episode ---------------------------------------------------------------------------

def test_a_packet_naming_a_new_episode_resets_no_channel_so_a_duplicate_after_it_is_refused(tmp_path):
    # In step 1: a packet of episode 7, which never ran, then a second copy of limb 1's packet.
    _episodes(tmp_path / "bag", {(0, 1): [(0, 7, 1), (1, 0, 1)]})
    report = audit(tmp_path / "bag")
    assert report["reject_reasons"] == {"wrong_episode": 1, "duplicate_step": 1}  # as the bus refused them
    assert report["mismatches"] == [] and report["matches_bus_stats"]
    assert report["began_after_start_of_episodes"] == []  # a packet's word begins no episode


@pytest.mark.parametrize("late", [False, True], ids=["heard the start", "joined late"])
def test_a_packet_of_another_episode_than_the_bus_s_is_refused_as_the_bus_refused_it(tmp_path, late):
    # Episode 1's step 2 sent during episode 0, and episode 0's step 3 (one past its end) during episode 1.
    _episodes(tmp_path / "bag", {(0, 1): [(3, 1, 2)], (1, 1): [(2, 0, 3)]}, late=late)
    report = audit(tmp_path / "bag")
    assert report["reject_reasons"] == {"wrong_episode": 2}
    assert report["mismatches"] == [] and report["matches_bus_stats"] and report["steps"] == 6
    assert report["began_after_start_of_episodes"] == ([0] if late else [])


# --- damaged chunks ------------------------------------------------------------------------------

def test_steps_that_lost_messages_to_a_damaged_chunk_are_damaged_steps_not_mismatches(tmp_path, capsys):
    _record(tmp_path / "bag", end="at the stop", complete=True, chunk_size=1536)  # chunks end mid-step
    partly, wholly = _lost_with(_damage_a_chunk(tmp_path / "bag", "middle"))
    assert partly  # else this test tests nothing
    report = audit(tmp_path / "bag")
    assert len(report["damaged_chunks"]) == 1 and report["truncated"] is None and report["truncated_steps"] == 0
    assert report["damaged_steps"] == len(partly) and report["steps"] == STEPS - len(wholly)
    assert report["mismatches"] == [] and report["matches_bus_stats"]
    assert report["whole_steps"] == report["steps"] - report["damaged_steps"]
    assert report["bits_per_step"] == NUM_LIMBS * BITS_PER_PACKET  # the damaged steps are not averaged in
    assert main([str(tmp_path / "bag")]) == 0
    assert f"{report['damaged_steps']} steps that lost messages to a damaged chunk" in capsys.readouterr().err
    repair(tmp_path / "bag")
    repaired = audit(tmp_path / "bag")  # the repair's note keeps the chunk's time range
    assert repaired["repaired"] and repaired["truncated"] is None
    assert {k: repaired[k] for k in ("damaged_steps", "mismatches", "matches_bus_stats")} == \
        {k: report[k] for k in ("damaged_steps", "mismatches", "matches_bus_stats")}


def test_a_packet_lost_away_from_a_damaged_chunk_is_still_a_mismatch(tmp_path):
    _record(tmp_path / "bag", end="at the stop", lost={(STEPS - 1, 2)}, complete=True, chunk_size=1536)
    partly, _ = _lost_with(_damage_a_chunk(tmp_path / "bag", "middle"))
    report = audit(tmp_path / "bag")
    assert STEPS - 1 not in partly and report["damaged_steps"] == len(partly) > 0
    assert _steps(report) == [STEPS - 1] and not report["matches_bus_stats"]


@pytest.mark.parametrize("torn", [False, True], ids=["complete file", "torn file"])
def test_a_damaged_chunk_whose_header_claims_every_time_excuses_no_mismatch_away_from_it(tmp_path, torn):
    # A step early in the run: a torn file's last step would be truncation.
    _record(tmp_path / "bag", end="at the stop", lost={(1, 2)}, complete=True, chunk_size=1536)
    chunk = _damage_a_chunk(tmp_path / "bag", "middle")
    partly, _ = _lost_with(chunk)
    path = tmp_path / "bag" / "bag_0.mcap"
    data = bytearray(path.read_bytes())
    struct.pack_into("<QQ", data, chunk.chunk_start_offset + 9, 0, 2**63)  # past its record head; no CRC covers it
    # Torn: cut in the message index after the last chunk, so no summary vouches for the chunk's range.
    path.write_bytes(bytes(data[:_last_chunk_end(path) + 5] if torn else data))
    report = audit(tmp_path / "bag")
    assert [d["offset"] for d in report["damaged_chunks"]] == [chunk.chunk_start_offset]
    assert (report["truncated"] is not None) is torn
    assert partly and 1 not in partly
    assert _steps(report) == [1] and not report["matches_bus_stats"]  # the steps it did take are still excused
    assert report["damaged_steps"] > 0


def _last_chunk_end(path: pathlib.Path) -> int:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        last = max(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    return last.chunk_start_offset + last.chunk_length


def test_messages_orphaned_by_a_damaged_chunk_are_counted_in_the_report(tmp_path, capsys):
    _record(tmp_path / "bag", end="at the stop", complete=True, chunk_size=1024)
    _damage_a_chunk(tmp_path / "bag", "first")  # it holds every channel record
    report = audit(tmp_path / "bag")
    assert report["orphaned_messages"] > 0 and report["packets"] == 0
    main([str(tmp_path / "bag")])
    assert f"{report['orphaned_messages']} later messages on channels defined only in a damaged chunk" \
        in capsys.readouterr().err


def _refusals_lost_with(chunk) -> set[int]:
    """The steps whose refused packet (_record's `refused`) `chunk` held."""
    return {step for step in range(STEPS) if chunk.message_start_time <= _at(step, 6) <= chunk.message_end_time}


def _refusals_and_a_damaged_chunk(folder: pathlib.Path, counted=lambda lost: set(range(STEPS)),
                                  range_unreadable: bool = False, missing: set[int] = frozenset()) -> set[int]:
    """A recording to the STOP with a refused packet in every step, of which a damaged middle
    chunk holds those of the steps returned (`lost`) and the recording itself lacks those of
    `missing`; the bus counted the refusals of the steps `counted(lost)`. Which steps it counted
    moves no byte, so a first recording finds the chunk."""
    probe = folder.with_name(folder.name + "_probe")
    _record(probe, end="at the stop", refused=dict.fromkeys(range(STEPS), True), lost_refused=missing, complete=True,
            chunk_size=1536)
    lost = _refusals_lost_with(_damage_a_chunk(probe, "middle"))
    assert lost and len(lost) < STEPS and not lost & missing  # else these tests test nothing
    bus_counted = counted(lost)
    _record(folder, end="at the stop", refused={s: s in bus_counted for s in range(STEPS)}, lost_refused=missing,
            complete=True, chunk_size=1536)
    assert _refusals_lost_with(_damage_a_chunk(folder, "middle", range_unreadable)) == lost
    return lost


# --- rejections over the recorded span -----------------------------------------------------------

def test_rejections_compare_over_the_span_a_late_recording_holds(tmp_path):
    _record(tmp_path / "bag", start="before a packet", end="at the stop", refused={FIRST + 3: True},
            earlier_rejections=7, complete=True)
    report = audit(tmp_path / "bag")
    assert report["stats_total_rejected"] == 8  # since the bus started: 7 the recording never saw
    assert (report["rejected_in_stats_span"], report["stats_rejected_in_span"]) == (1, 1)
    assert report["matches_bus_stats"] and main([str(tmp_path / "bag")]) == 0


def test_a_refused_packet_the_bus_did_not_count_is_a_mismatch(tmp_path):
    _record(tmp_path / "bag", start="before a packet", end="at the stop", refused={FIRST + 3: False},
            earlier_rejections=7, complete=True)
    report = audit(tmp_path / "bag")
    assert (report["rejected_in_stats_span"], report["stats_rejected_in_span"]) == (1, 0)
    assert report["mismatches"] == [] and not report["matches_bus_stats"]
    assert main([str(tmp_path / "bag")]) == 1


def test_a_malformed_packet_counts_as_one_rejection_as_the_bus_counts_it(tmp_path):
    _record(tmp_path / "bag", end="at the stop", malformed={4}, complete=True)
    report = audit(tmp_path / "bag")
    assert report["rejected"] == 1 and report["reject_reasons"] == {"malformed": 1}
    assert (report["rejected_in_stats_span"], report["stats_rejected_in_span"]) == (1, 1)
    assert report["matches_bus_stats"]


def test_refusals_a_damaged_chunk_in_the_span_held_leave_the_bag_short_of_the_bus_and_still_matching(
        tmp_path, capsys):
    lost = _refusals_and_a_damaged_chunk(tmp_path / "bag")
    report = audit(tmp_path / "bag")
    assert (report["rejected_in_stats_span"], report["stats_rejected_in_span"]) == (STEPS - len(lost), STEPS)
    assert report["rejections_lost_to_damage"] == len(lost) and report["matches_bus_stats"], report["mismatches"]
    assert main([str(tmp_path / "bag")]) == 0
    assert f"{len(lost)} of the {STEPS} rejections /bus/stats reports over the span the bag holds are not in it" \
        in capsys.readouterr().err


def test_a_damaged_chunk_excuses_no_refusal_missing_away_from_it(tmp_path):
    lost = _refusals_and_a_damaged_chunk(tmp_path / "bag", missing={0})  # step 0: far before the middle chunk
    report = audit(tmp_path / "bag")
    assert (report["rejected_in_stats_span"], report["stats_rejected_in_span"]) == (STEPS - len(lost) - 1, STEPS)
    assert report["rejections_lost_to_damage"] == len(lost) and not report["matches_bus_stats"]


def test_packets_the_recount_refuses_because_a_damaged_chunk_took_the_sim_s_reports_are_set_aside(tmp_path):
    _record(tmp_path / "bag", end="at the stop", complete=True, chunk_size=4096)  # this size's middle chunk
    _damage_a_chunk(tmp_path / "bag", "middle")  # holds sim reports the next steps' packets need
    report = audit(tmp_path / "bag")
    assert set(report["reject_reasons"]) == {"future_step"} and report["stats_rejected_in_span"] == 0
    assert report["refusals_set_aside_near_damage"] == report["rejected"] and report["rejected_in_stats_span"] == 0
    assert report["matches_bus_stats"], report["mismatches"]


def test_a_damaged_chunk_in_the_span_excuses_no_refusal_beyond_the_bus_s_count(tmp_path):
    # The bus counted neither the refusals the chunk holds nor one of the others: the bag holds one more.
    _refusals_and_a_damaged_chunk(tmp_path / "bag",
                                  lambda lost: set(range(STEPS)) - lost - {min(set(range(STEPS)) - lost)})
    report = audit(tmp_path / "bag")
    assert report["rejected_in_stats_span"] == report["stats_rejected_in_span"] + 1
    assert report["rejections_lost_to_damage"] == 0 and report["mismatches"] == [] and not report["matches_bus_stats"]


def test_a_damaged_chunk_whose_header_range_is_unreadable_takes_its_range_from_the_index(tmp_path):
    lost = _refusals_and_a_damaged_chunk(tmp_path / "bag", range_unreadable=True)
    report = audit(tmp_path / "bag")
    damaged = report["damaged_chunks"][0]
    assert damaged["start_ns"] is not None and damaged["start_ns"] <= damaged["end_ns"] < 2 ** 63
    assert (report["rejected_in_stats_span"], report["stats_rejected_in_span"], report["rejections_lost_to_damage"]) \
        == (STEPS - len(lost), STEPS, len(lost))


def test_a_damaged_chunk_of_unknown_range_may_have_held_the_refusals_the_bag_lacks(tmp_path, monkeypatch):
    lost = _refusals_and_a_damaged_chunk(tmp_path / "bag")
    contents = read_messages(tmp_path / "bag")
    # A torn file's damaged chunk whose header range is unreadable, with no whole chunk on one side, has no
    # known range (bag._bounded_times).
    contents.damaged = [dataclasses.replace(d, start_ns=None, end_ns=None) for d in contents.damaged]
    monkeypatch.setattr(audit_module, "read_messages", lambda bag: contents)
    report = audit(tmp_path / "bag")
    assert report["damaged_chunks"][0]["start_ns"] is None
    # (What its steps lost is a mismatch: a chunk of unknown range explains no step's loss.)
    assert (report["rejected_in_stats_span"], report["stats_rejected_in_span"], report["rejections_lost_to_damage"]) \
        == (STEPS - len(lost), STEPS, len(lost))


def test_refusals_missing_from_a_bag_with_no_damaged_chunk_are_a_mismatch(tmp_path):
    _record(tmp_path / "bag", end="at the stop", refused={2: True, 6: True}, lost_refused={6}, complete=True)
    report = audit(tmp_path / "bag")
    assert (report["rejected_in_stats_span"], report["stats_rejected_in_span"]) == (1, 2)
    assert report["rejections_lost_to_damage"] == 0 and report["mismatches"] == [] and not report["matches_bus_stats"]
    assert main([str(tmp_path / "bag")]) == 1


def test_a_whole_recording_compares_every_rejection_from_its_first_step(tmp_path):
    _record(tmp_path / "bag", end="at the stop", refused={0: True, 5: True}, complete=True)
    report = audit(tmp_path / "bag")
    assert (report["rejected_in_stats_span"], report["stats_rejected_in_span"]) == (2, 2)
    assert report["matches_bus_stats"]


# --- MACs ----------------------------------------------------------------------------------------

def test_without_a_key_the_audit_says_it_did_not_check_macs(tmp_path, capsys):
    _record(tmp_path / "bag", end="at the stop", key=KEY, forged_mac={(5, 2)}, complete=True)
    report = audit(tmp_path / "bag")
    assert not report["mac_checked"] and report["key_source"] is None and report["bus_authenticated"]
    assert _steps(report) == [5]  # the forged packet counted as genuine
    assert main([str(tmp_path / "bag")]) == 1
    assert "MACs NOT checked (the bus checked MACs: this audit cannot)" in capsys.readouterr().err


def test_with_the_run_s_key_file_the_audit_checks_macs_and_says_where_the_key_came_from(tmp_path, capsys):
    _record(tmp_path / "bag", end="at the stop", key=KEY, forged_mac={(5, 2)}, complete=True)
    key_file = tmp_path / "run.key"
    key_file.write_text(KEY.hex())
    assert main([str(tmp_path / "bag"), "--key-file", str(key_file)]) == 0
    err = capsys.readouterr().err
    assert f"MACs checked with the key from {key_file}" in err and "NOT checked" not in err
    report = audit(tmp_path / "bag", KEY)
    assert report["mac_checked"] and report["reject_reasons"] == {"unauthenticated": 1}
    assert not report["ended_before_stop"] and report["forged_slots"] == 0


def test_forged_bus_stats_are_refused_with_the_key_and_fool_the_audit_without_it(tmp_path):
    _record(tmp_path / "bag", end="at the stop", key=KEY, forged_stats={4}, complete=True)
    keyed = audit(tmp_path / "bag", KEY)
    assert keyed["forged_stats"] == 1 and keyed["stats_messages"] == STEPS and keyed["matches_bus_stats"]
    unkeyed = audit(tmp_path / "bag")
    assert unkeyed["forged_stats"] == 0 and _steps(unkeyed) == [4]  # the forged count replaced the bus's


def test_a_forged_stats_stamped_ahead_holds_back_none_of_the_bus_s_own(tmp_path):
    _record(tmp_path / "bag", end="at the stop", key=KEY, forged_stats={2}, forged_ahead=True, complete=True)
    report = audit(tmp_path / "bag", KEY)
    assert report["forged_stats"] == 1 and report["rejected"] == 0 and report["matches_bus_stats"], \
        report["mismatches"]


@pytest.mark.parametrize("key", [KEY, None], ids=["MAC fails", "malformed"])
def test_a_forged_slot_stamped_ahead_holds_back_none_of_the_genuine_slots_behind_it(tmp_path, key):
    # Episode 0's step 3 (one past its end) reaches the bus just after episode 1's EPISODE_START:
    # refused as wrong_episode, which the audit sees only if it replays that slot before it.
    _episodes(tmp_path / "bag", {}, key=key, opening=[(2, 0, 3)], forged_slot_ahead=3)
    report = audit(tmp_path / "bag", key)
    assert report["forged_slots"] == 1 and not report["ended_before_stop"]
    assert report["reject_reasons"] == {"wrong_episode": 1} and report["matches_bus_stats"], report["mismatches"]


def test_a_forged_sim_report_stamped_ahead_holds_back_none_of_the_sim_s_own(tmp_path):
    _record(tmp_path / "bag", end="at the stop", key=KEY, forged_acks={2}, forged_ahead=True, complete=True)
    report = audit(tmp_path / "bag", KEY)
    assert report["rejected"] == 0 and report["matches_bus_stats"], (report["reject_reasons"], report["mismatches"])


def test_malformed_bus_stats_are_counted_not_a_crash(tmp_path):
    _record(tmp_path / "bag", end="at the stop", malformed_stats={6}, complete=True)
    report = audit(tmp_path / "bag")
    assert report["forged_stats"] == 1 and _steps(report) == [6]  # its packets, and no stats of the bus


def test_a_bag_from_before_bus_stats_carried_a_mac_is_named_as_such_and_fails(tmp_path, capsys):
    _record(tmp_path / "bag", end="at the stop", stats_before_mac=True, complete=True)
    report = audit(tmp_path / "bag")
    assert report["stats_before_mac"] == report["forged_stats"] == STEPS and not report["matches_bus_stats"]
    assert main([str(tmp_path / "bag")]) == 1
    err = capsys.readouterr().err
    assert "before it carried a MAC" in err and "are malformed" not in err


def test_with_the_wrong_key_no_slot_counts_and_every_packet_is_refused(tmp_path):
    _record(tmp_path / "bag", end="at the stop", key=KEY, complete=True)
    report = audit(tmp_path / "bag", bytes(32))
    assert report["forged_slots"] == 2 and report["ended_before_stop"]  # its STOP is no evidence
    assert report["reject_reasons"] == {"unauthenticated": NUM_LIMBS * STEPS} and report["forged_stats"] == STEPS
    assert report["stats_messages"] == 0 and not report["matches_bus_stats"]  # nothing was compared


@pytest.mark.parametrize("where", ["BAG/bus.key", "FLYCNS_BUS_KEY_FILE"])
def test_a_bad_key_the_audit_finds_by_itself_is_an_audit_message_and_exit_2(tmp_path, monkeypatch, capsys, where):
    _record(tmp_path / "bag", end="at the stop", key=KEY, complete=True)
    if where == "BAG/bus.key":
        (tmp_path / "bag" / auth.RUN_KEY_FILE).write_text("not hex")
        why = f"{tmp_path / 'bag' / auth.RUN_KEY_FILE}: the bus key is not hex"
    else:
        monkeypatch.setenv(auth.KEY_FILE_ENV, str(tmp_path / "gone.key"))
        why = f"{auth.KEY_FILE_ENV}={tmp_path / 'gone.key'}: No such file or directory"
    assert main([str(tmp_path / "bag")]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.startswith(f"[audit] {why}") and "Traceback" not in err


def test_a_bad_key_file_is_refused_before_the_audit(tmp_path, capsys):
    _record(tmp_path / "bag", complete=True)
    (tmp_path / "bad.key").write_text("not hex")
    with pytest.raises(SystemExit):
        main([str(tmp_path / "bag"), "--key-file", str(tmp_path / "bad.key")])
    assert "not hex" in capsys.readouterr().err
