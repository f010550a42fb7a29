"""The graph's sense->act latency keeps its slow tail: late commands are timed, from the moment
their step's state began to go out."""
import pytest

from flycns_sim.latency import SenseActClock


class FakeClock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_a_late_command_counts_from_its_own_steps_state():
    clock = FakeClock()
    lat = SenseActClock(clock)
    lat.state_out(0)
    clock.now = 0.004
    lat.command_in(0, limb=0)  # on time: 4 ms
    clock.now = 0.020
    lat.state_out(1)  # the sim moved on without limb 1's command of step 0
    clock.now = 0.031
    lat.command_in(0, limb=1)  # that straggler: 31 ms after step 0's state
    lat.command_in(1, limb=0)  # 11 ms
    assert lat.samples_ms == [4.0, 31.0, 11.0]
    s = lat.summary()
    assert s["latency_ms_max"] == 31.0 and s["latency_ms_p50"] == 11.0


def test_only_the_current_and_previous_step_are_timed_and_an_episode_starts_fresh():
    clock = FakeClock()
    lat = SenseActClock(clock)
    for step in range(3):
        lat.state_out(step)
    lat.command_in(0, limb=0)  # two steps old: not a sample
    lat.command_in(7, limb=0)  # a step not yet sent
    assert lat.samples_ms == [] and lat.summary() == {}
    lat.state_out(5)
    lat.summary()  # the episode ends
    lat.command_in(5, limb=0)
    assert lat.samples_ms == []


def test_a_limbs_repeated_command_for_a_step_adds_no_second_sample():
    clock = FakeClock()
    lat = SenseActClock(clock)
    lat.state_out(0)
    clock.now = 0.004
    lat.command_in(0, limb=2)
    clock.now = 0.020
    lat.state_out(1)
    clock.now = 0.030
    lat.command_in(0, limb=2)  # limb 2 again for step 0, late: it had answered already
    lat.command_in(1, limb=2)
    lat.command_in(1, limb=2)
    assert lat.samples_ms == pytest.approx([4.0, 10.0])
