"""The graph's sense->act latency keeps its slow tail: late commands are timed, from the moment
their step's state began to go out."""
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
    lat.command_in(0)  # on time: 4 ms
    clock.now = 0.020
    lat.state_out(1)  # the sim moved on without a straggler of step 0
    clock.now = 0.031
    lat.command_in(0)  # that straggler: 31 ms after step 0's state
    lat.command_in(1)  # 11 ms
    assert lat.samples_ms == [4.0, 31.0, 11.0]
    s = lat.summary()
    assert s["latency_ms_max"] == 31.0 and s["latency_ms_p50"] == 11.0


def test_only_the_current_and_previous_step_are_timed_and_an_episode_starts_fresh():
    clock = FakeClock()
    lat = SenseActClock(clock)
    for step in range(3):
        lat.state_out(step)
    lat.command_in(0)  # two steps old: not a sample
    lat.command_in(7)  # a step not yet sent
    assert lat.samples_ms == [] and lat.summary() == {}
    lat.state_out(5)
    lat.summary()  # the episode ends
    lat.command_in(5)
    assert lat.samples_ms == []
