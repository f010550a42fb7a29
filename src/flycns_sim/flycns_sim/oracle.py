"""The public Playground Go1 policy (ONNX) as a controller for the evaluation protocol.

Its exported batch dimension is fixed at 1 (and the `onnx` package that could rewrite it is
not installed), so environments are run one at a time; at 15-90 us each this is cheap.
"""
from __future__ import annotations

import pathlib

import numpy as np

ORACLE_FILE = "playground_go1_policy.onnx"


def default_oracle_path(repo_root: pathlib.Path) -> pathlib.Path:
    """Where the oracle lives: shared/oracles/ beside the repository checkout."""
    return repo_root.parent / "shared" / "oracles" / ORACLE_FILE


class OnnxPolicy:
    def __init__(self, path: str | pathlib.Path):
        import onnxruntime

        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = 1  # the physics threads own the cores
        self._session = onnxruntime.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        self._input = self._session.get_inputs()[0].name

    def __call__(self, obs: dict[str, np.ndarray], step: int) -> np.ndarray:
        state = obs["state"].astype(np.float32)
        return np.concatenate([self._session.run(None, {self._input: state[i : i + 1]})[0] for i in range(len(state))])
