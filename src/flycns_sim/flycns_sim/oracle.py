"""The public Playground Go1 policy (ONNX) as a controller for the evaluation protocol.

Its exported batch dimension is fixed at 1 (and the `onnx` package that could rewrite it is
not installed), so environments are run one at a time; at 15-90 us each this is cheap.
"""
from __future__ import annotations

import pathlib

import numpy as np

ORACLE_PATH = pathlib.Path(__file__).resolve().parents[3] / "third_party" / "playground_go1_policy" / "go1_policy.onnx"
ORACLE_SHA256 = "386cde6a1eac679e2f2a313ade2b395d9f26905b151ee3b019c2c4163d49b6f2"


def oracle_path(path: str | pathlib.Path = ORACLE_PATH) -> pathlib.Path:
    """The public Playground Go1 policy shipped in third_party/ (see its README), checked against
    its published sha256: a missing or altered file is named, never silently used."""
    import hashlib

    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: the Playground Go1 policy is missing (third_party/playground_go1_policy/)")
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    if digest != ORACLE_SHA256:
        raise ValueError(f"{path}: sha256 {digest} is not the published policy's {ORACLE_SHA256}")
    return path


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
