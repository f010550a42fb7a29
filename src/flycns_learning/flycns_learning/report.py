"""Table I and its figures, rebuilt from what is stored: nothing is evaluated here.

Reads policies/*/manifest.json (not policies/archive/), sweep/curves/*.csv and the paper's Table I
(data/flycns_paper_results.csv), and writes to --out (default docs/results/):

  table1.md, table1.csv          Table I on the held-out resets (manifest `evaluation.held_out`):
                                 one row per method x budget x mode, the paper's numbers beside ours
  validation.md, validation.csv  every other stored score (validation, earlier protocols): resets
                                 that choices were made on, so never part of Table I
  s_vs_bits.png                  S against bits/step, both modes, the paper's points overlaid
  learning_curves_b025.png       the trainer's in-training eval_S at 25 % (sweep/curves/*_b025*.csv)
  send_rates.png                 per-limb, per-direction send rates of the policies on the bus, where stored

--readme rewrites README.md between its `<!-- report:table1 begin -->` and
`<!-- report:table1 end -->` markers with the tables and figure links; the rest is left as it is.
A method x budget with several training seeds (the manifests' `seed`) reports S as mean +- sample
sd over the seeds, as the paper does; with one seed the sd is over its held-out evaluation seeds,
and marked so. A remedy of issue 12 item 3 (a router or gate change a manifest records, `REMEDIES`) is a
recipe of its own: its policies get rows of their own beneath the method's, without the paper's numbers.
"""
from __future__ import annotations

import argparse
import csv
import io
import json
import os
import pathlib
import re
import statistics
import sys
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

from flycns_bridge.bus_spec import FULL_BITS_PER_STEP
from flycns_bridge.methods import method as method_spec
from flycns_sim import metrics

PAPER_METHOD = {"central": "Central", "full": "FULL", "asym": "ASYM", "periodic": "PERIODIC", "flycns": "FlyCNS"}
MODES = {"official": "O", "scripted": "S"}
REFERENCE = "ref"  # the paper's budget label for Central and FULL, which send everything
BLOCK = 8  # resets in one paper-protocol evaluation: the worst block is what such an evaluation could see
EXTRAS = {"held_out_noise_off": "noise off", "held_out_solver_converged": "solver converged",
          "held_out_domain_randomization": "domain rand.", "held_out_deterministic_gates": "deterministic gates"}
MEANS = ("bits_up", "bits_down", "R_v", "NS_pct", "e_v", "e_w")
# The locomotion metrics the paper reports per row too: column name -> markdown label and digits (the paper's 3)
LOCOMOTION = {"R_v": ("R_v", 3), "NS_pct": ("NS %", 3), "e_v": ("e_v", 3), "e_w": ("e_ω", 3)}
BEGIN, END = "<!-- report:table1 begin -->", "<!-- report:table1 end -->"
SD_OVER_EVAL = "held-out seeds"
SD_OVER_TRAINING = "training seeds"
CURVE_METHODS = ("flycns", "asym", "periodic")
PAPER_SEEDS = 3  # the paper's training seeds per method x budget: its pass column counts of these

# What a manifest records of a remedy for learned gating (issue 12 item 3): name -> test on the manifest.
REMEDIES = {
    "age routers": lambda m: bool(m.get("dims", {}).get("router_sees_age", False)),
    "diffused gate": lambda m: m.get("gates", {}).get("mode") == "diffused",
    "routers from a schedule": lambda m: bool(m.get("router_bias_from_rates", False)),
}

TABLE1_COLUMNS = (
    "method", "variant", "budget", "mode", "policies", "train_seeds", "S", "S_sd", "S_sd_over", "C", "C_up", "C_down",
    "pass", "pass_of", "R_v", "NS_pct", "e_v", "e_w", "falls", "resets", "worst_block_bits", "bit_limit",
    *(f"{key.removeprefix('held_out_')}_{field}" for key in EXTRAS for field in ("S", "falls", "resets")),
    "paper_S", "paper_S_sd", "paper_C", "paper_C_up", "paper_C_down", "paper_pass",
    *(f"paper_{key}" for key in LOCOMOTION), "interactions", "interactions_ppo", "wall_s",
)
VALIDATION_COLUMNS = ("policy", "set", "seeds", "resets", "noise", "mode", "S", "C_up", "C_down", "falls")


