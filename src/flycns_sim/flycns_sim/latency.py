"""Sense->act latency of the graph: from the sim starting to publish a step's state to each limb
command for that step arriving, late ones (for the step before, in realtime) included."""
from __future__ import annotations

import time
from typing import Callable

import numpy as np


class SenseActClock:
    """Per-episode latency samples, in ms. Only the current and the previous step are timed: a
    command older than that answers a state the sim has long dropped and is not one the figures miss.
    Each limb's first command for a step is its answer; a repeat adds no sample."""

    def __init__(self, clock: Callable[[], float] = time.perf_counter) -> None:
        self._clock = clock
        self._sent: dict[int, tuple[float, set[int]]] = {}  # step -> (when its state went out, limbs timed)
        self.samples_ms: list[float] = []

    def state_out(self, step: int) -> None:
        """Step `step`'s state begins to go out."""
        self._sent = {s: sent for s, sent in self._sent.items() if s == step - 1}
        self._sent[step] = (self._clock(), set())

    def command_in(self, step: int, limb: int) -> None:
        """Limb `limb`'s command for `step` arrived."""
        if step not in self._sent:
            return
        sent_at, timed = self._sent[step]
        if limb not in timed:
            timed.add(limb)
            self.samples_ms.append((self._clock() - sent_at) * 1e3)

    def summary(self) -> dict[str, float]:
        """p50, p99 and max of this episode's samples (nothing without samples), then a fresh start."""
        lat, self.samples_ms, self._sent = np.asarray(self.samples_ms), [], {}
        if not lat.size:
            return {}
        return dict(latency_ms_p50=float(np.percentile(lat, 50)), latency_ms_p99=float(np.percentile(lat, 99)),
                    latency_ms_max=float(lat.max()))
