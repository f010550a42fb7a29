"""The bus schedule without ROS: how it closes steps from the senders' reports, in order, also
when they reach it late, what it asks the bus node to publish, and how a run ends."""
import pytest
from packets import PACKETS, raw

from flycns_bridge import codec
from flycns_bridge.bus_spec import ALL_LIMBS, NUM_LIMBS, Direction, Phase
from flycns_bridge.schedule import (
    INCOMPLETE_CLOSE_S,
    BusSchedule,
    PublishSlot,
    PublishStats,
    StartTicks,
    StopRun,
    WakeTicks,
    parse_episodes,
    realtime_timing,
)

MODULAR = {"sim", "coordinator", *(f"limb_{i}" for i in range(NUM_LIMBS))}


def _schedule(episodes=(0,), realtime=False) -> BusSchedule:
    s = BusSchedule(list(episodes), MODULAR, modular=True, realtime=realtime, period=0.02, packet_codec=PACKETS,
                    key=None)
    s.start_episode(0.0)
    for name in sorted(MODULAR):
        s.on_ack(name, step=0, phase=Phase.EPISODE_START, now=0.0)
    return s


def _packet(s: BusSchedule, direction: Direction, limb: int, step: int, now: float = 0.0, episode: int | None = None,
            stamp_ns: int = 0):
    data = raw(step, limb, direction, episode=s.episode if episode is None else episode, stamp_ns=stamp_ns)
    return s.on_packet(data, direction, limb, now)


def _sense(s: BusSchedule, step: int, over: bool = False, now: float = 0.0) -> list:
    return s.on_ack("sim", step=step, phase=Phase.SENSE, episode_over=over, now=now)


def _closed(actions: list) -> list[int]:
    return [a.stats.step for a in actions if isinstance(a, PublishStats)]


def test_the_handshake_opens_step_0_once_every_node_has_answered():
    s = BusSchedule([0], MODULAR, modular=True, realtime=True, period=0.02, packet_codec=PACKETS, key=None)
    assert s.start_episode(0.0) == [PublishSlot(Phase.EPISODE_START, 0)]
    for name in sorted(MODULAR - {"sim"}):
        assert s.on_ack(name, step=0, phase=Phase.EPISODE_START, now=0.0) == []
    assert s.missing() == ["sim"]
    assert s.on_ack("sim", step=0, phase=Phase.EPISODE_START, now=0.0) == [PublishSlot(Phase.SENSE, 0), StartTicks()]
    assert s.step == 0


def test_lockstep_closes_full_and_gated_steps_without_publishing_a_slot():
    """Receivers hear the senders' packets and acks themselves: the bus only meters and closes."""
    s = _schedule()
    actions = _sense(s, 0)
    for limb in range(NUM_LIMBS):
        actions += _packet(s, Direction.ASCENDING, limb, 0)[1]
        actions += _packet(s, Direction.DESCENDING, limb, 0)[1]
    assert (s.ascend_closed, s.descend_closed) == (0, 0)
    actions += _sense(s, 1)
    _packet(s, Direction.ASCENDING, 2, 1)
    for limb in (0, 1, 3):
        s.on_ack(f"limb_{limb}", step=1, phase=Phase.ASCEND, limb=limb, now=0.0)
    assert s.ascend_closed == 1 and s.descend_closed == 0  # the coordinator has not reported
    _packet(s, Direction.DESCENDING, 1, 1)
    s.on_ack("coordinator", step=1, phase=Phase.DESCEND, sent_mask=0b0010, now=0.0)
    assert s.descend_closed == 1
    actions += _sense(s, 2)
    assert not [a for a in actions if isinstance(a, PublishSlot)]
    assert [h.step for h in s.history] == [0, 1]
    assert [h.bits for h in s.history] == [[4 * 1028, 4 * 1028], [1028, 1028]]


def test_reports_read_after_the_sim_moved_on_still_close_their_step_in_order():
    s = _schedule()
    _sense(s, 0)
    _sense(s, 1)  # nobody waited for the bus to read step 0's packets: the sim ran ahead
    assert s.history == []  # step 0 is not closed before its packets are counted
    for step in (0, 1):
        for limb in range(NUM_LIMBS):
            _packet(s, Direction.ASCENDING, limb, step)
    assert s.ascend_closed == 1 and s.descend_closed == -1
    _sense(s, 2)
    closed = []
    for step in (0, 1):
        for limb in range(NUM_LIMBS):
            closed += _closed(_packet(s, Direction.DESCENDING, limb, step)[1])
    assert closed == [0, 1] and s.descend_closed == 1
    assert all(h.packets == [4, 4] for h in s.history)


