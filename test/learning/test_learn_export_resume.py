"""Export -> reload in a fresh process gives identical outputs; resume after a kill is exact."""
import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest
import torch

from fake_env import FakeEnv
from flycns_learning.export import export_policy
from flycns_learning.model import Policy
from flycns_learning.train import Trainer, adopt_checkpoint, default_config

ROOT = pathlib.Path(__file__).resolve().parents[2]
RELOAD = r"""
import sys, json, torch
d, inp = sys.argv[1], torch.load(sys.argv[2])
out = {}
if inp["kind"] == "central":
    out["a"] = torch.jit.load(d + "/central.pt")(inp["state"])
else:
    limb, coord = torch.jit.load(d + "/limb.pt"), torch.jit.load(d + "/coordinator.pt")
    out["h"], out["m_up"], out["l_up"] = limb.ascend(inp["limb_obs"], inp["limb_id"])
    out["hg"], out["m_down"], out["l_down"] = coord.coordinate(inp["global_obs"], inp["msg_up"], inp["age_up"])
    out["a"] = limb.act(out["h"], inp["msg_down"], inp["age_down"])
torch.save(out, sys.argv[3])
"""


@pytest.mark.parametrize("kind", ["central", "modular"])
def test_export_reloaded_in_a_fresh_process_gives_identical_outputs(kind, tmp_path):
    torch.manual_seed(0)
    pol = Policy(kind, 0.2)
    pol.state_norm.update(torch.randn(500, 48) * 3 + 1)  # non-trivial normalizer inside the artifacts
    export_policy(pol, tmp_path / "pol", dict(method="central" if kind == "central" else "full"))
    b = 5
    inp = dict(kind=kind, state=torch.randn(b, 48) * 2, limb_obs=torch.randn(b, 9), limb_id=torch.tensor([0, 1, 2, 3, 1]),
               global_obs=torch.randn(b, 12), msg_up=torch.rand(b, 4, 32), age_up=torch.tensor([[0.0, 3, 16, 40]] * b),
               msg_down=torch.rand(b, 32), age_down=torch.tensor([0.0, 1, 2, 16, 99]))
    torch.save(inp, tmp_path / "in.pt")
    (tmp_path / "reload.py").write_text(RELOAD)
    subprocess.run([sys.executable, str(tmp_path / "reload.py"), str(tmp_path / "pol"), str(tmp_path / "in.pt"),
                    str(tmp_path / "out.pt")], check=True)
    out = torch.load(tmp_path / "out.pt")
    with torch.no_grad():
        if kind == "central":
            torch.testing.assert_close(out["a"], pol.central(inp["state"]), rtol=0, atol=0)
        else:
            h, m, l = pol.limb.ascend(inp["limb_obs"], inp["limb_id"])
            hg, md, ld = pol.coordinator.coordinate(inp["global_obs"], inp["msg_up"], inp["age_up"])
            for k, v in dict(h=h, m_up=m, l_up=l, hg=hg, m_down=md, l_down=ld,
                             a=pol.limb.act(h, inp["msg_down"], inp["age_down"])).items():
                torch.testing.assert_close(out[k], v, rtol=0, atol=0)
    man = json.loads((tmp_path / "pol" / "manifest.json").read_text())
    assert man["torch_version"] == torch.__version__ and "dims" in man


def _trainer(tmp_path, env_factory, method="flycns"):
    cfg = default_config(method, 0.25, out_dir=str(tmp_path), total_steps=8 * 6 * 6, seed=3)
    cfg.ppo.num_envs, cfg.ppo.unroll, cfg.ppo.epochs, cfg.ppo.minibatches = 8, 6, 2, 2
    cfg.comm.anneal_end = 0.5
    return Trainer(cfg, env_factory=env_factory, log=lambda s: None)


def _params(t):
    return torch.cat([p.detach().flatten() for p in list(t.policy.parameters()) + list(t.critic.parameters())])


@pytest.mark.parametrize("env_kind", ["fake", "go1"])
def test_resume_after_kill_gives_the_same_next_update(tmp_path, env_kind):
    if env_kind == "go1":
        pytest.importorskip("flycns_sim.env")
        from flycns_sim.env import Go1JoystickEnv

        factory = lambda: Go1JoystickEnv(8, seed=3, num_threads=1)
    else:
        factory = lambda: FakeEnv(8, seed=3)
    a = _trainer(tmp_path / "a", factory)
    for _ in range(3):
        a.iterate()
    a.save()  # "killed" here: a new process would rebuild everything from config + checkpoint
    row_a = a.iterate()
    b = _trainer(tmp_path / "a", factory)
    assert b.try_resume() and b.iteration == 3
    row_b = b.iterate()
    torch.testing.assert_close(_params(a), _params(b), rtol=0, atol=0)
    assert a.lam == b.lam and row_a["reward"] == row_b["reward"]


def test_same_seed_gives_the_same_run(tmp_path):
    f = lambda: FakeEnv(8, seed=3)
    a, b = _trainer(tmp_path / "a", f), _trainer(tmp_path / "b", f)
    for _ in range(2):
        a.iterate(), b.iterate()
    torch.testing.assert_close(_params(a), _params(b), rtol=0, atol=0)


def test_resume_from_a_source_seeds_the_run_once_and_then_its_own_progress_wins(tmp_path):
    f = lambda: FakeEnv(8, seed=3)
    source = _trainer(tmp_path / "source", f)
    source.iterate()
    source.save()
    out = tmp_path / "continued"
    assert adopt_checkpoint(out, tmp_path / "source" / "checkpoint.pt")
    run = _trainer(out, f)
    assert run.try_resume() and run.iteration == 1
    run.iterate()
    run.save()
    # The same command again: OUT's own checkpoint (iteration 2) is kept, not the source's.
    assert not adopt_checkpoint(out, tmp_path / "source" / "checkpoint.pt")
    again = _trainer(out, f)
    assert again.try_resume() and again.iteration == 2


def test_resume_from_a_missing_checkpoint_names_it(tmp_path):
    with pytest.raises(FileNotFoundError, match="no checkpoint to resume from"):
        adopt_checkpoint(tmp_path / "out", tmp_path / "nowhere.pt")
    assert not (tmp_path / "out" / "checkpoint.pt").exists()


def test_ctrl_c_during_training_stops_at_the_iteration_boundary_with_a_checkpoint(tmp_path):
    import os
    import signal

    class InterruptedEnv(FakeEnv):
        calls = 0

        def step(self, action):
            InterruptedEnv.calls += 1
            if InterruptedEnv.calls == 8:  # inside the second iteration's rollout (6 steps each)
                os.kill(os.getpid(), signal.SIGINT)
            return super().step(action)

    before = signal.getsignal(signal.SIGINT)
    t = _trainer(tmp_path, lambda: InterruptedEnv(8, seed=3))
    t.run()
    assert t.stop_requested and t.iteration == 2 < t.total_iterations
    assert len((tmp_path / "progress.csv").read_text().splitlines()) == 1 + 2  # header and two rows
    again = _trainer(tmp_path, lambda: FakeEnv(8, seed=3))
    assert again.try_resume() and again.iteration == 2
    assert signal.getsignal(signal.SIGINT) is before  # the caller's Ctrl-C handling is back
