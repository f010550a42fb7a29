"""The per-node agents compute the same control step as the batched training step."""
import json

import numpy as np
import pytest
import torch

from flycns_bridge.bus_spec import Direction
from flycns_bridge.policy import PolicyError, load_policy
from flycns_learning.bus import BusState, GateConfig, SampledGates, bus_step
from flycns_learning.export import export_policy
from flycns_learning.model import Policy
from flycns_sim.observation import split_observation
from flycns_sim.policy_controller import PolicyController


@pytest.fixture(scope="module")
def gated_policy(tmp_path_factory):
    torch.manual_seed(1)
    folder = tmp_path_factory.mktemp("policy") / "gated"
    export_policy(Policy("modular", 0.3), folder,
                  dict(method="flycns", gates=dict(mode="stochastic", p_min=0.2, seed=7)))
    return folder


def test_agents_match_the_batched_training_step(gated_policy):
    policy = load_policy(gated_policy)
    limb, coord = policy.load_module("limb.pt"), policy.load_module("coordinator.pt")
    gates = GateConfig(mode="stochastic", p_min=0.2, seed=7)
    episodes = np.array([3, 4])
    controller = PolicyController(policy)
    controller.reset(episodes)
    state = BusState.initial(2)
    rng = np.random.default_rng(0)
    sent = 0
    for step in range(40):
        obs = rng.standard_normal((2, 48)).astype(np.float32)
        actions, info = controller({"state": obs}, step)
        limb_obs, global_obs = split_observation(torch.from_numpy(obs))
        steps = np.full(2, step)
        with torch.no_grad():
            out = bus_step(limb, coord, limb_obs, global_obs, state,
                           SampledGates(gates, Direction.ASCENDING, episodes, steps),
                           SampledGates(gates, Direction.DESCENDING, episodes, steps))
        state = out.state
        mask = lambda g: (g.numpy() * (1 << np.arange(4))).sum(1)  # noqa: E731
        np.testing.assert_array_equal(info["mask_up"], mask(out.g_up))
        np.testing.assert_array_equal(info["mask_down"], mask(out.g_down))
        np.testing.assert_allclose(actions, out.action_mean.numpy(), atol=1e-5)
        sent += info["bits_up"].sum() + info["bits_down"].sum()
    assert 0 < sent < 40 * 2 * 8224  # some gates closed, some open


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