@dataclass(frozen=True)
class Policy:
    name: str
    method: str
    budget: str  # "0.25"; REFERENCE for Central and FULL
    seed: int
    manifest: dict
    variant: str = ""  # variant_of(manifest): "" for the table's own recipe

    @property
    def evaluation(self) -> dict:
        return self.manifest.get("evaluation", {})


@dataclass(frozen=True)
class Pooled:
    """One training seed's scores in one mode over every evaluation seed of one set (e.g. held_out)."""
    S: float
    S_by_eval_seed: list[float]
    means: dict[str, float | None]
    falls: int
    resets: int
    worst_block: float | None
    passed: bool | None


TABLE_BUDGETS = (0.75, 0.50, 0.25, 0.10)
# A PERIODIC policy's manifest budget is the mean of its calibrated rates, i.e. what the ASYM it was
# calibrated from measured at the table budget (0.2399 at 25 %): it belongs to that budget's row.
CALIBRATION_SLACK = 0.02


def budget_label(method: str, budget: float | None) -> str:
    if method in ("central", "full"):
        return REFERENCE
    near = min(TABLE_BUDGETS, key=lambda b: abs(b - float(budget)))
    return f"{near if method == 'periodic' and abs(near - float(budget)) <= CALIBRATION_SLACK else float(budget):.2f}"


def variant_of(manifest: dict) -> str:
    """The remedies a policy was trained with, joined by " + "; "" for the base recipe. A PERIODIC
    policy has no routers, but its rates come from a trained ASYM: calibrated on an ASYM with a
    remedy, it belongs with that remedy's rows."""
    names = [name for name, has in REMEDIES.items() if has(manifest)]
    source = manifest.get("gates", {}).get("rates_from", {}).get("source_variant")
    if source:
        names.append(f"rates of ASYM + {source}")
    return " + ".join(names)


def method_label(method: str, variant: str) -> str:
    return PAPER_METHOD[method] + (f" + {variant}" if variant else "")


def load_policies(folder: pathlib.Path) -> list[Policy]:
    """One level down only: policies/archive/NAME/ holds replaced runs, which are not in the table."""
    out = []
    for path in sorted(folder.glob("*/manifest.json")):
        m = json.loads(path.read_text())
        out.append(Policy(path.parent.name, m["method"], budget_label(m["method"], m.get("budget")),
                          int(m.get("seed", 0)), m, variant_of(m)))
    return out


def read_paper(path: pathlib.Path) -> dict[tuple[str, str, str], dict]:
    """(method, budget, mode letter) -> the paper's row, with our method names."""
    ours = {v: k for k, v in PAPER_METHOD.items()}
    with open(path) as f:
        rows = csv.DictReader(line for line in f if not line.startswith("#"))
        return {(ours[r["method"]], r["budget"], r["mode"]): r for r in rows}


def read_curve(path: pathlib.Path) -> list[tuple[int, float]]:
    """(PPO env steps, eval_S) at the iterations that scored themselves."""
    with open(path) as f:
        return [(int(r["env_steps"]), float(r["eval_S"])) for r in csv.DictReader(f) if r.get("eval_S")]


def _falls(settings: dict, summary: dict) -> tuple[int, int]:
    completed = summary.get("per_reset", {}).get("completed")
    if completed is not None:
        return sum(1 for c in completed if not c), len(completed)
    resets = int(settings["num_resets"])  # older manifests store only the completed fraction
    return round((1.0 - summary["completion"]) * resets), resets


