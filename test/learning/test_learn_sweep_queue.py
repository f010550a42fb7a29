"""scripts/sweep: an entry's extra scripts/train flags, the Table I queue's order, what a finished
entry's manifest records, and a sweep stopped during an entry's suite."""
import importlib.machinery
import importlib.util
import json
import pathlib
import sys

import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]


def _sweep():
    sys.path.insert(0, str(REPO / "scripts"))  # its `import _workspace`
    loader = importlib.machinery.SourceFileLoader("sweep_script", str(REPO / "scripts" / "sweep"))
    module = importlib.util.module_from_spec(importlib.util.spec_from_loader(loader.name, loader))
    loader.exec_module(module)
    return module


def test_an_entrys_flags_follow_the_recipe(tmp_path):
    sweep = _sweep()
    queue = tmp_path / "queue.txt"
    queue.write_text("recipe: --steps 10 --lr 1e-4\nplain flycns 0.25 0\nvariant asym 0.5 1  flags=--router-age,--x\n")
    recipe, entries = sweep.read_queue(queue)
    plain, variant = (sweep.command(e, recipe) for e in entries)
    assert plain[plain.index("--lr") + 2] == "--out"
    assert variant[variant.index("--lr") + 2:variant.index("--out")] == ["--router-age", "--x"]


def test_after_the_remedies_every_learned_entry_has_age_routers_and_periodic_is_calibrated_on_that_asym():
    sweep = _sweep()
    recipe, entries = sweep.read_queue(REPO / "sweep" / "table1.txt")
    names = [e["name"] for e in entries]
    assert names[:6] == ["flycns_b025", "asym_b025", "periodic_b025", "flycns_b025_age", "flycns_b025_ed",
                         "asym_b025_age"]
    assert names[-1] == "asym_b025_ed"  # the like-for-like of the remedy that lost on validation: last
    cells = {}
    for e in entries[5:-1]:
        cells.setdefault((e["budget"], e["seed"]), {})[e["method"]] = e
        if e["method"] == "periodic":
            continue
        assert e["name"].startswith(f"{e['method']}_") and "_age" in e["name"]
        cmd = sweep.command(e, recipe)
        assert cmd[cmd.index("--out") - 1] == "--router-age" and cmd[7:7 + len(recipe)] == recipe
    assert sorted(cells) == [(0.1, 0), (0.25, 0), (0.25, 1), (0.25, 2), (0.5, 0), (0.75, 0)]
    for (budget, seed), cell in cells.items():  # PERIODIC on the ASYM of its cell; FlyCNS at 25 % seed 0 came before
        assert cell["periodic"]["rates_from"] == cell["asym"]["name"]
        assert set(cell) == ({"asym", "periodic"} if (budget, seed) == (0.25, 0) else {"flycns", "asym", "periodic"})


def _train_parser():
    sys.path.insert(0, str(REPO / "scripts"))
    loader = importlib.machinery.SourceFileLoader("train_script", str(REPO / "scripts" / "train"))
    module = importlib.util.module_from_spec(importlib.util.spec_from_loader(loader.name, loader))
    loader.exec_module(module)
    return module.parser()


def test_an_entrys_flags_override_the_recipes(tmp_path):
    sweep, parser = _sweep(), _train_parser()
    queue = tmp_path / "queue.txt"
    queue.write_text("recipe: --init a.pt --dagger --steps 10\nplain flycns 0.25 0\n"
                     "variant asym 0.25 0  flags=--init,b.pt,--no-dagger,--gate,diffused\n")
    recipe, entries = sweep.read_queue(queue)
    plain, variant = (parser.parse_args(sweep.command(e, recipe)[1:]) for e in entries)
    assert (plain.init, plain.dagger, plain.gate) == ("a.pt", True, "stochastic")
    assert (variant.init, variant.dagger, variant.gate, variant.steps) == ("b.pt", False, "diffused", 10)


def test_the_diffused_gate_entries_start_from_periodic_with_its_rates_and_no_dagger():
    sweep, parser = _sweep(), _train_parser()
    recipe, entries = sweep.read_queue(REPO / "sweep" / "table1.txt")
    names = [e["name"] for e in entries]
    for name, method in (("flycns_b025_ed", "flycns"), ("asym_b025_ed", "asym")):
        entry = entries[names.index(name)]
        assert (entry["method"], entry["budget"], entry["seed"]) == (method, 0.25, 0)
        cmd = sweep.command(entry, recipe)
        assert cmd[7:7 + len(recipe)] == recipe  # the recipe, then the variant's flags
        a = parser.parse_args(cmd[1:])
        assert a.init == "policies/periodic_b025/checkpoint.pt" and a.gate == "diffused"
        assert a.router_bias_from_rates and a.rate_up is None and not a.dagger  # rates: the parent's manifest
        assert (a.steps, a.lr, a.anneal_end) == (24000000, 1e-4, 0.0)


