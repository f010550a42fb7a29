"""Sense->act latency of the graph: from the sim starting to publish a step's state to each limb
command for that step arriving, late ones (for the step before, in realtime) included."""
from __future__ import annotations

import time

import numpy as np


class SenseActClock:
    """Per-episode latency samples, in ms. Only the current and the previous step are timed: a
    command older than that answers a state the sim has long dropped and is not one the figures miss."""

    def __init__(self, clock=time.perf_counter) -> None:
        self._clock = clock
        self._sent: dict[int, float] = {}
        self.samples_ms: list[float] = []

    def state_out(self, step: int) -> None:
        """Step `step`'s state begins to go out."""
        self._sent = {s: t for s, t in self._sent.items() if s == step - 1}
        self._sent[step] = self._clock()

    def command_in(self, step: int) -> None:
        """A limb's command for `step` arrived (each limb's first one per step: the caller checks)."""
        if step in self._sent:
            self.samples_ms.append((self._clock() - self._sent[step]) * 1e3)

    def summary(self) -> dict[str, float]:
        """p50, p99 and max of this episode's samples (nothing without samples), then a fresh start."""
        lat, self.samples_ms, self._sent = np.asarray(self.samples_ms), [], {}
        if not lat.size:
            return {}
        return dict(latency_ms_p50=float(np.percentile(lat, 50)), latency_ms_p99=float(np.percentile(lat, 99)),
                    latency_ms_max=float(lat.max()))