def test_a_step_whose_reports_never_come_closes_after_the_grace_without_them():
    s = _schedule()
    _sense(s, 0, now=0.0)
    _sense(s, 1, now=0.1)  # step 0: no packet, no ack (lost on a best-effort topic)
    assert s.try_close(0.1 + INCOMPLETE_CLOSE_S / 2) == []
    assert _closed(s.try_close(0.1 + INCOMPLETE_CLOSE_S + 0.01)) == [0]
    assert s.history[0].packets == [0, 0]


def test_the_last_episode_s_end_stops_the_run_and_an_earlier_one_starts_the_next():
    s = _schedule(episodes=(4, 9))
    _sense(s, 0)
    for limb in range(NUM_LIMBS):
        _packet(s, Direction.ASCENDING, limb, 0)
        _packet(s, Direction.DESCENDING, limb, 0)
    actions = _sense(s, 1, over=True)
    assert _closed(actions) == [0] and PublishSlot(Phase.EPISODE_START, 0) in actions
    assert s.episode == 9 and s.handshaking
    for name in sorted(MODULAR):
        s.on_ack(name, step=0, phase=Phase.EPISODE_START, now=0.0)
    assert _sense(s, 0, over=True) == [StopRun()]  # it ended before its first step


def test_refused_packets_are_counted_and_leave_the_schedule_alone():
    s = _schedule()
    _sense(s, 0)
    rejection, actions = _packet(s, Direction.ASCENDING, 1, 0, episode=7)  # another episode's
    assert rejection.reason == codec.RejectReason.WRONG_EPISODE and actions == [] and s.ascended == {}
    rejection, _ = _packet(s, Direction.ASCENDING, 1, 40)  # far ahead of the sim
    assert rejection.reason == codec.RejectReason.FUTURE_STEP and s.ascended == {}
    _packet(s, Direction.ASCENDING, 1, 0)
    rejection, _ = _packet(s, Direction.ASCENDING, 1, 0)
    assert rejection is not None and rejection.reason == codec.RejectReason.DUPLICATE_STEP
    assert s.ascended == {0: {1: True}}


def test_realtime_slots_close_with_the_mask_of_what_the_bus_holds():
    s = _schedule(realtime=True)
    _sense(s, 0)
    s.set_deadlines(0, 1_000, 2_000)
    woke = []
    for limb in (0, 2):
        woke += _packet(s, Direction.ASCENDING, limb, 0)[1]
    assert not s.ascending_complete(0) and WakeTicks() not in woke
    assert s.close_ascending(0) == 0b0101
    for limb in range(NUM_LIMBS):
        _packet(s, Direction.DESCENDING, limb, 0)
    assert s.descending_reported(0)  # all four packets are the coordinator's report
    assert s.close_descending(0) == ALL_LIMBS
    assert s.deadline(0, Phase.ACT) == 2_000


def test_a_realtime_packet_stamped_after_its_deadline_is_a_miss():
    s = _schedule(realtime=True)
    _sense(s, 0)
    s.set_deadlines(0, 1_000, 2_000)
    assert _packet(s, Direction.ASCENDING, 3, 0, stamp_ns=1_500)[0] is None
    assert s.meter.stats(0, 0).missed_deadline == 1


@pytest.mark.parametrize("phase", [Phase.ASCEND, Phase.DESCEND])
def test_a_report_for_a_closed_slot_is_ignored(phase):
    s = _schedule()
    _sense(s, 0)
    for limb in range(NUM_LIMBS):
        _packet(s, Direction.ASCENDING, limb, 0)
        _packet(s, Direction.DESCENDING, limb, 0)
    before = (dict(s.ascended), dict(s.descended))
    s.on_ack("limb_1" if phase == Phase.ASCEND else "coordinator", step=0, phase=phase, limb=1, now=0.0)
    assert (s.ascended, s.descended) == before


