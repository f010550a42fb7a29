"""Checkpoint files: atomic saves, loading, seeding a run from another run's checkpoint, and the
slim rule for the checkpoints that are kept in git.

A full checkpoint (runs/.../checkpoint.pt) holds everything an exact resume needs, the 1024
environments' state included (``runner.Trainer.state_dict``); a slim one drops the environments
(a few MB instead of ~12): resuming from it restarts the envs, so it is not exact.
"""
from __future__ import annotations

import json
import pathlib
import shutil

import torch

from flycns_bridge.files import atomic_write

ENV_KEYS = ("env_state", "obs", "bus", "ep_steps", "tracker")  # what a slim checkpoint leaves out


def save_checkpoint(state: dict, path: str | pathlib.Path) -> pathlib.Path:
    """torch.save through a temporary file: a kill mid-save leaves the previous checkpoint."""
    atomic_write(path, lambda f: torch.save(state, f))
    return pathlib.Path(path)


class CheckpointError(RuntimeError):
    """A checkpoint file that is missing or cannot be read, with the reason."""


def load_checkpoint(path: str | pathlib.Path) -> dict:
    path = pathlib.Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        ck = torch.load(path, weights_only=False)
    except Exception as exc:  # torch raises several types for truncated or foreign files
        detail = str(exc).splitlines()[0] if str(exc) else "no detail"
        raise CheckpointError(f"{path}: not a readable checkpoint ({exc.__class__.__name__}: {detail})") from exc
    if not isinstance(ck, dict) or not {"config", "policy"} <= ck.keys():
        raise CheckpointError(f"{path}: a torch file, but not a training checkpoint (no config and policy)")
    return ck


def slim_checkpoint(ck: dict | str | pathlib.Path, dst: str | pathlib.Path) -> None:
    """Save `ck` (a checkpoint or its path) without its environments."""
    if not isinstance(ck, dict):
        ck = load_checkpoint(ck)
    slim = {k: v for k, v in ck.items() if k not in ENV_KEYS}
    slim["obs"] = None
    slim["env_state"] = None
    save_checkpoint(slim, dst)


def schedule_rates(path: str | pathlib.Path) -> tuple[float, float]:
    """The (up, down) send rates a checkpoint's gates ran at (a PERIODIC parent's schedule): its
    policy folder's manifest (gates.rate_up / rate_down) when the checkpoint sits in one, else the
    checkpoint's own config (comm.rate_up / rate_down)."""
    manifest = pathlib.Path(path).parent / "manifest.json"
    if manifest.is_file():
        gates = json.loads(manifest.read_text()).get("gates", {})
        return float(gates["rate_up"]), float(gates["rate_down"])
    comm = load_checkpoint(path)["config"]["comm"]
    return float(comm["rate_up"]), float(comm["rate_down"])


def truncate_progress(path: str | pathlib.Path, iteration: int) -> int:
    """Drop the rows of a progress.csv logged after `iteration` (a run that died after its last
    checkpoint redoes them when resumed); returns how many went."""
    path = pathlib.Path(path)
    if not path.exists():
        return 0
    lines = path.read_text().splitlines(keepends=True)
    keep = lines[:1] + [ln for ln in lines[1:] if int(ln.split(",", 1)[0]) <= iteration]
    if len(keep) < len(lines):
        atomic_write(path, lambda f: f.write("".join(keep).encode()))
    return len(lines) - len(keep)


def adopt_checkpoint(out_dir: str | pathlib.Path, source: str | pathlib.Path) -> bool:
    """Start the run in `out_dir` from `source` (another run's checkpoint), unless `out_dir` has a
    checkpoint of its own: re-running the same command then resumes its progress, not the source's."""
    own = pathlib.Path(out_dir) / "checkpoint.pt"
    if own.exists():
        return False
    if not pathlib.Path(source).is_file():
        raise FileNotFoundError(f"{source}: no checkpoint to resume from")
    with open(source, "rb") as src:  # a kill mid-copy leaves no half checkpoint for the next run
        atomic_write(own, lambda f: shutil.copyfileobj(src, f))
    return True