def _worst_block(summaries: list[dict]) -> float | None:
    """Highest mean bits/step of BLOCK consecutive resets; None unless every summary has its resets."""
    worst = None
    for s in summaries:
        per = s.get("per_reset", {})
        if "bits_up" not in per or "bits_down" not in per:
            return None
        # None: a reset that fell before its first step sent nothing to average
        total = [None if u is None or d is None else u + d for u, d in zip(per["bits_up"], per["bits_down"])]
        for k in range(0, len(total) - BLOCK + 1, BLOCK):
            block = [x for x in total[k:k + BLOCK] if x is not None]
            if block:
                worst = max(worst or 0.0, sum(block) / len(block))
    return worst


def _weighted_mean(summaries: list[dict], weights: list[int], key: str) -> float | None:
    if any(key not in s for s in summaries):
        return None
    return sum(s[key] * w for s, w in zip(summaries, weights)) / sum(weights)


def pool(evaluation_set: dict, mode: str) -> Pooled | None:
    """evaluation_set: {eval seed: {settings, official, scripted}} as the manifests store held_out."""
    runs = [(v["settings"], v[mode]) for v in evaluation_set.values() if mode in v]
    if not runs:
        return None
    summaries = [s for _, s in runs]
    counts = [_falls(settings, s) for settings, s in runs]
    resets = [r for _, r in counts]  # weights: a mean over every reset, whatever each seed's count
    means = {key: _weighted_mean(summaries, resets, key) for key in MEANS}
    falls = sum(f for f, _ in counts)
    passed = (None if means["R_v"] is None or means["NS_pct"] is None
              else metrics.passes(falls == 0, means["R_v"], means["NS_pct"]))
    return Pooled(_weighted_mean(summaries, resets, "S"), [s["S"] for s in summaries], means, falls, sum(resets),
                  _worst_block(summaries), passed)


def _round(value: float | None, digits: int = 4) -> float | None:
    return None if value is None else round(float(value), digits)


def _mean(values: list[float | None]) -> float | None:
    return None if not values or any(v is None for v in values) else sum(values) / len(values)


def _unique_seeds(policies: list[Policy]) -> list[Policy]:
    kept: dict[int, Policy] = {}
    for p in policies:
        if p.seed in kept:  # a second folder of one seed would count a run twice in the seed sd
            print(f"[report] {p.name}: seed {p.seed} already given by {kept[p.seed].name}; left out", file=sys.stderr)
            continue
        kept[p.seed] = p
    return list(kept.values())


def _s_mean_sd(scored: list[Pooled]) -> tuple[float | None, float | None, str]:
    if len(scored) > 1:
        per_seed = [s.S for s in scored]
        return statistics.mean(per_seed), statistics.stdev(per_seed), SD_OVER_TRAINING
    if len(scored) == 1:
        by_eval = scored[0].S_by_eval_seed
        return scored[0].S, statistics.stdev(by_eval) if len(by_eval) > 1 else None, SD_OVER_EVAL
    return None, None, ""


def _extras(policies: list[Policy], mode: str) -> dict:
    out = {}
    for key in EXTRAS:
        scored = [s for p in policies if key in p.evaluation if (s := pool(p.evaluation[key], mode))]
        name = key.removeprefix("held_out_")
        out[f"{name}_S"] = _round(_mean([s.S for s in scored]))
        out[f"{name}_falls"] = sum(s.falls for s in scored) if scored else None
        out[f"{name}_resets"] = sum(s.resets for s in scored) if scored else None
    return out


def _paper_columns(row: dict | None) -> dict:
    num = lambda key: float(row[key]) if row and row.get(key) else None  # noqa: E731
    return dict(paper_S=num("S_mean"), paper_S_sd=num("S_sd"), paper_C=num("C"), paper_C_up=num("C_up"),
                paper_C_down=num("C_down"), paper_pass=int(row["pass"]) if row and row.get("pass") else None,
                **{f"paper_{key}": num(key) for key in LOCOMOTION})