def _second_episode_starting(expected: set[str], realtime: bool = False) -> BusSchedule:
    """A run of episodes 0 and 1 whose episode 0 has ended: episode 1's start is unanswered."""
    s = BusSchedule([0, 1], expected, modular=True, realtime=realtime, period=0.02, packet_codec=PACKETS, key=None)
    s.start_episode(0.0)
    for name in sorted(expected):
        s.on_ack(name, step=0, phase=Phase.EPISODE_START, now=0.0)
    actions = _sense(s, 0, over=True) + s.try_close(2 * s.period)  # realtime closes it two periods on
    assert PublishSlot(Phase.EPISODE_START, 0) in actions and (s.episode_index, s.episode) == (1, 1)
    assert s.handshaking
    return s


def test_an_episode_whose_start_a_dead_limb_never_answers_runs_without_it_in_realtime_only():
    for realtime, expect_stop in ((True, False), (False, True)):
        s = _second_episode_starting(MODULAR | {"recorder"}, realtime)  # the run has been under way
        for name in sorted(MODULAR - {"limb_1"}):
            s.on_ack(name, step=0, phase=Phase.EPISODE_START, now=0.0)
        assert s.watchdog(5.0, handshake_timeout=10.0, step_timeout=10.0) == []
        actions = s.watchdog(11.0, handshake_timeout=10.0, step_timeout=10.0)
        assert any(isinstance(a, StopRun) and a.error for a in actions) == expect_stop
        if not expect_stop:
            assert PublishSlot(Phase.SENSE, 0) in actions and not s.handshaking
            assert s.excused == {"limb_1", "recorder"}


def test_a_later_episode_starts_at_once_without_a_missable_node_that_left_the_ros_graph():
    s = _second_episode_starting(MODULAR | {"recorder"})
    for name in sorted(MODULAR):
        s.on_ack(name, step=0, phase=Phase.EPISODE_START, now=0.0)
    # still listed (restarted, or a killed node whose DDS lease runs on): it gets the timeout
    assert s.watchdog(0.1, handshake_timeout=10.0, step_timeout=10.0, gone=frozenset()) == []
    actions = s.watchdog(0.2, handshake_timeout=10.0, step_timeout=10.0, gone=frozenset({"recorder"}))
    assert PublishSlot(Phase.SENSE, 0) in actions and s.excused == {"recorder"}


def test_a_gone_node_that_may_not_be_missed_still_stops_the_run_only_at_the_timeout():
    s = _second_episode_starting(MODULAR)
    for name in sorted(MODULAR - {"limb_2"}):
        s.on_ack(name, step=0, phase=Phase.EPISODE_START, now=0.0)
    assert s.watchdog(0.2, handshake_timeout=10.0, step_timeout=10.0, gone=frozenset({"limb_2"})) == []
    (stop,) = s.watchdog(11.0, handshake_timeout=10.0, step_timeout=10.0, gone=frozenset({"limb_2"}))
    assert isinstance(stop, StopRun) and "limb_2" in stop.error


def test_a_lockstep_run_without_progress_stops_with_whose_report_it_waits_for():
    s = _schedule()
    _sense(s, 0, now=0.0)
    (stop,) = s.watchdog(11.0, handshake_timeout=10.0, step_timeout=10.0)
    assert isinstance(stop, StopRun) and "limb_0 ascend of step 0" in stop.error


@pytest.mark.parametrize("text, match", [("abc", "neither an episode id nor a range"), ("-1", "neither"),
                                         ("0,7-3", "runs backwards"), ("", "no episodes")])
def test_episode_ids_that_are_not_ids_or_ranges_are_refused_with_the_part_named(text, match):
    with pytest.raises(ValueError, match=match):
        parse_episodes(text)


def test_the_realtime_timing_is_the_period_and_the_slots_offsets_within_it():
    assert realtime_timing() == (0.02, 0.3, 0.6)
    assert realtime_timing("100", "0.25", act_offset="0.5") == (0.01, 0.25, 0.5)  # as parameters arrive


@pytest.mark.parametrize("timing, match", [
    ({"rate_hz": 0}, "rate_hz 0.0: must be positive"), ({"rate_hz": "inf"}, "rate_hz inf"),
    ({"rate_hz": "nan"}, "rate_hz nan"), ({"rate_hz": "fast"}, "rate_hz='fast'"),
    ({"descend_offset": 0.7}, "descend_offset 0.7, act_offset 0.6"), ({"act_offset": 1.0}, "act_offset 1.0"),
    ({"descend_offset": 0.0}, "need 0 < descend < act < 1")])
def test_realtime_timing_the_bus_cannot_run_with_is_refused_naming_the_parameter(timing, match):
    with pytest.raises(ValueError, match=match):
        realtime_timing(**timing)
