"""The public Playground Go1 policy (ONNX) as a batched torch module, for DAgger labels.

The ONNX file has its batch dimension fixed at 1 and the ``onnx`` package is not installed here,
so we read the weights straight from the protobuf wire format (ONNX ModelProto -> GraphProto ->
TensorProto initializers) and rebuild the graph, which is a plain MLP:

    x = (obs - mean) * inv_std ; 3 x (Gemm + swish) ; Gemm -> 24 ; split 12|12 ; tanh(first 12)

``check_against_onnxruntime`` verifies the rebuild against onnxruntime on random inputs.
"""
from __future__ import annotations

import pathlib

import numpy as np
import torch
from torch import nn

from flycns_sim.oracle import oracle_path



def _varint(b: bytes, i: int) -> tuple[int, int]:
    r = s = 0
    while True:
        x = b[i]
        i += 1
        r |= (x & 0x7F) << s
        s += 7
        if x < 0x80:
            return r, i


def _fields(b: bytes) -> list[tuple[int, int, object]]:
    """Decode one protobuf message into (field number, wire type, value) triples."""
    i, out = 0, []
    while i < len(b):
        key, i = _varint(b, i)
        num, wire = key >> 3, key & 7
        if wire == 0:
            v, i = _varint(b, i)
        elif wire == 2:
            n, i = _varint(b, i)
            v, i = b[i:i + n], i + n
        elif wire == 5:
            v, i = b[i:i + 4], i + 4
        elif wire == 1:
            v, i = b[i:i + 8], i + 8
        else:
            raise ValueError(f"unsupported wire type {wire}")
        out.append((num, wire, v))
    return out


def read_onnx_initializers(path: str | pathlib.Path) -> dict[str, np.ndarray]:
    """name -> float32 array of every initializer (TensorProto fields: dims=1, name=8, raw_data=9)."""
    model = _fields(pathlib.Path(path).read_bytes())
    graph = next(v for n, w, v in model if n == 7)
    tensors = {}
    for n, w, v in _fields(graph):
        if n != 5:
            continue
        tf = _fields(v)
        dims = [x for k, _, x in tf if k == 1]
        name = next(bytes(x).decode() for k, _, x in tf if k == 8)
        raw = next((bytes(x) for k, _, x in tf if k == 9), None)
        if raw is None:  # float_data (field 4), packed
            packed = next(bytes(x) for k, _, x in tf if k == 4)
            raw = packed
        tensors[name] = np.frombuffer(raw, dtype="<f4").reshape(dims).copy()
    return tensors


class TeacherMLP(nn.Module):
    """Batched torch copy of the Playground Go1 actor; forward(state (B,48)) -> action (B,12)."""

    def __init__(self, path: str | pathlib.Path | None = None):
        """path: an ONNX file of the same graph; None: the shipped Playground policy, hash-checked."""
        super().__init__()
        t = read_onnx_initializers(oracle_path() if path is None else path)
        self.register_buffer("mean", torch.from_numpy(t["mlp_1/sub/ReadVariableOp:0"]))
        self.register_buffer("inv_std", torch.from_numpy(t["ConstantFolding/mlp_1/truediv_recip:0"]))
        self.layers = nn.ModuleList()
        for k in range(4):
            w = t[f"mlp_1/MLP_0_1/hidden_{k}_1/Cast/ReadVariableOp:0"]  # (in, out): Gemm with transB=0
            b = t[f"mlp_1/MLP_0_1/hidden_{k}_1/BiasAdd/ReadVariableOp:0"]
            lin = nn.Linear(w.shape[0], w.shape[1])
            lin.weight.data.copy_(torch.from_numpy(w.T))
            lin.bias.data.copy_(torch.from_numpy(b))
            self.layers.append(lin)

    @torch.no_grad()
    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = (obs - self.mean) * self.inv_std
        for lin in self.layers[:-1]:
            x = lin(x)
            x = x * torch.sigmoid(x)  # swish
        x = self.layers[-1](x)
        return torch.tanh(x[..., :12])


def check_against_onnxruntime(path: str | pathlib.Path | None = None, n: int = 16) -> float:
    """Max |difference| between TeacherMLP and onnxruntime over n random observations."""
    import onnxruntime as ort

    path = oracle_path() if path is None else path
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(n, 48)).astype(np.float32)
    ref = np.concatenate([sess.run(None, {"obs": o[None]})[0] for o in obs])
    ours = TeacherMLP(path)(torch.from_numpy(obs)).numpy()
    return float(np.abs(ref - ours).max())
