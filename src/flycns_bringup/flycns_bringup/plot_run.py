"""Top-down paths of a graph run (its sim trace) against the command-integrated reference."""
from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np

from flycns_sim.config import Go1EnvConfig
from flycns_sim.evaluation import EvalResult
from flycns_sim.plots import plot_xy


def run_result(run_dir: pathlib.Path) -> EvalResult:
    """The graph run's episodes as one EvalResult, one 'reset' per episode."""
    trace = np.load(run_dir / "sim_trace.npz")
    results = json.loads((run_dir / "sim_result.json").read_text())
    episodes = [r["episode"] for r in results]
    keys = {k.split("/", 1)[1] for k in trace.files}
    trajectory = {k: np.stack([trace[f"episode_{e}/{k}"] for e in episodes]) for k in keys}
    per_reset = {key: np.array([r[key] for r in results]) for key in ("S", "R_v", "NS_pct", "e_v", "e_w", "completed")}
    return EvalResult(mode=results[0]["command_source"], seed=0, ctrl_dt=Go1EnvConfig().ctrl_dt, per_reset=per_reset,
                      trajectory=trajectory)


def plot_run(run_dir: pathlib.Path, out: pathlib.Path | None = None) -> pathlib.Path:
    return plot_xy(run_result(run_dir), out or run_dir / "trajectory.png")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="plot_run", description=__doc__)
    ap.add_argument("run_dir", type=pathlib.Path, help="a start_graph run folder (--out)")
    ap.add_argument("out", type=pathlib.Path, nargs="?", help="PNG path (default RUN_DIR/trajectory.png)")
    a = ap.parse_args(argv)
    print(plot_run(a.run_dir, a.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
