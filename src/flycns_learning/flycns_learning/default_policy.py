"""policies/DEFAULT, the main job's policy: the best FlyCNS at 25 %, chosen on the validation resets.

Candidates are the table's folders (policies/*, not the archive) of method flycns at budget 0.25,
remedies included, whose manifest stores `evaluation.validation` and `evaluation.validation_wide`
(scripts/evaluate_policy --suite): seeds 100-103, 16 resets each, 64 per mode, pooled. Sixteen
resets per mode did not separate two runs of one recipe (README), hence the wider set. Held-out
scores are never read here: they are for reporting what was chosen.

The rule, in order: a candidate whose validation bits/step stay within the budget in both modes
beats one that goes over; then the higher validation S averaged over the official and scripted
modes (a fall already scores w_t = 0 from the fall on); then fewer validation falls; then the name.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys
from dataclasses import dataclass

from flycns_bridge.bus_spec import FULL_BITS_PER_STEP

from .report import pool

METHOD, BUDGET = "flycns", 0.25
MODES = ("official", "scripted")
MARKER = "DEFAULT"


@dataclass(frozen=True)
class Candidate:
    name: str
    S: float  # validation S, mean over MODES of the mean over every validation reset
    falls: int
    worst_bits: float  # the higher of the two modes' mean bits/step

    @property
    def within_budget(self) -> bool:
        return self.worst_bits <= BUDGET * FULL_BITS_PER_STEP

    def rank(self) -> tuple:
        return (not self.within_budget, -self.S, self.falls, self.name)

    def describe(self) -> str:
        over = "" if self.within_budget else " (over the budget)"
        return f"{self.name}: validation S {self.S:.4f}, {self.falls} falls, {self.worst_bits:.0f} bits/step{over}"


def candidate(name: str, manifest: dict) -> Candidate | None:
    """The validation record of a FlyCNS-at-25 % folder; None for any other folder or without one."""
    if manifest.get("method") != METHOD or manifest.get("budget") != BUDGET:
        return None
    evaluation = manifest.get("evaluation", {})
    runs = [evaluation.get("validation"), *evaluation.get("validation_wide", {None: None}).values()]
    if not all(run and all(mode in run for mode in MODES) for run in runs):
        print(f"[default_policy] {name}: no complete validation and validation_wide scores "
              f"(scripts/evaluate_policy policies/{name} --suite --write); not a candidate", file=sys.stderr)
        return None
    pooled = [pool(dict(enumerate(runs)), mode) for mode in MODES]  # the report's pooling over resets
    return Candidate(name, sum(s.S for s in pooled) / len(MODES), sum(s.falls for s in pooled),
                     max(s.means["bits_up"] + s.means["bits_down"] for s in pooled))


def candidates(policies_dir: pathlib.Path) -> list[Candidate]:
    found = []
    for path in sorted(policies_dir.glob("*/manifest.json")):
        try:
            manifest = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            print(f"[default_policy] {path}: unreadable ({e}); not a candidate", file=sys.stderr)
            continue
        if (c := candidate(path.parent.name, manifest)) is not None:
            found.append(c)
    return sorted(found, key=Candidate.rank)


def choose(policies_dir: pathlib.Path, write: bool = False) -> Candidate | None:
    """The best candidate (written to policies/DEFAULT when write); None leaves DEFAULT alone."""
    ranked = candidates(policies_dir)
    for c in ranked:
        print(f"[default_policy] {c.describe()}", file=sys.stderr)
    if not ranked:
        print(f"[default_policy] no {METHOD} policy at {BUDGET:.0%} with validation scores", file=sys.stderr)
        return None
    if write:
        (policies_dir / MARKER).write_text(ranked[0].name + "\n")
    return ranked[0]


def main(argv: list[str] | None = None) -> int:
    root = pathlib.Path(__file__).resolve().parents[3]
    ap = argparse.ArgumentParser(prog="scripts/choose_default", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policies", type=pathlib.Path, default=root / "policies", help="policy folders (%(default)s)")
    ap.add_argument("--write", action="store_true", help="write the choice to POLICIES/DEFAULT")
    a = ap.parse_args(argv)
    best = choose(a.policies, a.write)
    if best is None:
        return 1
    print(best.name)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
