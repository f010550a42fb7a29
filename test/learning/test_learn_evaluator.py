"""The in-process evaluator (loaded artifacts + flycns_bridge gates) reproduces the training step."""
import numpy as np
import torch

from lockstep import assert_same_step, both_step
from flycns_bridge.gating import GateMode, GateSpec
from flycns_learning.bus import BusState
from flycns_learning.evaluator import load_controller
from flycns_learning.export import export_policy
from flycns_learning.model import Policy


def test_loaded_artifacts_with_bridge_gates_match_the_training_modules(tmp_path):
    torch.manual_seed(1)
    pol = Policy("modular", 0.2)
    pol.state_norm.update(torch.randn(300, 48))
    pol.sync_normalizers()
    with torch.no_grad():  # routers near 50 % so that gates really vary
        pol.limb.router_up[-1].bias.fill_(0.0)
        pol.coordinator.router_down[-1].bias.fill_(0.0)
    gates = dict(mode="stochastic", p_min=0.1, seed=7)
    export_policy(pol, tmp_path, dict(method="flycns", gates=gates))
    ctrl = load_controller(tmp_path)
    n = 5
    ids = np.array([10, 11, 12, 13, 14])
    ctrl.reset(ids)
    bus = BusState.initial(n)
    cfg = GateSpec(GateMode(gates["mode"]), gates["p_min"], gates["seed"])
    sent = []
    for t in range(6):
        a_eval, info, out = both_step(ctrl, pol, bus, cfg, ids, t, torch.randn(n, 48))
        bus = out.state
        assert_same_step(a_eval, info, out)
        np.testing.assert_array_equal(info["bits_up"], 1028 * out.g_up.sum(-1).numpy())
        sent.append(out.g_up.mean().item())
    assert 0 < np.mean(sent) < 1
