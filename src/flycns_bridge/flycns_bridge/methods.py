"""The methods of the paper and what each one is made of: the one table that training, export,
policy loading and the command line read."""
from __future__ import annotations

from dataclasses import dataclass

from .gating import GateMode


@dataclass(frozen=True)
class Method:
    name: str
    modular: bool  # limb and coordinator modules on a bus (else one central actor, no bus)
    learned_gates: bool  # routers decide when to send, under the budget and the p_min curriculum
    gate_mode: GateMode  # how the exported gates decide
    prior_beta: float = 0.0  # default weight of the connectome prior KL(rho || p_bio)


METHODS: dict[str, Method] = {m.name: m for m in (
    Method("central", modular=False, learned_gates=False, gate_mode=GateMode.FULL),
    Method("full", modular=True, learned_gates=False, gate_mode=GateMode.FULL),
    Method("asym", modular=True, learned_gates=True, gate_mode=GateMode.STOCHASTIC),
    Method("periodic", modular=True, learned_gates=False, gate_mode=GateMode.PERIODIC),
    Method("flycns", modular=True, learned_gates=True, gate_mode=GateMode.STOCHASTIC, prior_beta=0.01),
)}


def method(name: str) -> Method:
    """The method called `name`; an unknown name raises ValueError listing the known ones."""
    try:
        return METHODS[name]
    except KeyError:
        raise ValueError(f"method {name!r} is not one of {list(METHODS)}") from None
