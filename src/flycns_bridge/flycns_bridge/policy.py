"""Loading an exported policy folder (manifest.json + TorchScript artifacts) with clear errors.

Used by the ROS nodes and the in-process evaluator alike. A missing folder, a missing or
unreadable manifest, an unknown method or a corrupt artifact raises `PolicyError` naming the
file and what is wrong, so a node can refuse to start with a message instead of a traceback.
"""
from __future__ import annotations

import json
import pathlib
from dataclasses import dataclass
from typing import Any

from .agents import CentralAgent, CoordinatorAgent, LimbAgent
from .gating import GateMode, GateSpec
from .methods import METHODS



class PolicyError(RuntimeError):
    """A policy folder that cannot be used, with the reason."""


@dataclass(frozen=True)
class PolicyFolder:
    """A loaded policy folder: its manifest and the gate specs of both directions."""

    folder: pathlib.Path
    manifest: dict
    method: str
    gate_up: GateSpec
    gate_down: GateSpec

    @property
    def modular(self) -> bool:
        return METHODS[self.method].modular

    def load_module(self, name: str) -> Any:
        """torch.jit.load one artifact of the folder ("limb.pt", "coordinator.pt", "central.pt")."""
        path = self.folder / name
        if not path.is_file():
            raise PolicyError(f"{path}: missing artifact (method {self.method!r} needs it)")
        import torch

        try:
            return torch.jit.load(str(path), map_location="cpu")
        except Exception as exc:  # torch raises several types for truncated or foreign files
            raise PolicyError(f"{path}: not a loadable TorchScript artifact ({exc.__class__.__name__}: "
                              f"{str(exc).splitlines()[0] if str(exc) else 'no detail'})") from exc

    def limb_agent(self, limb: int, module: Any | None = None) -> LimbAgent:
        self._require_modular()
        return LimbAgent(module if module is not None else self.load_module("limb.pt"), limb, self.gate_up)

    def coordinator_agent(self, module: Any | None = None) -> CoordinatorAgent:
        self._require_modular()
        return CoordinatorAgent(module if module is not None else self.load_module("coordinator.pt"),
                                self.gate_down)

    def central_agent(self) -> CentralAgent:
        if self.modular:
            raise PolicyError(f"{self.folder}: method {self.method!r} has no central actor")
        return CentralAgent(self.load_module("central.pt"))

    def _require_modular(self) -> None:
        if not self.modular:
            raise PolicyError(f"{self.folder}: method 'central' has no limb or coordinator module")


def _gate_specs(manifest: dict, method: str, where: pathlib.Path) -> tuple[GateSpec, GateSpec]:
    gate = manifest.get("gates", {})
    if not isinstance(gate, dict):
        raise PolicyError(f"{where}: 'gates' must be an object, got {type(gate).__name__}")
    mode = gate.get("mode", "full" if METHODS[method].gate_mode is GateMode.FULL else None)
    try:
        mode = GateMode(mode)
    except ValueError:
        raise PolicyError(f"{where}: gate mode {mode!r} is not one of "
                          f"{[m.value for m in GateMode]}") from None
    common = dict(mode=mode, p_min=float(gate.get("p_min", 0.0)), seed=int(gate.get("seed", 0)))
    return (GateSpec(rate=float(gate.get("rate_up", 1.0)), **common),
            GateSpec(rate=float(gate.get("rate_down", 1.0)), **common))


def load_policy(folder: str | pathlib.Path) -> PolicyFolder:
    """Read and check a policy folder's manifest; artifacts load lazily via `PolicyFolder.load_module`."""
    folder = pathlib.Path(folder).expanduser().resolve()
    if not folder.is_dir():
        raise PolicyError(f"{folder}: no such policy folder")
    path = folder / "manifest.json"
    try:
        manifest = json.loads(path.read_text())
    except FileNotFoundError:
        raise PolicyError(f"{path}: missing (every policy folder has a manifest.json)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PolicyError(f"{path}: unreadable manifest ({exc})") from None
    if not isinstance(manifest, dict):
        raise PolicyError(f"{path}: the manifest must be a JSON object")
    method = manifest.get("method")
    if method not in METHODS:
        raise PolicyError(f"{path}: method {method!r} is not one of {list(METHODS)}")
    gate_up, gate_down = _gate_specs(manifest, method, path)
    return PolicyFolder(folder, manifest, method, gate_up, gate_down)

