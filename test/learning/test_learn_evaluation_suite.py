"""The evaluation records (per-reset lists, per-limb send rates) and the condition suite that
fills a policy's manifest."""
import json
import os

import numpy as np
import pytest
import torch

from flycns_bridge.bus_spec import BITS_PER_PACKET
from flycns_learning import evaluator, policy_io
from flycns_learning.evaluator import CONDITIONS, Condition, evaluate_policy, evaluate_suite
from flycns_learning.export import export_policy
from flycns_learning.model import Policy


def _export(folder, method: str):
    torch.manual_seed(2)
    pol = Policy("modular", 0.2)
    with torch.no_grad():  # routers near 50 % so that gates really vary
        pol.limb.router_up[-1].bias.fill_(0.0)
        pol.coordinator.router_down[-1].bias.fill_(0.0)
    gates = dict(mode="stochastic", p_min=0.1, seed=7) if method == "flycns" else dict(mode="full")
    export_policy(pol, folder, dict(method=method, gates=gates))
    return folder


@pytest.fixture(scope="module")
def gated_scores(tmp_path_factory):
    folder = _export(tmp_path_factory.mktemp("flycns"), "flycns")
    return evaluate_policy(folder, num_resets=3, steps=15, seed=1000)


def test_per_reset_lists_average_to_the_summary(gated_scores):
    for mode in ("official", "scripted"):
        s = gated_scores[mode]
        rec = s["per_reset"]
        assert set(rec) == {"S", "bits_up", "bits_down", "completed"} and all(len(v) == 3 for v in rec.values())
        assert np.mean(rec["S"]) == pytest.approx(s["S"], abs=1e-4)
        for key in ("bits_up", "bits_down"):
            assert np.mean(rec[key]) == pytest.approx(s[key], abs=0.1)
        assert np.mean(rec["completed"]) == s["completion"]
        json.dumps(s, allow_nan=False)  # plain JSON lists and floats


def test_send_rates_are_fractions_that_add_up_to_the_bits_of_a_gated_policy(gated_scores):
    for mode in ("official", "scripted"):
        s = gated_scores[mode]
        for d in ("up", "down"):
            rates = s[f"send_rate_{d}"]
            assert len(rates) == 4 and all(0 <= r <= 1 for r in rates)
            assert BITS_PER_PACKET * sum(rates) == pytest.approx(s[f"bits_{d}"], abs=0.01)
        assert 0 < np.mean(s["send_rate_up"]) < 1


def test_full_communication_sends_every_packet(tmp_path):
    scores = evaluate_policy(_export(tmp_path, "full"), modes=("official",), num_resets=2, steps=5)
    assert scores["official"]["send_rate_up"] == [1.0] * 4 and scores["official"]["send_rate_down"] == [1.0] * 4


def _complete(settings: dict) -> dict:
    per_reset = dict(S=[0.5], bits_up=[0.0], bits_down=[0.0], completed=[True])
    summary = dict(S=0.5, per_reset=per_reset, send_rate_up=[0.0] * 4, send_rate_down=[0.0] * 4)
    return dict(settings=settings, official=summary, scripted=summary)


def _fake_condition(calls: list):
    def run(policy_dir, name, map_units=map):
        calls.append(name)
        cond = CONDITIONS[name]
        scores = {str(s): _complete(dict(seed=s)) for s in cond.seeds}
        return scores if cond.per_seed else scores[str(cond.seeds[0])]
    return run


def _manifest(tmp_path, evaluation: dict):
    (tmp_path / "manifest.json").write_text(json.dumps(dict(method="full", evaluation=evaluation)))
    return tmp_path


