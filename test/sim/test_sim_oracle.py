"""The public Playground Go1 policy must walk in this environment as it does in Playground."""
import pathlib

import pytest

from flycns_sim.evaluation import evaluate
from flycns_sim.oracle import default_oracle_path

ORACLE = default_oracle_path(pathlib.Path(__file__).resolve().parents[2])


@pytest.fixture(scope="module")
def oracle():
    if not ORACLE.is_file():
        pytest.skip(f"oracle policy not found at {ORACLE} (shared/ must sit beside the checkout)")
    pytest.importorskip("onnxruntime")
    from flycns_sim.oracle import OnnxPolicy

    return OnnxPolicy(ORACLE)


@pytest.mark.parametrize("mode,min_score", [("official", 0.92), ("scripted", 0.86)])
def test_oracle_policy_tracks_commands_without_falls(oracle, mode, min_score):
    result = evaluate(oracle, mode, num_resets=8, steps=1000, noise=False, seed=0)
    summary = result.summary()
    assert summary["completion"] == 1.0, result.per_reset["completed"]
    assert summary["S"] >= min_score, result.per_reset["S"]
