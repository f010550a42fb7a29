"""In-process evaluator: an exported policy folder through flycns_sim.evaluation.evaluate.

The controller is flycns_sim.policy_controller.PolicyController: the same per-node agents
(flycns_bridge.agents) the ROS limb and coordinator nodes run, so these scores are the ones the
lockstep graph reproduces bit for bit (test/graph/test_graph_parity.py). Training's batched
bus_step computes the same step (test/learning/test_learn_evaluator.py holds the two together).

`evaluate_suite` runs the named evaluation conditions (CONDITIONS) a policy's manifest lacks:
the validation resets, the only ones any choice is made on, and the held-out resets under
several conditions, never used for a choice. `held_out_deterministic_gates` (send iff p >= 0.5; a
diffused policy's threshold form) is reported beside Table I, never in its place, and only for
policies whose gates are learned: a schedule or FULL has no probability to threshold.
"""
from __future__ import annotations

import math
import multiprocessing
import pathlib
import sys
import time
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, replace

import numpy as np
import torch

from flycns_bridge.bus_spec import NUM_LIMBS
from flycns_bridge.gating import GateMode, deterministic_form
from flycns_bridge.methods import method as method_spec
from flycns_bridge.policy import load_policy
from flycns_sim.config import Go1EnvConfig
from flycns_sim.episode import MODES
from flycns_sim.evaluation import EvalResult, evaluate
from flycns_sim.policy_controller import DIRECTIONS, PolicyController, sent_key

from .policy_io import add_scores, read_manifest

# Per-reset records kept in each summary (metric -> decimals), for fall rates, block means and SDs.
PER_RESET_DECIMALS = dict(S=4, bits_up=1, bits_down=1)
# Keys only summaries of the current format have; a stored condition without them is run again.
RECORD_KEYS = ("per_reset", "send_rate_up", "send_rate_down")


def load_controller(policy_dir: str | pathlib.Path, gate_mode: str | None = None) -> PolicyController:
    """Controller for a policy folder; gate_mode overrides the manifest's (e.g. "deterministic":
    for a diffused policy its threshold form, gating.deterministic_form)."""
    policy = load_policy(policy_dir)
    if gate_mode is not None:
        mode = GateMode(gate_mode)
        if mode is GateMode.DETERMINISTIC:
            mode = deterministic_form(policy.gate_up.mode)
        policy = replace(policy, gate_up=replace(policy.gate_up, mode=mode),
                         gate_down=replace(policy.gate_down, mode=mode))
    return PolicyController(policy)


def _plain(values: np.ndarray, decimals: int) -> list[float | None]:
    # None for NaN (a reset that fell before its first step has no surviving-step mean): valid JSON
    return [None if math.isnan(v) else round(float(v), decimals) for v in values]


def mode_summary(result: EvalResult) -> dict:
    """EvalResult.summary() plus per-limb send rates and the per-reset records.

    send_rate_<up|down>[i] is the mean over resets of the fraction of surviving steps on which
    limb i's packet was sent (PolicyController's gate decisions), so 1028 * sum = bits_<up|down>.
    """
    out = result.summary()
    for d in DIRECTIONS:
        out[f"send_rate_{d}"] = [round(out.pop(sent_key(d, i)), 6) for i in range(NUM_LIMBS)]
    per_reset = {key: _plain(result.per_reset[key], n) for key, n in PER_RESET_DECIMALS.items()}
    per_reset["completed"] = [bool(c) for c in result.per_reset["completed"]]
    out["per_reset"] = per_reset
    return out


def env_changes(config: Go1EnvConfig) -> dict:
    """The fields of config that differ from the default environment (a condition's statement)."""
    default = asdict(Go1EnvConfig())
    return {key: value for key, value in asdict(config).items() if value != default[key]}


