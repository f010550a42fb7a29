"""Numeric precision of training: float32 throughout, or bf16 matrix products on the CPU.

Under ``bf16`` the hidden layers' matrix products run in bfloat16 (oneDNN sends them to the
CPU's AMX units where it has them) while the master weights, the optimizer and every output
head stay float32: ``model.FullPrecisionLinear`` computes the last layer of the critic, the
motor head and the routers in float32, so the value, the action mean and the gate logits are
not rounded to bf16's 8-bit mantissa (a value of 4 would carry a step of 0.03, the size of a
step's reward). Log-probabilities, the ratio, advantages, the Lagrangian and KL terms and all
loss reductions are computed outside the autocast region, in float32. Exported artifacts and
the ROS graph always run float32.
"""
from __future__ import annotations

import torch

PRECISIONS = ("fp32", "bf16")


def autocast(precision: str) -> torch.autocast:
    """The autocast region of the network forward passes for `precision` (a no-op for fp32)."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, not {precision!r}")
    return torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16")