def test_suite_runs_only_the_conditions_missing_or_stored_in_an_older_format(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(evaluator, "evaluate_condition", _fake_condition(calls))
    held_out = {str(s): _complete(dict(seed=s)) for s in CONDITIONS["held_out"].seeds}
    old_validation = dict(settings={}, official=dict(S=0.5), scripted=dict(S=0.5))  # no per-reset records
    folder = _manifest(tmp_path, dict(held_out=held_out, validation=old_validation, noise_on={"kept": 1}))
    done = evaluate_suite(folder, ["validation", "held_out", "noise_off"])
    assert calls == ["validation", "held_out_noise_off"] and set(done) == set(calls)
    stored = policy_io.read_manifest(folder)["evaluation"]
    assert set(stored) == {"noise_on", "validation", "held_out", "held_out_noise_off"}
    assert "per_reset" in stored["validation"]["official"]
    calls.clear()
    assert evaluate_suite(folder, ["validation", "held_out", "noise_off"]) == {} and calls == []
    evaluate_suite(folder, ["held_out"], force=True)
    assert calls == ["held_out"]


def test_an_interrupted_suite_keeps_the_conditions_it_finished(tmp_path, monkeypatch):
    calls = []
    fake = _fake_condition(calls)

    def fails_on_the_second(policy_dir, name, map_units=map):
        if calls:
            raise KeyboardInterrupt
        return fake(policy_dir, name)
    monkeypatch.setattr(evaluator, "evaluate_condition", fails_on_the_second)
    folder = _manifest(tmp_path, {})
    with pytest.raises(KeyboardInterrupt):
        evaluate_suite(folder, ["noise_off", "solver_converged"])
    assert list(policy_io.read_manifest(folder)["evaluation"]) == ["held_out_noise_off"]


def test_manifest_is_replaced_by_a_rename_so_a_failed_write_leaves_it_whole(tmp_path, monkeypatch):
    folder = _manifest(tmp_path, dict(noise_on={"S": 1}))
    before = (folder / "manifest.json").read_text()

    def crash(src, dst):
        raise OSError("killed before the rename")
    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(OSError):
        policy_io.add_scores(folder, {"held_out": {"x": 1}})
    assert (folder / "manifest.json").read_text() == before
    assert [p.name for p in folder.iterdir()] == ["manifest.json"]  # no temporary file left


def test_suite_on_a_real_policy_stores_each_condition_with_its_settings(tmp_path, monkeypatch):
    small = Condition(seeds=(5, 6), resets=2, steps=4, config=evaluator.SOLVER_CONVERGED)
    monkeypatch.setitem(CONDITIONS, "held_out_solver_converged", small)
    folder = _export(tmp_path, "flycns")
    evaluate_suite(folder, ["solver_converged"])
    stored = policy_io.read_manifest(folder)["evaluation"]["held_out_solver_converged"]
    assert set(stored) == {"5", "6"}
    settings = stored["5"]["settings"]
    assert settings["condition"] == "held_out_solver_converged" and settings["seed"] == 5
    assert settings["env"] == dict(solver_iterations=50, solver_ls_iterations=50)
    assert len(stored["6"]["scripted"]["per_reset"]["S"]) == 2


def test_deterministic_gates_are_evaluated_only_for_learned_gates_and_send_iff_p_is_at_least_a_half(
        tmp_path, monkeypatch):
    small = Condition(seeds=(5,), resets=2, steps=6, gate_mode="deterministic")
    monkeypatch.setitem(CONDITIONS, "held_out_deterministic_gates", small)
    full = _export(tmp_path / "full", "full")
    assert evaluate_suite(full, ["deterministic_gates"]) == {}
    assert "held_out_deterministic_gates" not in policy_io.read_manifest(full).get("evaluation", {})
    gated = _export(tmp_path / "flycns", "flycns")
    evaluate_suite(gated, ["deterministic_gates"])
    run = policy_io.read_manifest(gated)["evaluation"]["held_out_deterministic_gates"]["5"]
    assert run["settings"]["gate_mode"] == "deterministic"
    by_hand = evaluate_policy(gated, num_resets=2, steps=6, seed=5, gate_mode="deterministic")
    coin = evaluate_policy(gated, num_resets=2, steps=6, seed=5)
    rates = lambda scores: scores["official"]["send_rate_up"] + scores["official"]["send_rate_down"]  # noqa: E731
    assert rates(run) == rates(by_hand) != rates(coin)


def test_a_suite_run_in_two_processes_stores_the_same_numbers_as_in_one(tmp_path, monkeypatch):
    small = Condition(seeds=(5, 6), resets=2, steps=30)
    monkeypatch.setitem(CONDITIONS, "held_out", small)
    one, two = _export(tmp_path / "one", "flycns"), _export(tmp_path / "two", "flycns")
    evaluate_suite(one, ["held_out"])
    evaluate_suite(two, ["held_out"], workers=2)
    stored = [policy_io.read_manifest(folder)["evaluation"]["held_out"] for folder in (one, two)]
    assert stored[0] == stored[1] and set(stored[0]) == {"5", "6"}
    assert list(stored[1]["5"]) == ["settings", "official", "scripted"]
