"""Checkpoint -> Policy, and checkpoint -> exported policy folder with a complete manifest."""
from __future__ import annotations

import contextlib
import json
import os
import pathlib
import shutil

from flycns_bridge.gating import CREDIT_MODES, GateMode
from flycns_bridge.methods import method as method_spec

from .checkpoint import load_checkpoint, slim_checkpoint
from .config import TrainConfig
from .connectome import P_BIO
from .export import export_policy, manifest_text
from .model import Policy, policy_for

# modes that read the routers' p_eff: their manifest p_min is the curriculum's floor at the checkpoint
LEARNED_GATE_MODES = tuple(m.value for m in (GateMode.STOCHASTIC, GateMode.DETERMINISTIC, *CREDIT_MODES))
PERIODIC_PHASE_RULE = "phi(limb, dir) = ((limb + 0.5*dir)/4) mod 1; step 0 always sends"
DIFFUSED_CREDIT_RULE = ("per channel, the sender's credit c0 = phi(limb, dir); send iff u < clip(c + p_eff, 0, 1) "
                        "(u the stochastic gate's draw); c <- c + p_eff - g (g = published); step 0 not forced")


def _gate_rule(mode: GateMode) -> dict:
    """The manifest's statement of a mode's own rule: the credit's, or the schedule's phase."""
    if mode in CREDIT_MODES:
        return dict(diffused_credit=DIFFUSED_CREDIT_RULE)
    return dict(periodic_phase=PERIODIC_PHASE_RULE) if mode is GateMode.PERIODIC else {}


def policy_from_checkpoint(path: str | pathlib.Path) -> tuple[Policy, dict]:
    ck = load_checkpoint(path)
    policy = policy_for(TrainConfig.from_dict(ck["config"]))
    policy.load_state_dict(ck["policy"])
    policy.sync_normalizers()
    return policy, ck


