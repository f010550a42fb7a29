"""In-process evaluator: loads the EXPORTED artifacts (torch.jit.load) of a policy folder and runs
them with the flycns_bridge gates and caches through flycns_sim.evaluation.evaluate.

This is the reference the ROS graph must reproduce step for step: the controller below calls
flycns_learning.bus.bus_step, the same causal step logic training uses, with the gate mode,
p_min and gate seed of the manifest. Batched over resets; reports bits up/down per step.
"""
from __future__ import annotations

import json
import pathlib

import numpy as np
import torch

from flycns_bridge.bus_spec import BITS_PER_PACKET, Direction
from flycns_sim.observation import split_observation

from .bus import BusState, GateConfig, SampledGates, bus_step


class CentralController:
    def __init__(self, central):
        self.central = central

    @torch.no_grad()
    def __call__(self, obs: dict, step: int):
        return self.central(torch.from_numpy(np.asarray(obs["state"], dtype=np.float32))).numpy()


class ModularController:
    """controller.reset(episode_ids) then controller(obs, step) -> (actions (N,12), {bits_up, bits_down})."""

    def __init__(self, limb, coordinator, gates: GateConfig):
        self.limb, self.coordinator, self.gates = limb, coordinator, gates
        self.episode_ids: np.ndarray | None = None
        self.bus: BusState | None = None

    def reset(self, episode_ids: np.ndarray) -> None:
        self.episode_ids = np.asarray(episode_ids, dtype=np.int64)
        self.bus = BusState.initial(len(self.episode_ids))

    @torch.no_grad()
    def __call__(self, obs: dict, step: int):
        state = torch.from_numpy(np.asarray(obs["state"], dtype=np.float32))
        n = state.shape[0]
        if self.bus is None or self.bus.up_msg.shape[0] != n:
            self.reset(np.arange(n) if self.episode_ids is None or len(self.episode_ids) != n else self.episode_ids)
        steps = np.full(n, int(step), dtype=np.int64)
        limb_obs, global_obs = split_observation(state)
        out = bus_step(self.limb, self.coordinator, limb_obs, global_obs, self.bus,
                       SampledGates(self.gates, Direction.ASCENDING, self.episode_ids, steps),
                       SampledGates(self.gates, Direction.DESCENDING, self.episode_ids, steps))
        self.bus = out.state
        info = dict(bits_up=(BITS_PER_PACKET * out.g_up.sum(-1)).numpy().astype(np.int64),
                    bits_down=(BITS_PER_PACKET * out.g_down.sum(-1)).numpy().astype(np.int64))
        return out.action_mean.numpy(), info


def gate_config_from_manifest(m: dict, mode: str | None = None) -> GateConfig:
    g = m.get("gates", {})
    return GateConfig(mode=mode or g.get("mode", "full"), p_min=float(g.get("p_min", 0.0)), seed=int(g.get("seed", 0)),
                      rate_up=float(g.get("rate_up", 1.0)), rate_down=float(g.get("rate_down", 1.0)))


def load_controller(policy_dir: str | pathlib.Path, gate_mode: str | None = None):
    """Controller for a policy folder; gate_mode overrides the manifest's (e.g. "deterministic")."""
    d = pathlib.Path(policy_dir)
    m = json.loads((d / "manifest.json").read_text())
    if m["method"] == "central":
        return CentralController(torch.jit.load(str(d / "central.pt")))
    limb = torch.jit.load(str(d / "limb.pt"))
    coord = torch.jit.load(str(d / "coordinator.pt"))
    return ModularController(limb, coord, gate_config_from_manifest(m, gate_mode))


def evaluate_policy(policy_dir, modes=("official", "scripted"), num_resets: int = 8, steps: int = 1000,
                    noise: bool = True, seed: int = 0, gate_mode: str | None = None) -> dict:
    """{mode: EvalResult summary dict} for the exported policy, plus the settings used."""
    from flycns_sim.evaluation import evaluate

    torch.set_num_threads(1)
    out = dict(settings=dict(num_resets=num_resets, steps=steps, noise=noise, seed=seed, gate_mode=gate_mode))
    for mode in modes:
        ctrl = load_controller(policy_dir, gate_mode)
        res = evaluate(ctrl, mode=mode, num_resets=num_resets, steps=steps, noise=noise, seed=seed)
        out[mode] = res.summary()
    return out
