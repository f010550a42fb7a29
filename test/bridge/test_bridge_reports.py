"""When a receiver may go on with a step, and which packets it then uses (flycns_bridge.reports)."""
from flycns_bridge.reports import ReportBook


def test_a_step_is_ready_once_every_sender_has_reported_by_packet_or_silence():
    book = ReportBook(range(4))
    book.packet(2, 7, "p2")
    for limb in (0, 1):
        book.silent(limb, 7)
    assert not book.ready(7)  # limb 3 has not reported: its packet may be on its way
    book.silent(3, 7)
    assert book.ready(7)
    assert book.take(7) == {2: "p2"}


def test_reports_of_the_next_step_wait_while_the_current_one_is_incomplete():
    book = ReportBook(range(2))
    book.packet(0, 5, "a5")
    book.packet(0, 6, "a6")  # realtime: a sender already on the next step
    book.silent(1, 6)
    assert not book.ready(5) and book.ready(6)
    book.slot_closed(5)  # the deadline of step 5 passed without limb 1's report
    assert book.ready(5)
    assert book.take(5) == {0: "a5"}
    assert book.take(6) == {0: "a6"}  # step 6's reports survived the close of step 5


def test_a_packet_that_missed_its_step_is_used_at_the_next():
    book = ReportBook([1])
    book.slot_closed(3)
    assert book.take(3) == {}  # the deadline passed with nothing from limb 1
    book.packet(1, 3, "late")
    book.silent(1, 4)
    assert book.take(4) == {1: "late"}
    book.silent(1, 5)
    assert book.take(5) == {}  # used once, then forgotten
    book.packet(1, 4, "two late")  # came after step 5 was taken: stale by the next step
    book.silent(1, 6)
    assert book.take(6) == {}


def test_reset_forgets_the_previous_episode():
    book = ReportBook([0])
    book.packet(0, 9, "old")
    book.reset()
    assert not book.ready(9)
    book.silent(0, 0)
    assert book.take(0) == {}