def manifest_from_checkpoint(ck: dict, gate_mode: str | None = None) -> dict:
    cfg = TrainConfig.from_dict(ck["config"])
    comm = cfg.comm
    progress = ck["iteration"] / max(1, cfg.total_steps // (cfg.ppo.num_envs * cfg.ppo.unroll))
    spec, _ = comm.gate_specs(min(progress, 1.0))
    mode = gate_mode or spec.mode.value
    h = ck.get("history", {})
    return dict(
        method=cfg.method, budget=cfg.budget, seed=cfg.seed,
        env_steps=dict(ppo=ck["env_steps"], pretrain=h.get("interactions_pretrain", 0),
                       total=ck["env_steps"] + h.get("interactions_pretrain", 0)),
        # a warm start without DAgger names its own step; the parent's path is in the parent's manifest
        training_path="warm-start+ppo" if cfg.init_checkpoint and not cfg.dagger else h.get("path", "scratch"),
        parent_checkpoint=h.get("parent"), training_segments=h.get("segments"),
        # remedy 3: the routers started at the parent schedule's rates (gates.rate_up / rate_down)
        router_bias_from_rates=cfg.router_bias_from_rates,
        wall_time_s=dict(ppo=round(ck["wall"], 1), pretrain=round(h.get("wall_pretrain_s", 0.0), 1)),
        p_bio=list(comm.p_bio) if method_spec(cfg.method).prior_beta else None, p_bio_default=list(P_BIO),
        prior_beta=comm.prior_beta, lambda_final=ck["lam"],
        gates=dict(mode=mode, seed=comm.gate_seed,
                   p_min=spec.p_min if mode in LEARNED_GATE_MODES else (1.0 if mode == "full" else 0.0),
                   rate_up=comm.rate_up, rate_down=comm.rate_down,
                   **_gate_rule(GateMode(mode))),
        curriculum=dict(anneal_start=comm.anneal_start, anneal_end=comm.anneal_end,
                        rule="p_min 1->0 linearly between the fractions; B_t = B + (1-B) p_min"),
        ppo=dict(vars(cfg.ppo)), action_std_final=float(ck["policy"]["log_std"].exp().mean()),
    )


POLICY_FILES = ("manifest.json", "*.pt")  # what an export writes


def policy_files(folder: pathlib.Path) -> list[pathlib.Path]:
    return sorted(p for pattern in POLICY_FILES for p in folder.glob(pattern))


def export_checkpoint(ck_path, out_dir, gate_mode: str | None = None, copy_checkpoint: bool = True,
                      replace: bool = False) -> pathlib.Path:
    """Export a checkpoint to out_dir. A folder already holding a policy is refused (its manifest
    keeps evaluations a new export would drop) unless `replace`, which removes its manifest and
    artifacts (a stale checkpoint.pt beside new artifacts would resume something else); a folder
    holding the checkpoint being exported is refused even so. The export is written into a staging
    folder inside out_dir first (the same filesystem, so every move is a rename), and the old files
    are set aside, not deleted, until the new ones are in, the manifest last: an export that fails
    (a checkpoint that cannot be read raises CheckpointError, TorchScript, a full disk) leaves
    out_dir as it was."""
    policy, ck = policy_from_checkpoint(ck_path)
    out = pathlib.Path(out_dir)
    old = policy_files(out)
    if old and not replace:
        raise FileExistsError(f"{out} already holds a policy ({', '.join(p.name for p in old)}); "
                              "export into a new folder, or replace it (scripts/export_policy --force)")
    source = pathlib.Path(ck_path).resolve()
    if any(p.resolve() == source for p in old):
        raise FileExistsError(f"{ck_path} lies in {out}, which the export would replace: export into another folder")
    man = manifest_from_checkpoint(ck, gate_mode)
    staging, aside = out / f".export-{os.getpid()}", out / f".replaced-{os.getpid()}"
    for folder in (staging, aside):
        shutil.rmtree(folder, ignore_errors=True)
    try:
        export_policy(policy, staging, man)
        if copy_checkpoint:
            slim_checkpoint(ck, staging / "checkpoint.pt")
        _swap_in(staging, aside, old, out)
        shutil.rmtree(aside)  # the replaced policy, once the new one is whole
    finally:
        shutil.rmtree(staging, ignore_errors=True)
        with contextlib.suppress(OSError):
            aside.rmdir()  # empty after a failed swap put the old files back; kept if it could not
    return out


def _swap_in(staging: pathlib.Path, aside: pathlib.Path, old: list[pathlib.Path], out: pathlib.Path) -> None:
    """Move the old policy files into `aside` and the staged ones into `out`, manifest last; on
    any failure put everything back as it was."""
    aside.mkdir()
    moved: list[tuple[pathlib.Path, pathlib.Path]] = []
    new = sorted(staging.iterdir(), key=lambda p: p.name == "manifest.json")
    try:
        for p in old:
            os.replace(p, aside / p.name)
            moved.append((aside / p.name, p))
        for p in new:
            os.replace(p, out / p.name)
            moved.append((out / p.name, None))
    except BaseException:
        for now, was in reversed(moved):
            if was is None:
                now.unlink(missing_ok=True)
            else:
                os.replace(now, was)
        raise


def read_manifest(policy_dir: str | pathlib.Path) -> dict:
    return json.loads((pathlib.Path(policy_dir) / "manifest.json").read_text())


def write_manifest(policy_dir: str | pathlib.Path, manifest: dict) -> None:
    """Replace manifest.json by a rename, so a run stopped mid-write leaves the old file whole."""
    path = pathlib.Path(policy_dir) / "manifest.json"
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(manifest_text(manifest))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def add_scores(policy_dir: str | pathlib.Path, scores: dict) -> None:
    """Store scores under the manifest's "evaluation" (a key already there is replaced)."""
    m = read_manifest(policy_dir)
    m.setdefault("evaluation", {}).update(scores)
    write_manifest(policy_dir, m)
