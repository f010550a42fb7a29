"""Per-node CPU per step from /proc samples: interpolation, the exit tolerance, unmeasured nodes."""
import numpy as np

from flycns_bringup.launcher import Proc, cpu_ms_per_step


def _proc(name, samples):
    p = Proc(name=name, popen=None, log=None)
    p.cpu = list(samples)
    return p


def test_cpu_per_step_interpolates_between_the_first_and_last_step_close():
    closes = np.array([1.0, 2.0, 3.0])  # 2 steps
    busy = _proc("bus", [(0.5, 0.0), (1.5, 0.1), (3.5, 0.3)])  # 0.1 CPU s per wall s from 0.5 s on
    out = cpu_ms_per_step([busy], closes)
    assert out == {"bus": 100.0, "total": 100.0}  # 0.2 CPU s over 2 steps


def test_a_node_that_exits_just_before_the_last_close_still_counts_but_a_starved_one_does_not():
    closes = np.array([1.0, 2.0, 3.0])
    exited = _proc("limb_0", [(0.5, 0.0), (2.9, 0.24)])  # last sample 0.1 s before the last close
    starved = _proc("limb_1", [(0.5, 0.0), (2.0, 0.1)])  # nothing sampled in the last second
    out = cpu_ms_per_step([exited, starved], closes)
    assert out["limb_0"] > 0 and out["unmeasured"] == ["limb_1"] and "total" not in out
