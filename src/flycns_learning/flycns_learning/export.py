"""Export a trained policy to a policy folder: TorchScript artifacts + manifest.json.

    policies/<name>/manifest.json
    policies/<name>/central.pt                       (method central)
    policies/<name>/limb.pt, coordinator.pt          (modular methods)
    policies/<name>/checkpoint.pt                    (optional: small resumable checkpoint)

The artifacts take raw observations (normalizers inside). See policies/README.md for the contract.
"""
from __future__ import annotations

import copy
import json
import pathlib
import subprocess
import time

import torch

from flycns_bridge.bus_spec import BITS_PER_PACKET, FULL_BITS_PER_STEP, NUM_LIMBS, PAYLOAD_FLOATS
from flycns_bridge.message_cache import AGE_CAP
from flycns_sim.observation import GLOBAL_OBS_DIM, LIMB_OBS_DIM, PRIVILEGED_DIM, STATE_DIM

from .model import Policy


def source_commit() -> str | None:
    try:
        repo = pathlib.Path(__file__).resolve().parents[3]
        out = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
        return out.stdout.strip() or None
    except Exception:
        return None


def _artifact_sources(policy: Policy) -> dict[str, torch.nn.Module]:
    if policy.kind == "central":
        return {"central.pt": policy.central}
    return {"limb.pt": policy.limb, "coordinator.pt": policy.coordinator}


def script_modules(policy: Policy) -> dict[str, torch.jit.ScriptModule]:
    policy.sync_normalizers()
    return {name: torch.jit.script(copy.deepcopy(m).eval()) for name, m in _artifact_sources(policy).items()}


def export_policy(policy: Policy, out_dir: str | pathlib.Path, manifest: dict,
                  scripted: dict[str, torch.jit.ScriptModule] | None = None) -> pathlib.Path:
    """Write the artifacts and the manifest. scripted: modules an earlier script_modules(policy)
    compiled, refreshed here with the policy's current weights; TorchScript compiles from the
    source files on disk, which a long training run may have seen edited since it started."""
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if scripted is None:
        scripted = script_modules(policy)
    else:
        policy.sync_normalizers()
        for name, source in _artifact_sources(policy).items():
            scripted[name].load_state_dict(source.state_dict())
    for name, mod in scripted.items():
        mod.save(str(out / name))
    dims = dict(state=STATE_DIM, privileged=PRIVILEGED_DIM, limb_obs=LIMB_OBS_DIM, global_obs=GLOBAL_OBS_DIM,
                num_limbs=NUM_LIMBS, payload_floats=PAYLOAD_FLOATS, bits_per_packet=BITS_PER_PACKET,
                full_bits_per_step=FULL_BITS_PER_STEP, age_cap=AGE_CAP)
    if policy.kind == "modular":
        dims.update(H=policy.dims.h, HG=policy.dims.hg, router_sees_age=policy.dims.router_sees_age)
    full = dict(dims=dims, source_commit=source_commit(), torch_version=torch.__version__,
                exported_at=time.strftime("%Y-%m-%dT%H:%M:%S"),
                artifacts=sorted(scripted))  # what this export wrote, not whatever the folder held
    full.update(manifest)
    (out / "manifest.json").write_text(manifest_text(full))
    return out


def manifest_text(value, depth: int = 0) -> str:
    """JSON as json.dumps(indent=1) writes it, except that a list of scalars stays on one line: the
    evaluation suite's per-reset records would otherwise take a line per number."""
    pad, inner = " " * depth, " " * (depth + 1)
    if isinstance(value, dict) and value:
        items = (f"{inner}{json.dumps(str(k))}: {manifest_text(v, depth + 1)}" for k, v in value.items())
        return "{\n" + ",\n".join(items) + "\n" + pad + "}"
    if isinstance(value, (list, tuple)) and any(isinstance(v, (dict, list, tuple)) for v in value):
        return "[\n" + ",\n".join(inner + manifest_text(v, depth + 1) for v in value) + "\n" + pad + "]"
    return json.dumps(value, default=str)