def _training_cost(policies: list[Policy]) -> dict:
    """Per run, as the paper counts it; the PPO share tells a distilled-only policy from a trained one."""
    steps = {key: _mean([p.manifest.get("env_steps", {}).get(key) for p in policies]) for key in ("total", "ppo")}
    walls = [sum(p.manifest["wall_time_s"].values()) if "wall_time_s" in p.manifest else None for p in policies]
    return dict(interactions=None if steps["total"] is None else round(steps["total"]),
                interactions_ppo=None if steps["ppo"] is None else round(steps["ppo"]), wall_s=_round(_mean(walls), 1))


def table1_row(method: str, budget: str, mode: str, policies: list[Policy], paper: dict, variant: str = "") -> dict:
    """One Table I row from the held-out scores of every training seed (one policy each) of method x budget
    (x variant: a remedy's rows carry no paper numbers, the paper has no such method)."""
    scored = [s for p in policies if "held_out" in p.evaluation if (s := pool(p.evaluation["held_out"], mode))]
    s_mean, s_sd, sd_over = _s_mean_sd(scored)
    on_bus = all(method_spec(p.manifest["method"]).modular for p in policies)  # Central sends no packets
    up = _mean([s.means["bits_up"] for s in scored]) if on_bus else None
    down = _mean([s.means["bits_down"] for s in scored]) if on_bus else None
    blocks = [s.worst_block for s in scored]
    limit = (1.0 if budget == REFERENCE else float(budget)) * FULL_BITS_PER_STEP
    some = bool(scored)
    row = dict(method=method, variant=variant, budget=budget, mode=MODES[mode], policies=" ".join(p.name for p in policies),
               train_seeds=len(scored), S=_round(s_mean), S_sd=_round(s_sd), S_sd_over=sd_over,
               C=_round(None if up is None or down is None else up + down, 1), C_up=_round(up, 1),
               C_down=_round(down, 1))
    row["pass"] = sum(bool(s.passed) for s in scored) if some else None
    row["pass_of"] = len(scored) if some else None
    row.update({key: _round(_mean([s.means[key] for s in scored])) for key in LOCOMOTION})
    row.update(falls=sum(s.falls for s in scored) if some else None,
               resets=sum(s.resets for s in scored) if some else None,
               worst_block_bits=_round(max(blocks), 1) if some and on_bus and None not in blocks else None,
               bit_limit=round(limit) if up is not None else None)
    row.update(_extras(policies, mode))
    row.update(_paper_columns(None if variant else paper.get((method, budget, MODES[mode]))))
    row.update(_training_cost(policies))
    return row


def _row_order(key: tuple[str, str, str]) -> tuple:
    method, budget, variant = key
    return (budget != REFERENCE, -float(budget) if budget != REFERENCE else 0.0, variant != "",
            list(PAPER_METHOD).index(method), variant)


def table1_rows(policies: list[Policy], paper: dict) -> list[dict]:
    """Every method x budget that has a policy or a paper row, both modes; paper order (ref, then 75 % down),
    a budget's remedy rows after its base rows."""
    groups: dict[tuple[str, str, str], list[Policy]] = {(m, b, ""): [] for m, b, _ in paper}
    for p in policies:
        groups.setdefault((p.method, p.budget, p.variant), []).append(p)
    rows = []
    for m, b, v in sorted(groups, key=_row_order):
        seeds = _unique_seeds(groups[(m, b, v)])
        rows += [table1_row(m, b, mode, seeds, paper, v) for mode in MODES]
    return rows


def validation_rows(policies: list[Policy]) -> list[dict]:
    """Every stored score that is not held out, one row per policy x set x mode."""
    rows = []
    for p in sorted(policies, key=lambda p: (_row_order((p.method, p.budget, p.variant)), p.name)):
        for key, entry in p.evaluation.items():
            if key.startswith("held_out"):
                continue
            per_seed = "settings" not in entry  # {seed: scores}, as validation_wide stores them
            settings = next(iter(entry.values()))["settings"] if per_seed else entry["settings"]
            seeds = ",".join(entry) if per_seed else settings.get("seed")
            for mode, letter in MODES.items():
                s = pool(entry if per_seed else {"": entry}, mode)
                if s is None:
                    continue
                rows.append(dict(policy=p.name, set=key, seeds=seeds, resets=s.resets,
                                 noise="on" if settings.get("noise") else "off", mode=letter, S=_round(s.S),
                                 C_up=_round(s.means["bits_up"], 1), C_down=_round(s.means["bits_down"], 1),
                                 falls=s.falls))
    return rows