def test_the_recorded_commands_drop_the_one_off_resume_and_name_paths_from_the_repository_root():
    sweep = _sweep()
    root = str(sweep.ROOT)
    cmd = ["scripts/train", "--method", "asym", "--steps", "10", "--out", f"{root}/runs/sweep/x",
           "--resume-from", f"{root}/sweep/parked/x/checkpoint.pt"]
    rec = sweep.commands("x", cmd)
    assert rec["train"] == "scripts/train --method asym --steps 10 --out runs/sweep/x"
    assert rec["export"] == "scripts/export_policy runs/sweep/x/checkpoint.pt policies/x"
    assert rec["evaluate"] == "scripts/evaluate_policy policies/x --suite --write" and "x" in rec["sweep"]


def test_a_periodic_entrys_rates_trace_to_the_asym_validation_evaluation_they_came_from():
    sweep = _sweep()
    src = sweep.rates_source("asym_b025")
    gates = json.loads((REPO / "policies" / "periodic_b025" / "manifest.json").read_text())["gates"]
    assert (src["rate_up"], src["rate_down"]) == (gates["rate_up"], gates["rate_down"])
    assert src["evaluation"] == "validation" and src["mode"] == "official" and src["settings"]["seed"] == 100
    assert src["source_variant"] == ""  # the base recipe's ASYM: periodic_b025 sits in the base rows


def test_a_periodic_calibrated_on_a_remedy_asym_sits_with_that_remedys_rows():
    from flycns_learning.report import variant_of

    assert variant_of(dict(method="periodic", gates=dict(mode="periodic", rates_from=dict(source_variant="")))) == ""
    calibrated = dict(method="periodic", gates=dict(mode="periodic", rates_from=dict(source_variant="age routers")))
    assert variant_of(calibrated) == "rates of ASYM + age routers"


def _sweep_in(tmp_path, monkeypatch):
    sweep = _sweep()
    for attr, sub in (("ROOT", ""), ("RUNS", "runs/sweep"), ("PARKED", "sweep/parked"), ("DONE", "sweep/done"),
                      ("CURVES", "sweep/curves"), ("EXPORTED", "sweep/exported")):
        monkeypatch.setattr(sweep, attr, tmp_path / sub)
    (tmp_path / "policies").mkdir()
    run = tmp_path / "runs" / "sweep" / "x"
    run.mkdir(parents=True)
    (run / "checkpoint.pt").write_text("trained")
    (run / "progress.csv").write_text("iteration,env_steps\n1,48\n")
    return sweep


def test_a_sweep_stopped_during_the_suite_resumes_the_suite_not_the_training_or_the_export(tmp_path, monkeypatch):
    from flycns_learning import default_policy, evaluator

    sweep = _sweep_in(tmp_path, monkeypatch)
    exports, suites = [], []

    def export(cmd, **_):
        exports.append(cmd)
        folder = pathlib.Path(cmd[2])
        folder.mkdir()
        (folder / "manifest.json").write_text(json.dumps(dict(method="flycns", gates=dict(mode="stochastic"))))

    def stopped_suite(policy_dir, workers=1):
        suites.append(policy_dir)
        raise KeyboardInterrupt  # the session ends mid-suite

    monkeypatch.setattr(sweep.subprocess, "run", export)
    monkeypatch.setattr(evaluator, "evaluate_suite", stopped_suite)
    monkeypatch.setattr(default_policy, "choose", lambda *a, **k: None)
    entry, cmd = dict(name="x", method="flycns"), ["scripts/train", "--out", str(tmp_path / "runs/sweep/x")]
    with pytest.raises(KeyboardInterrupt):
        sweep.finish(entry, cmd)
    assert len(exports) == 1 and sweep.exported_marker("x").exists() and not sweep.is_done("x")

    queue = tmp_path / "queue.txt"
    queue.write_text("recipe: --steps 10\nx flycns 0.25 0\n")
    trained = []
    monkeypatch.setattr(sweep, "run_forwarding_signals", lambda c: trained.append(c) or 0)
    monkeypatch.setattr(evaluator, "evaluate_suite", lambda policy_dir, workers=1: suites.append(policy_dir))
    monkeypatch.setattr(sys, "argv", ["sweep", str(queue)])
    sweep.main()
    assert trained == [] and len(exports) == 1  # neither trained nor exported again
    assert len(suites) == 2 and sweep.is_done("x") and not sweep.exported_marker("x").exists()
    assert not (tmp_path / "policies" / "archive").exists()  # the export was kept, not archived as an old run
    assert json.loads((tmp_path / "policies" / "x" / "manifest.json").read_text())["commands"]["train"]


def test_status_tells_a_runs_share_of_its_steps_and_its_recent_pace():
    sweep = _sweep()
    rows = [dict(env_steps=str(1000 * i), wall_s=str(2.0 * i)) for i in range(1, 31)]  # 500 steps/s
    assert sweep.pace(rows, 60000) == (" of 60000 (50 %), 500 env steps/s over its last 20 iterations: "
                                       "~1 min of PPO left, evaluations not counted")
    assert sweep.pace(rows[:1], 60000) == " of 60000 (2 %)"  # one row: no pace yet
    assert sweep.pace(rows, None) == ""
    assert sweep.total_steps(["--steps", "10", "--lr", "1", "--steps", "20"]) == 20
    assert sweep.total_steps(["--steps=30"]) == 30 and sweep.total_steps(["--lr", "1"]) is None
