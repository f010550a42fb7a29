"""The budget curriculum, shared by PPO (the p_min floor, paper §III-E) and gated DAgger."""
from __future__ import annotations


def linear_decay(x: float, start: float, end: float) -> float:
    """1 until `start`, then linearly to 0 at `end` (fractions of a run); 0 from the start when end <= start."""
    if end <= start:
        return 0.0
    if x <= start:
        return 1.0
    return max(0.0, 1.0 - (x - start) / (end - start))


def working_budget(budget: float, floor: float) -> float:
    """B_t = B + (1 - B) floor: FULL at floor 1, the target B at floor 0. With the send probability
    floored at p_min = floor the constraint mean(p) <= B_t stays feasible at every stage."""
    return budget + (1.0 - budget) * floor
