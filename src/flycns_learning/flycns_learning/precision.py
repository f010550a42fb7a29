"""Numeric precision of training: float32 throughout, or bf16 matrix products on the CPU.

Under ``bf16`` the hidden layers' matrix products run in bfloat16 (oneDNN sends them to the
CPU's AMX units where it has them) while the master weights, the optimizer and every output
head stay float32: ``model.FullPrecisionLinear`` computes the last layer of the critic, the
motor head and the routers in float32, so the value, the action mean and the gate logits are
not rounded to bf16's 8-bit mantissa (a value of 4 would carry a step of 0.03, the size of a
step's reward). Log-probabilities, the ratio, advantages, the Lagrangian and KL terms and all
loss reductions are computed outside the autocast region, in float32. Exported artifacts and
the ROS graph always run float32.

bf16 pays only on a CPU that multiplies bf16 natively (AMX tiles or AVX-512 BF16): elsewhere
oneDNN emulates it, and a 4096x256 by 256x256 product on one thread took 391 ms in bf16
against 8 ms in float32 on an AVX2-only AMD EPYC (docs/toolchain.md). So ``auto``, the default, picks bf16 only where it is native.
"""
from __future__ import annotations

import torch

PRECISIONS = ("fp32", "bf16")
REQUESTS = ("auto", *PRECISIONS)  # what a config or the command line may ask for


def native_bf16() -> bool:
    """Whether this CPU multiplies bf16 matrices in hardware (AMX tiles or AVX-512 BF16)."""
    return torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported()


def resolve(requested: str) -> str:
    """The precision a run trains in: `requested`, with ``auto`` made bf16 where native_bf16(),
    else fp32."""
    if requested not in REQUESTS:
        raise ValueError(f"precision must be one of {REQUESTS}, not {requested!r}")
    if requested == "auto":
        return "bf16" if native_bf16() else "fp32"
    return requested


def autocast(precision: str) -> torch.autocast:
    """The autocast region of the network forward passes for `precision` (a no-op for fp32)."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, not {precision!r}")
    return torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16")