def budget_display(budget: str) -> str:
    return budget if budget == REFERENCE else f"{float(budget) * 100:.0f} %"


def _num(value: float | None, digits: int) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def _ratio(a: int | None, b: int | None) -> str:
    return "–" if a is None or b is None else f"{a}/{b}"


def _bits(total: float | None, up: float | None, down: float | None) -> str:
    return "–" if total is None else f"{total:.0f} ({_num(up, 0)} / {_num(down, 0)})"


def _s_cell(row: dict) -> str:
    if row["S"] is None:
        return "–"
    mark = "†" if row["S_sd_over"] == SD_OVER_EVAL else ""
    return f"{row['S']:.3f}" + ("" if row["S_sd"] is None else f" ± {row['S_sd']:.3f}{mark}")


def _worst_cell(row: dict) -> str:
    worst, limit = row["worst_block_bits"], row["bit_limit"]
    if worst is None:
        return "–"
    return f"{worst:.0f} / {limit}" + (" (over)" if worst > limit else "")


def _extra_cell(row: dict, name: str) -> str:
    s = row[f"{name}_S"]
    return "–" if s is None else f"{s:.3f} ({_ratio(row[f'{name}_falls'], row[f'{name}_resets'])})"


def _with_paper(row: dict, key: str) -> str:
    """Ours, then the paper's in parentheses where it reports one: side by side without a column each."""
    digits = LOCOMOTION[key][1]
    paper = row[f"paper_{key}"]
    return _num(row[key], digits) + ("" if paper is None else f" ({paper:.{digits}f})")


def _paper_s(row: dict) -> str:
    if row["paper_S"] is None:
        return "–"
    return f"{row['paper_S']:.3f}" + ("" if row["paper_S_sd"] is None else f" ± {row['paper_S_sd']:.3f}")


def _cost_cell(row: dict) -> str:
    if row["interactions"] is None:
        return "–"
    wall = row["wall_s"]
    hours = "" if wall is None else f", {wall / 3600:.1f} h" if wall >= 3600 else f", {wall / 60:.0f} min"
    ppo = "" if row["interactions_ppo"] is None else f" (PPO {row['interactions_ppo'] / 1e6:.2f}M)"
    return f"{row['interactions'] / 1e6:.1f}M{ppo}{hours}"


def stored_extras(rows: list[dict]) -> list[str]:
    """The robustness / noise-off sets some manifest stores: only those get a markdown column."""
    names = [key.removeprefix("held_out_") for key in EXTRAS]
    return [n for n in names if any(r[f"{n}_S"] is not None for r in rows)]


