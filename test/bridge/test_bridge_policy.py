"""Policy folders: what a node refuses to start with, and why; warming the artifacts up.

(That the per-node agents compute the training step is test/learning/test_learn_evaluator.py.)
"""
import json

import numpy as np
import pytest
import torch

from flycns_bridge.policy import PolicyError, load_policy
from flycns_learning.export import export_policy
from flycns_learning.model import Policy


@pytest.fixture(scope="module")
def gated_policy(tmp_path_factory):
    torch.manual_seed(1)
    folder = tmp_path_factory.mktemp("policy") / "gated"
    export_policy(Policy("modular", 0.3), folder,
                  dict(method="flycns", gates=dict(mode="stochastic", p_min=0.2, seed=7)))
    return folder


def test_policy_folder_errors_name_the_file_and_the_defect(tmp_path, gated_policy):
    with pytest.raises(PolicyError, match="no such policy folder"):
        load_policy(tmp_path / "absent")
    (tmp_path / "empty").mkdir()
    with pytest.raises(PolicyError, match="manifest.json: missing"):
        load_policy(tmp_path / "empty")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "manifest.json").write_text("{not json")
    with pytest.raises(PolicyError, match="unreadable manifest"):
        load_policy(bad)
    (bad / "manifest.json").write_text(json.dumps({"method": "magic"}))
    with pytest.raises(PolicyError, match="method 'magic'"):
        load_policy(bad)
    (bad / "manifest.json").write_text(json.dumps({"method": "flycns", "gates": {"mode": "sometimes"}}))
    with pytest.raises(PolicyError, match="gate mode 'sometimes'"):
        load_policy(bad)
    (bad / "manifest.json").write_text((gated_policy / "manifest.json").read_text())
    (bad / "limb.pt").write_bytes(b"\x00" * 100)
    with pytest.raises(PolicyError, match="limb.pt: not a loadable TorchScript artifact"):
        load_policy(bad).limb_agent(0)
    with pytest.raises(PolicyError, match="coordinator.pt: missing artifact"):
        load_policy(bad).coordinator_agent()


def test_warming_up_the_artifacts_leaves_every_output_unchanged(gated_policy, monkeypatch):
    from flycns_bridge import agents

    rng = np.random.default_rng(0)
    limb_obs, global_obs = rng.normal(size=(30, 9)).astype(np.float32), rng.normal(size=(30, 12)).astype(np.float32)

    def run(calls: int) -> np.ndarray:
        monkeypatch.setattr(agents, "WARM_UP_CALLS", calls)
        policy = load_policy(gated_policy)  # fresh modules: no earlier calls
        limb, coordinator, out = policy.limb_agent(1), policy.coordinator_agent(), []
        for t in range(30):
            up, sent, _ = limb.ascend(limb_obs[t], t)
            coordinator.receive_ascending({1: up} if sent else {})
            down, send, _ = coordinator.coordinate(global_obs[t], t)
            limb.receive_descending(down[1] if send[1] else None)
            out.append(np.concatenate([limb.act(), up, down.ravel(), [sent], send]))
        return np.array(out)

    np.testing.assert_array_equal(run(0), run(agents.WARM_UP_CALLS))