def evaluate_policy(policy_dir, modes=("official", "scripted"), num_resets: int = 8, steps: int = 1000,
                    noise: bool = True, seed: int = 0, gate_mode: str | None = None,
                    config: Go1EnvConfig | None = None) -> dict:
    """{mode: summary (mode_summary)} for the exported policy, plus the settings used."""
    torch.set_num_threads(1)
    out = dict(settings=dict(num_resets=num_resets, steps=steps, noise=noise, seed=seed, gate_mode=gate_mode))
    if config is not None and env_changes(config):
        out["settings"]["env"] = env_changes(config)
    for mode in modes:
        res = evaluate(load_controller(policy_dir, gate_mode), mode=mode, num_resets=num_resets, steps=steps,
                       noise=noise, seed=seed, config=config)
        out[mode] = mode_summary(res)
    return out


@dataclass(frozen=True)
class Condition:
    """Resets and environment of one evaluation condition (both modes are always run)."""

    seeds: tuple[int, ...]
    resets: int
    steps: int = 1000
    noise: bool = True
    config: Go1EnvConfig | None = None
    per_seed: bool = True  # stored as {seed: scores}; False: the one seed's scores directly
    gate_mode: str | None = None  # overrides the manifest's gates (load_controller); learned gates only

    def applies_to(self, manifest: dict) -> bool:
        return self.gate_mode is None or method_spec(manifest["method"]).learned_gates


VALIDATION = Condition(seeds=(100,), resets=16, per_seed=False)  # the only resets any choice is made on
# More validation resets, for choices between policies too close for 16 (policies/DEFAULT: seed 100's
# and these pooled, 64 per mode); seed 100 alone stays what a PERIODIC entry is calibrated on.
VALIDATION_WIDE = Condition(seeds=(101, 102, 103), resets=16)
HELD_OUT_SEEDS = (1000, 1001, 1002, 1003)  # never used for a choice
HELD_OUT_RESETS = 16
# Enough iterations that the Newton solver stops on its tolerance: see Go1EnvConfig.solver_iterations.
SOLVER_CONVERGED = replace(Go1EnvConfig(), solver_iterations=50, solver_ls_iterations=50)
DOMAIN_RANDOMIZATION = replace(Go1EnvConfig(), domain_randomization=replace(
    Go1EnvConfig().domain_randomization, enable=True))
CONDITIONS = {
    "validation": VALIDATION,
    "validation_wide": VALIDATION_WIDE,
    "held_out": Condition(HELD_OUT_SEEDS, HELD_OUT_RESETS),
    "held_out_noise_off": Condition(HELD_OUT_SEEDS, HELD_OUT_RESETS, noise=False),
    "held_out_solver_converged": Condition(HELD_OUT_SEEDS, HELD_OUT_RESETS, config=SOLVER_CONVERGED),
    "held_out_domain_randomization": Condition(HELD_OUT_SEEDS, HELD_OUT_RESETS, config=DOMAIN_RANDOMIZATION),
    "held_out_deterministic_gates": Condition(HELD_OUT_SEEDS, HELD_OUT_RESETS, gate_mode=GateMode.DETERMINISTIC.value),
}


def condition_key(name: str) -> str:
    """The manifest key of a condition; short names ("noise_off") mean the held-out one."""
    key = name if name in CONDITIONS else f"held_out_{name}"
    if key not in CONDITIONS:
        raise ValueError(f"unknown condition {name!r}; known: {', '.join(CONDITIONS)}")
    return key


def _evaluate_unit(unit: tuple[str, Condition, int, str]) -> dict:
    """One seed and mode of a condition (evaluate_policy); a unit depends on nothing but its
    arguments, so units give the same numbers in any process and order."""
    policy_dir, cond, seed, mode = unit
    return evaluate_policy(policy_dir, (mode,), num_resets=cond.resets, steps=cond.steps, noise=cond.noise,
                           seed=seed, gate_mode=cond.gate_mode, config=cond.config)


