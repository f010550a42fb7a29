"""The public Playground Go1 policy must walk in this environment as it does in Playground."""

import pytest

from flycns_sim.evaluation import evaluate
from flycns_sim.oracle import ORACLE_PATH, OnnxPolicy, oracle_path


@pytest.fixture(scope="module")
def oracle():
    return OnnxPolicy(oracle_path())


def test_an_altered_oracle_file_is_named_not_used(tmp_path):
    bad = tmp_path / "go1_policy.onnx"
    bad.write_bytes(ORACLE_PATH.read_bytes()[:-1] + b"\0")
    with pytest.raises(ValueError, match="is not the published policy's"):
        oracle_path(bad)
    with pytest.raises(FileNotFoundError, match="policy is missing"):
        oracle_path(tmp_path / "nowhere.onnx")


@pytest.mark.parametrize("mode,min_score", [("official", 0.92), ("scripted", 0.86)])
def test_oracle_policy_tracks_commands_without_falls(oracle, mode, min_score):
    result = evaluate(oracle, mode, num_resets=8, steps=1000, noise=False, seed=0)
    summary = result.summary()
    assert summary["completion"] == 1.0, result.per_reset["completed"]
    assert summary["S"] >= min_score, result.per_reset["S"]
