"""The DAgger teacher is the shipped Playground policy, rebuilt in torch."""
from flycns_learning.teacher import check_against_onnxruntime


def test_the_torch_teacher_matches_onnxruntime_on_the_shipped_policy():
    assert check_against_onnxruntime() < 1e-5
