"""In-process evaluator: an exported policy folder through flycns_sim.evaluation.evaluate.

The controller is flycns_sim.policy_controller.PolicyController: the same per-node agents
(flycns_bridge.agents) the ROS limb and coordinator nodes run, so these scores are the ones the
lockstep graph reproduces bit for bit (test/graph/test_graph_parity.py). Training's batched
bus_step computes the same step (test/learning/test_learn_evaluator.py holds the two together).
"""
from __future__ import annotations

import pathlib
from dataclasses import replace

import torch

from flycns_bridge.gating import GateMode
from flycns_bridge.policy import load_policy
from flycns_sim.policy_controller import PolicyController


def load_controller(policy_dir: str | pathlib.Path, gate_mode: str | None = None) -> PolicyController:
    """Controller for a policy folder; gate_mode overrides the manifest's (e.g. "deterministic")."""
    policy = load_policy(policy_dir)
    if gate_mode is not None:
        mode = GateMode(gate_mode)
        policy = replace(policy, gate_up=replace(policy.gate_up, mode=mode),
                         gate_down=replace(policy.gate_down, mode=mode))
    return PolicyController(policy)


def evaluate_policy(policy_dir, modes=("official", "scripted"), num_resets: int = 8, steps: int = 1000,
                    noise: bool = True, seed: int = 0, gate_mode: str | None = None) -> dict:
    """{mode: EvalResult summary dict} for the exported policy, plus the settings used."""
    from flycns_sim.evaluation import evaluate

    torch.set_num_threads(1)
    out = dict(settings=dict(num_resets=num_resets, steps=steps, noise=noise, seed=seed, gate_mode=gate_mode))
    for mode in modes:
        res = evaluate(load_controller(policy_dir, gate_mode), mode=mode, num_resets=num_resets, steps=steps,
                       noise=noise, seed=seed)
        out[mode] = res.summary()
    return out