def evaluate_condition(policy_dir: str | pathlib.Path, name: str, map_units: Callable = map) -> dict:
    """Scores of one condition, in the manifest's layout; each settings names the condition.
    map_units runs the (seed, mode) units: map here, or a process pool's map (evaluate_suite)."""
    cond = CONDITIONS[name]
    units = [(str(policy_dir), cond, seed, mode) for seed in cond.seeds for mode in MODES]
    results = dict(zip([(seed, mode) for _, _, seed, mode in units], map_units(_evaluate_unit, units)))
    runs = {}
    for seed in cond.seeds:
        scores = dict(settings={**results[seed, MODES[0]]["settings"], "condition": name})
        scores.update({mode: results[seed, mode][mode] for mode in MODES})
        runs[str(seed)] = scores
    return runs if cond.per_seed else runs[str(cond.seeds[0])]


def is_complete(stored: dict | None, cond: Condition) -> bool:
    """Whether a stored condition has every seed, both modes, in the current record format."""
    if stored is None:
        return False
    runs = [stored.get(str(s)) for s in cond.seeds] if cond.per_seed else [stored]
    return all(run is not None and all(key in run.get(mode, {}) for mode in MODES for key in RECORD_KEYS)
               for run in runs)


def pooled_summary(scores: dict, cond: Condition) -> dict:
    """Per mode over all resets of a condition: mean S, falls (resets not completed), bits/step."""
    runs = list(scores.values()) if cond.per_seed else [scores]
    out = {}
    for mode in MODES:
        def pool(key: str) -> list:
            return [v for run in runs for v in run[mode]["per_reset"][key]]

        def mean(key: str) -> float:
            return float(np.nanmean(np.array(pool(key), dtype=float)))

        out[mode] = dict(S=mean("S"), falls=pool("completed").count(False), resets=len(pool("S")),
                         bits_up=mean("bits_up"), bits_down=mean("bits_down"))
    return out


def evaluate_suite(policy_dir: str | pathlib.Path, conditions: Iterable[str] = tuple(CONDITIONS),
                   force: bool = False, write: bool = True, workers: int = 1) -> dict[str, dict]:
    """Evaluate the named conditions the manifest lacks (all of them with force).

    With write, each condition is stored in manifest.json as soon as it is done (a rename, see
    policy_io.write_manifest), so an interrupted suite keeps what it finished and resumes there.
    workers > 1 runs each condition's (seed, mode) units in that many processes: the controller is
    one thread, so one process leaves the second core idle. Returns {condition: scores} of the
    conditions evaluated; logs one line per condition to stderr.
    """
    if workers <= 1:
        return _run_conditions(policy_dir, conditions, force, write, map)
    # spawned, not forked: torch's thread pools do not survive a fork
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        return _run_conditions(policy_dir, conditions, force, write, pool.map)


def _run_conditions(policy_dir, conditions: Iterable[str], force: bool, write: bool, map_units: Callable) -> dict:
    manifest = read_manifest(policy_dir)
    stored = manifest.get("evaluation", {})
    done = {}
    for name in map(condition_key, conditions):
        if not CONDITIONS[name].applies_to(manifest):
            print(f"[suite] {policy_dir} {name}: not for a {manifest['method']} policy, skipped", file=sys.stderr,
                  flush=True)
            continue
        if not force and is_complete(stored.get(name), CONDITIONS[name]):
            print(f"[suite] {policy_dir} {name}: stored, skipped", file=sys.stderr, flush=True)
            continue
        start = time.monotonic()
        done[name] = evaluate_condition(policy_dir, name, map_units)
        if write:
            add_scores(policy_dir, {name: done[name]})
        summary = "; ".join(f"{mode} S {p['S']:.3f} falls {p['falls']}/{p['resets']} bits {p['bits_up']:.0f}/"
                            f"{p['bits_down']:.0f}" for mode, p in pooled_summary(done[name], CONDITIONS[name]).items())
        print(f"[suite] {policy_dir} {name}: {summary} ({time.monotonic() - start:.0f} s)", file=sys.stderr,
              flush=True)
    return done
