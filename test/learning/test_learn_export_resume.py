"""Export -> reload in a fresh process gives identical outputs; resume after a kill is exact."""
import csv
import json
import pathlib
import subprocess
import sys

import pytest
import torch

from fake_env import FakeEnv
from flycns_learning.export import export_policy
from flycns_learning.model import Policy
from flycns_learning.checkpoint import adopt_checkpoint
from flycns_learning.config import TrainConfig, default_config
from flycns_learning.runner import Trainer

ROOT = pathlib.Path(__file__).resolve().parents[2]
RELOAD = r"""
import sys, json, torch
d, inp = sys.argv[1], torch.load(sys.argv[2])
torch.set_num_threads(inp["threads"])  # MKL may split a product by thread count, and round it differently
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
    inp = dict(kind=kind, threads=torch.get_num_threads(), state=torch.randn(b, 48) * 2, limb_obs=torch.randn(b, 9), limb_id=torch.tensor([0, 1, 2, 3, 1]),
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


def _trainer(tmp_path, env_factory, method="flycns", precision="bf16", compile_update=False):
    cfg = default_config(method, 0.25, out_dir=str(tmp_path), total_steps=8 * 6 * 6, seed=3, precision=precision,
                         compile_update=compile_update)
    cfg.ppo.num_envs, cfg.ppo.unroll, cfg.ppo.epochs, cfg.ppo.minibatches = 8, 6, 2, 2
    cfg.comm.anneal_end = 0.5
    return Trainer(cfg, env_factory=env_factory, log=lambda s: None)


def _params(t):
    return torch.cat([p.detach().flatten() for p in list(t.policy.parameters()) + list(t.critic.parameters())])


@pytest.mark.parametrize("env_kind,precision,compiled", [("fake", "fp32", False), ("fake", "bf16", True),
                                                         ("go1", "bf16", False)])
def test_resume_after_kill_gives_the_same_next_update(tmp_path, env_kind, precision, compiled):
    if env_kind == "go1":
        pytest.importorskip("flycns_sim.env")
        from flycns_sim.env import Go1JoystickEnv

        factory = lambda: Go1JoystickEnv(8, seed=3, num_threads=1)
    else:
        factory = lambda: FakeEnv(8, seed=3)
    a = _trainer(tmp_path / "a", factory, precision=precision, compile_update=compiled)
    for _ in range(3):
        a.iterate()
    a.save()  # "killed" here: a new process would rebuild everything from config + checkpoint
    row_a = a.iterate()
    b = _trainer(tmp_path / "a", factory, precision=precision, compile_update=compiled)
    assert b.try_resume() and b.iteration == 3
    row_b = b.iterate()
    torch.testing.assert_close(_params(a), _params(b), rtol=0, atol=0)
    assert a.lam == b.lam and row_a["reward"] == row_b["reward"]


@pytest.mark.parametrize("precision,compiled", [("fp32", False), ("bf16", False), ("bf16", True)])
def test_same_seed_gives_the_same_run(tmp_path, precision, compiled):
    f = lambda: FakeEnv(8, seed=3)
    a, b = (_trainer(tmp_path / d, f, precision=precision, compile_update=compiled) for d in "ab")
    for _ in range(2):
        a.iterate(), b.iterate()
    torch.testing.assert_close(_params(a), _params(b), rtol=0, atol=0)


def test_precision_changes_the_run_and_is_kept_by_a_resume(tmp_path):
    f = lambda: FakeEnv(8, seed=3)
    a, b = _trainer(tmp_path / "a", f, precision="fp32"), _trainer(tmp_path / "b", f, precision="bf16")
    a.iterate(), b.iterate()
    assert not torch.equal(_params(a), _params(b))  # the switch really reaches the forward passes
    b.save()
    saved = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=False)["config"]
    assert saved["precision"] == "bf16"
    del saved["precision"]  # a run saved before the switch existed trained in float32
    assert TrainConfig.from_dict(saved).precision == "fp32"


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
    again.run()
    segments = again.history["segments"]  # each start of the run, with the code that ran it
    assert [s["from_iteration"] for s in segments] == [0, 2] and all("commit" in s for s in segments)


def test_in_training_evaluation_scores_the_policy_every_n_iterations_and_at_the_end(tmp_path):
    pytest.importorskip("flycns_sim.env")
    cfg = default_config("flycns", 0.25, out_dir=str(tmp_path), total_steps=8 * 6 * 3, seed=3, compile_update=False,
                         eval_every=2, eval_resets=1)
    cfg.ppo.num_envs, cfg.ppo.unroll, cfg.ppo.epochs, cfg.ppo.minibatches = 8, 6, 1, 1
    t = Trainer(cfg, env_factory=lambda: FakeEnv(8, seed=3), log=lambda s: None)
    t.run()
    with open(tmp_path / "progress.csv") as f:
        scores = [row["eval_S"] for row in csv.DictReader(f)]
    assert scores[0] == "" and len(scores) == 3
    assert all(0.0 <= float(s) <= 1.0 for s in scores[1:])  # iteration 2, and the last one


def test_a_resume_drops_the_progress_rows_logged_after_its_checkpoint(tmp_path):
    f = lambda: FakeEnv(8, seed=3)
    a = _trainer(tmp_path, f)
    a.iterate()
    a.save()
    with open(tmp_path / "progress.csv", "w") as log:  # two iterations logged, then killed before a checkpoint
        log.write("iteration,env_steps\n1,48\n2,96\n")
    b = _trainer(tmp_path, f)
    assert b.try_resume() and b.iteration == 1
    assert (tmp_path / "progress.csv").read_text() == "iteration,env_steps\n1,48\n"


def test_an_export_from_refreshed_scripted_modules_equals_a_fresh_one(tmp_path):
    from flycns_learning.export import script_modules

    torch.manual_seed(0)
    pol = Policy("modular", 0.2)
    scripted = script_modules(pol)
    with torch.no_grad():
        for p in pol.parameters():
            p.add_(0.1 * torch.randn_like(p))  # training moved on since the modules were compiled
    pol.state_norm.update(torch.randn(100, 48) * 2)
    export_policy(pol, tmp_path / "refreshed", dict(method="full"), scripted)
    export_policy(pol, tmp_path / "fresh", dict(method="full"))
    obs, ids = torch.randn(3, 9), torch.tensor([0, 2, 3])
    outs = [torch.jit.load(str(tmp_path / d / "limb.pt")).ascend(obs, ids)[1] for d in ("refreshed", "fresh")]
    torch.testing.assert_close(outs[0], outs[1], rtol=0, atol=0)


def test_manifest_text_keeps_every_value_and_puts_a_list_of_numbers_on_one_line():
    from flycns_learning.export import manifest_text

    manifest = dict(gates=dict(mode="stochastic", p_min=0.0), empty=dict(), none=[],
                    evaluation=dict(held_out={"1000": dict(per_reset=dict(S=[0.91, 0.5, None], completed=[True, False]))}),
                    nested=[dict(a=1), [1, 2]])
    text = manifest_text(manifest)
    assert json.loads(text) == manifest
    assert '"S": [0.91, 0.5, null]' in text and '"completed": [true, false]' in text
    assert manifest_text(dict(a=dict(b=1))) == json.dumps(dict(a=dict(b=1)), indent=1)