def table1_markdown(rows: list[dict]) -> str:
    extras = stored_extras(rows)
    labels = {key.removeprefix("held_out_"): label for key, label in EXTRAS.items()}
    head = ["method", "budget", "mode", "policy", "S", "C (up / down)", "pass",
            *(f"{label} (paper)" for label, _ in LOCOMOTION.values()), "falls",
            "worst 8-reset C / limit", *(f"S {labels[n]} (falls)" for n in extras), "paper S",
            "paper C (up / down)", "paper pass", "interactions (PPO), wall per run"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [method_label(r["method"], r["variant"]), budget_display(r["budget"]),
                 r["mode"], r["policies"] or "–", _s_cell(r), _bits(r["C"], r["C_up"], r["C_down"]),
                 _ratio(r["pass"], r["pass_of"]), *(_with_paper(r, key) for key in LOCOMOTION),
                 _ratio(r["falls"], r["resets"]), _worst_cell(r),
                 *(_extra_cell(r, n) for n in extras), _paper_s(r), _bits(r["paper_C"], r["paper_C_up"],
                 r["paper_C_down"]), _ratio(r["paper_pass"], PAPER_SEEDS),
                 _cost_cell(r)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _held_out_protocol(policies: list[Policy]) -> str:
    stored = [p.evaluation["held_out"] for p in policies if "held_out" in p.evaluation]
    settings = [v["settings"] for h in stored for v in h.values()]
    if not settings:
        return "No manifest stores held-out scores yet."
    join = lambda values: " or ".join(map(str, sorted(values)))  # noqa: E731
    seeds = sorted({int(s["seed"]) for s in settings})
    totals = {sum(int(v["settings"]["num_resets"]) for v in h.values()) for h in stored}
    total = f" = {totals.pop()} per mode and training seed" if len(totals) == 1 else ""
    return (f"Held-out resets: seeds {', '.join(map(str, seeds))}, {join({int(s['num_resets']) for s in settings})} "
            f"resets each{total}, {join({int(s['steps']) for s in settings})} steps, observation noise "
            f"{join({'on' if s.get('noise') else 'off' for s in settings})}; no choice (checkpoint, recipe, default "
            f"policy) was ever made on them.")


def table1_caption(policies: list[Policy]) -> str:
    return (
        f"**Table I, held-out resets** (`scripts/report`, from `evaluation.held_out` of `policies/*/manifest.json`). "
        f"{_held_out_protocol(policies)} S: mean ± sample sd over training seeds, as the paper's {PAPER_SEEDS}; "
        f"† one training seed: the sd is over its held-out evaluation seeds, which is not the paper's seed sd. "
        f"C: logical bits per control step, mean over resets (FULL = {FULL_BITS_PER_STEP}). pass: training seeds "
        f"meeting the paper's criterion (no fall, R_v ≥ {metrics.PASS_MIN_SPEED_RATIO:.2f}, NS ≤ "
        f"{metrics.PASS_MAX_NEAR_STATIC_PCT:g} %) on all their held-out resets. R_v (realized / commanded planar speed), "
        f"NS % (near-static percentage), e_v, e_ω (RMSE, m/s and rad/s): mean over resets and training seeds, the "
        f"paper's value in parentheses where it reports one (a remedy row has none). falls: resets that fell / resets. "
        f"worst {BLOCK}-reset C: the highest mean bits/step of {BLOCK} consecutive held-out resets (one "
        f"paper-sized evaluation) against the budget's limit B × {FULL_BITS_PER_STEP}. Paper: 206M interactions "
        f"per run on a GPU, {PAPER_SEEDS} seeds, {BLOCK} resets; ours: interactions and wall time per run as the manifests record them. "
        f"–: not stored (no policy, or no held-out scores in its manifest yet).\n"
    )


def validation_markdown(rows: list[dict]) -> str:
    head = "| policy | set | seed | resets | noise | mode | S | C (up / down) | falls |\n|---|---|---|---|---|---|---|---|---|\n"
    lines = [f"| {r['policy']} | `{r['set']}` | {r['seeds']} | {r['resets']} | {r['noise']} | {r['mode']} "
             f"| {_num(r['S'], 3)} | {_bits(None if r['C_up'] is None else r['C_up'] + r['C_down'], r['C_up'], r['C_down'])} "
             f"| {r['falls']}/{r['resets']} |" for r in rows]
    return ("**Validation and earlier scores, not held out** (every other `evaluation` entry of the manifests): "
            "these resets were seen while choosing policies and checkpoints, so they may flatter the choice; "
            "Table I does not use them.\n\n" + head + "\n".join(lines) + "\n")


def default_markdown(policies_dir: pathlib.Path, policies: list[Policy]) -> str:
    """Which policy the main job runs (policies/DEFAULT) and the validation scores it was chosen on."""
    marker = policies_dir / "DEFAULT"
    if not marker.is_file():
        return "No `policies/DEFAULT`: the main job needs `--policy`.\n"
    from . import default_policy

    name = marker.read_text().strip()
    chosen = next((p for p in policies if p.name == name), None)
    scored = None if chosen is None else default_policy.candidate(name, chosen.manifest)
    if scored is None:
        return f"**Default policy** (`policies/DEFAULT`): `{name}`, with no complete validation scores stored.\n"
    return (f"**Default policy** of the main job (`policies/DEFAULT`, chosen by `scripts/choose_default` on the "
            f"validation resets, seeds 100-103): `{name}`, validation S {scored.S:.3f} (official and scripted "
            f"averaged), {scored.falls} falls in both modes' 128 resets, at most {scored.worst_bits:.0f} bits/step.\n")


def to_csv(rows: list[dict], columns: tuple[str, ...]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows({k: "" if r.get(k) is None else r[k] for k in columns} for r in rows)
    return buf.getvalue()


def splice_readme(text: str, block: str) -> str:
    """Replace what lies between the markers; everything outside them is kept byte for byte."""
    begin, end = text.find(BEGIN), text.find(END)
    if begin < 0 or end < begin:
        raise ValueError(f"README has no '{BEGIN}' ... '{END}' pair")
    return text[:begin + len(BEGIN)] + "\n" + block.strip("\n") + "\n" + text[end:]


def readme_block(markdown: list[str], figures: list[pathlib.Path], readme_dir: pathlib.Path) -> str:
    note = "<!-- written by `scripts/report --readme` from the stored manifests and curves: edit report.py, not this -->"
    links = [f"![{f.stem.replace('_', ' ')}]({pathlib.PurePosixPath(os.path.relpath(f, readme_dir))})" for f in figures]
    return "\n\n".join([note, *(m.strip("\n") for m in markdown), " ".join(links)]) + "\n"


def send_rates(policies: list[Policy]) -> dict[str, dict[str, tuple[list[float], list[float]]]]:
    """policy -> mode -> (up, down) per limb, averaged over the held-out seeds that store them."""
    out = {}
    for p in policies:
        if not method_spec(p.manifest["method"]).modular:  # Central has no bus: nothing to show but an empty panel
            continue
        modes = {}
        for mode in MODES:
            found = [s[mode] for s in p.evaluation.get("held_out", {}).values()
                     if "send_rate_up" in s.get(mode, {}) and "send_rate_down" in s.get(mode, {})]
            if found:
                modes[mode] = tuple([statistics.mean(f[d][i] for f in found) for i in range(4)]
                                    for d in ("send_rate_up", "send_rate_down"))
        if modes:
            out[p.name] = modes
    return out


def learning_curves(folder: pathlib.Path) -> dict[str, list[tuple[int, float]]]:
    """name -> curve, for the 25 % runs of the three gated methods that have one."""
    paths = sorted(p for m in CURVE_METHODS for p in folder.glob(f"{m}_b025*.csv"))
    return {p.stem: curve for p in paths if (curve := read_curve(p))}


def seed_groups(curves: dict[str, list[tuple[int, float]]]) -> dict[str, list[list[tuple[int, float]]]]:
    """The curves by recipe: a sweep entry's training seeds are its name plus _s1, _s2 (seed 0
    has no suffix), so flycns_b025_age_s1 joins flycns_b025_age."""
    groups: dict[str, list[list[tuple[int, float]]]] = {}
    for name, curve in curves.items():
        groups.setdefault(re.sub(r"_s\d+$", "", name), []).append(curve)
    return groups


def seed_band(runs: list[list[tuple[int, float]]]) -> tuple[list[int], list[float], list[float], list[float]]:
    """(steps, mean, min, max) over the seeds, at the steps every seed scored."""
    common = sorted(set.intersection(*({x for x, _ in run} for run in runs)))
    values = [[dict(run)[x] for run in runs] for x in common]
    return common, [sum(v) / len(v) for v in values], [min(v) for v in values], [max(v) for v in values]


@dataclass(frozen=True)
class Generated:
    """What build writes, held in memory: text files by path, and the figures still to draw by path."""
    texts: dict[pathlib.Path, str]
    figures: dict[pathlib.Path, Callable[[pathlib.Path], pathlib.Path]]
    console: str  # the tables, as build prints them


def generate(policies_dir: pathlib.Path, curves_dir: pathlib.Path, paper_csv: pathlib.Path, out: pathlib.Path,
             readme: pathlib.Path | None = None) -> Generated:
    """Everything build would write, drawing nothing, so a test can compare it with what is committed."""
    from . import report_figures  # matplotlib itself loads only when a figure is drawn

    policies = load_policies(policies_dir)
    paper = read_paper(paper_csv)
    rows, val_rows = table1_rows(policies, paper), validation_rows(policies)
    table_md = table1_caption(policies) + "\n" + table1_markdown(rows)
    val_md = validation_markdown(val_rows)
    curves, rates = learning_curves(curves_dir), send_rates(policies)
    # a figure with nothing to show is not drawn, and the README links only those that are
    figures: dict[pathlib.Path, Callable[[pathlib.Path], pathlib.Path]] = {
        out / "s_vs_bits.png": partial(report_figures.plot_s_vs_bits, rows)}
    if curves:
        figures[out / "learning_curves_b025.png"] = partial(report_figures.plot_learning_curves, curves, paper)
    if rates:
        figures[out / "send_rates.png"] = partial(report_figures.plot_send_rates, rates,
                                                  {p.name: p.budget for p in policies})
    texts = {out / "table1.md": table_md, out / "table1.csv": to_csv(rows, TABLE1_COLUMNS),
             out / "validation.md": val_md, out / "validation.csv": to_csv(val_rows, VALIDATION_COLUMNS)}
    if readme is not None:
        block = readme_block([table_md, val_md, default_markdown(policies_dir, policies)], list(figures), readme.parent)
        texts[readme] = splice_readme(readme.read_text(), block)
    return Generated(texts, figures, table_md + "\n" + val_md)


def stale(generated: Generated) -> list[pathlib.Path]:
    """The text files that differ from what build would write. Figures are not compared: their bytes
    change with the matplotlib version and font, not only with the numbers."""
    return [path for path, text in generated.texts.items() if not path.is_file() or path.read_text() != text]


def build(policies_dir: pathlib.Path, curves_dir: pathlib.Path, paper_csv: pathlib.Path, out: pathlib.Path,
          readme: pathlib.Path | None = None) -> list[pathlib.Path]:
    """Write the tables and figures under out (and splice the README); the paths written."""
    generated = generate(policies_dir, curves_dir, paper_csv, out, readme)
    out.mkdir(parents=True, exist_ok=True)
    for path, text in generated.texts.items():
        path.write_text(text)
    for path, draw in generated.figures.items():
        draw(path)
    print(generated.console)
    return [*generated.texts, *generated.figures]


def main(argv: list[str] | None = None) -> int:
    root = pathlib.Path(__file__).resolve().parents[3]
    ap = argparse.ArgumentParser(prog="scripts/report", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=pathlib.Path, default=root / "docs" / "results", help="output folder (%(default)s)")
    ap.add_argument("--readme", nargs="?", type=pathlib.Path, const=root / "README.md",
                    help="also rewrite this README between the report:table1 markers (default README.md)")
    ap.add_argument("--policies", type=pathlib.Path, default=root / "policies", help="policy folders (%(default)s)")
    ap.add_argument("--curves", type=pathlib.Path, default=root / "sweep" / "curves",
                    help="learning curves, progress.csv copies (%(default)s)")
    ap.add_argument("--paper", type=pathlib.Path, default=root / "data" / "flycns_paper_results.csv",
                    help="the paper's Table I (%(default)s)")
    a = ap.parse_args(argv)
    for path in build(a.policies, a.curves, a.paper, a.out, a.readme):
        print(f"[report] wrote {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
