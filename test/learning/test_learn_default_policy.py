"""policies/DEFAULT is the best FlyCNS at 25 % on the validation resets (seeds 100-103 pooled), never on the
held-out ones."""
import json

import pytest

from flycns_learning import default_policy


def record(S, falls=0, bits=(400.0, 1500.0)):
    mode = dict(S=S, bits_up=bits[0], bits_down=bits[1],
                per_reset=dict(S=[S] * 16, completed=[False] * falls + [True] * (16 - falls)))
    return dict(settings=dict(seed=100, num_resets=16), official=mode, scripted=dict(mode))


def write(folder, name, method="flycns", budget=0.25, validation=None, held_out_S=None, wide="same"):
    """wide: the validation_wide record of each of its 3 seeds ("same": validation's; None: not stored)."""
    (folder / name).mkdir()
    evaluation = {} if validation is None else dict(validation=validation)
    if validation is not None and wide is not None:
        evaluation["validation_wide"] = {str(s): validation if wide == "same" else wide for s in (101, 102, 103)}
    if held_out_S is not None:
        evaluation["held_out"] = {"1000": record(held_out_S)}
    (folder / name / "manifest.json").write_text(json.dumps(dict(method=method, budget=budget, evaluation=evaluation)))


def test_the_highest_validation_score_is_chosen_whatever_the_held_out_scores_say(tmp_path):
    write(tmp_path, "flycns_b025", validation=record(0.80), held_out_S=0.95)
    write(tmp_path, "flycns_b025_age", validation=record(0.82), held_out_S=0.60)
    assert default_policy.choose(tmp_path, write=True).name == "flycns_b025_age"
    assert (tmp_path / "DEFAULT").read_text() == "flycns_b025_age\n"


def test_a_candidate_over_the_budget_on_validation_loses_to_one_within_it(tmp_path):
    write(tmp_path, "flycns_b025", validation=record(0.80))
    write(tmp_path, "flycns_b025_age", validation=record(0.85, bits=(600.0, 1500.0)))  # 2100 > 2056
    assert default_policy.choose(tmp_path).name == "flycns_b025"


def test_other_methods_budgets_and_folders_without_validation_are_not_candidates(tmp_path):
    write(tmp_path, "asym_b025", method="asym", validation=record(0.9))
    write(tmp_path, "flycns_b050", budget=0.5, validation=record(0.9))
    write(tmp_path, "flycns_b025_new", held_out_S=0.9)
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "manifest.json").write_text("{")
    write(tmp_path, "flycns_b025", validation=record(0.7, falls=2))
    assert [c.name for c in default_policy.candidates(tmp_path)] == ["flycns_b025"]


def test_without_a_candidate_default_is_left_alone_and_the_command_fails(tmp_path, capsys):
    (tmp_path / "DEFAULT").write_text("flycns_b025\n")
    assert default_policy.main(["--policies", str(tmp_path), "--write"]) == 1
    assert (tmp_path / "DEFAULT").read_text() == "flycns_b025\n"
    assert "no flycns policy" in capsys.readouterr().err


def test_equal_scores_go_to_fewer_falls():
    a = default_policy.Candidate("a", 0.8, 2, 1900.0)
    b = default_policy.Candidate("b", 0.8, 0, 1900.0)
    assert sorted([a, b], key=default_policy.Candidate.rank)[0] is b


def test_the_choice_pools_all_64_validation_resets_and_needs_the_wide_set(tmp_path):
    write(tmp_path, "flycns_b025", validation=record(0.90), wide=record(0.70))  # pooled 0.75
    write(tmp_path, "flycns_b025_age", validation=record(0.78), wide=record(0.80))  # pooled 0.795
    write(tmp_path, "flycns_b025_new", validation=record(0.99), wide=None)
    ranked = default_policy.candidates(tmp_path)
    assert [c.name for c in ranked] == ["flycns_b025_age", "flycns_b025"]
    assert ranked[1].S == pytest.approx(0.75)
