"""scripts/report rebuilds Table I, its CSV, figures and the README block from stored manifests only."""
import csv
import io
import json
import pathlib
import statistics

import pytest

from flycns_learning import report

ROOT = pathlib.Path(__file__).resolve().parents[2]
PAPER = ROOT / "data" / "flycns_paper_results.csv"
HELD_OUT_SEEDS = (1000, 1001, 1002, 1003)


def summary(S, completed=None, bits=(500.0, 1400.0), completion=None, per_reset_bits=None, send_rates=None):
    """A mode summary as the evaluator stores it; per_reset only when completed is given."""
    s = {"S": S, "R_v": 0.9, "NS_pct": 0.2, "e_v": 0.2, "e_w": 0.19, "bits_up": bits[0], "bits_down": bits[1],
         "pass": 1.0}
    if completed is not None:
        n = len(completed)
        up, down = per_reset_bits or ([bits[0]] * n, [bits[1]] * n)
        s["per_reset"] = dict(S=[S] * n, bits_up=up, bits_down=down, completed=completed)
        s["completion"] = sum(completed) / n
    else:
        s["completion"] = 1.0 if completion is None else completion
    if send_rates is not None:
        s["send_rate_up"], s["send_rate_down"] = send_rates
    return s


def eval_set(scores, resets=16, noise=True, **summary_kw):
    """{seed: {settings, official, scripted}} with official S = scores[k] and scripted S = scores[k] + 0.01."""
    return {str(seed): dict(settings=dict(num_resets=resets, steps=1000, noise=noise, seed=seed, gate_mode=None),
                            official=summary(s, **summary_kw), scripted=summary(s + 0.01, **summary_kw))
            for seed, s in zip(HELD_OUT_SEEDS, scores)}


def write_policy(folder, name, method="flycns", budget=0.25, seed=0, evaluation=None, **extra):
    d = folder / name
    d.mkdir(parents=True)
    manifest = dict(method=method, budget=budget, seed=seed, env_steps=dict(total=25_006_080),
                    wall_time_s=dict(ppo=5230.9, pretrain=661.6), evaluation=evaluation or {}, **extra)
    (d / "manifest.json").write_text(json.dumps(manifest))


def rows_for(folder):
    return report.table1_rows(report.load_policies(folder), report.read_paper(PAPER))


def row(rows, method="flycns", budget="0.25", mode="O", variant=""):
    (r,) = [r for r in rows if (r["method"], r["budget"], r["mode"], r["variant"]) == (method, budget, mode, variant)]
    return r


def markdown_cells(markdown, method="FlyCNS", budget="25 %", mode="O"):
    lines = [line for line in markdown.splitlines() if line.startswith("|")]
    head = [c.strip() for c in lines[0].strip("|").split("|")]
    for line in lines[2:]:
        cells = dict(zip(head, (c.strip() for c in line.strip("|").split("|"))))
        if (cells["method"], cells["budget"], cells["mode"]) == (method, budget, mode):
            return cells
    raise AssertionError(f"no row {method} {budget} {mode}")


def test_several_training_seeds_give_mean_and_sample_sd_over_the_seeds(tmp_path):
    per_seed = {0: [0.70, 0.72, 0.74, 0.76], 1: [0.80] * 4, 2: [0.60, 0.62, 0.64, 0.66]}
    for seed, scores in per_seed.items():
        write_policy(tmp_path, "flycns_b025" + (f"_s{seed}" if seed else ""), seed=seed,
                     evaluation=dict(held_out=eval_set(scores)))
    r = row(rows_for(tmp_path))
    seed_means = [statistics.mean(v) for v in per_seed.values()]
    assert r["train_seeds"] == 3 and r["S_sd_over"] == report.SD_OVER_TRAINING
    assert r["S"] == pytest.approx(statistics.mean(seed_means), abs=1e-4)
    assert r["S_sd"] == pytest.approx(statistics.stdev(seed_means), abs=1e-4)
    assert r["pass_of"] == 3 and r["falls"] == 0 and r["resets"] == 3 * 64
    cell = markdown_cells(report.table1_markdown(rows_for(tmp_path)))["S"]
    assert cell == f"{r['S']:.3f} ± {r['S_sd']:.3f}"


def test_one_training_seed_reports_the_sd_over_its_held_out_seeds_and_marks_it(tmp_path):
    scores = [0.70, 0.72, 0.74, 0.76]
    write_policy(tmp_path, "flycns_b025", evaluation=dict(held_out=eval_set(scores)))
    r = row(rows_for(tmp_path))
    assert r["S_sd_over"] == report.SD_OVER_EVAL
    assert r["S_sd"] == pytest.approx(statistics.stdev(scores), abs=1e-4)
    assert markdown_cells(report.table1_markdown(rows_for(tmp_path)))["S"].endswith("†")


def test_fall_rate_counts_falls_per_reset_and_falls_back_to_the_completed_fraction(tmp_path):
    two_falls = [True] * 14 + [False, False]
    write_policy(tmp_path, "flycns_b025", evaluation=dict(held_out=eval_set([0.8] * 4, completed=two_falls)))
    write_policy(tmp_path, "asym_b025", method="asym",
                 evaluation=dict(held_out=eval_set([0.5] * 4, completion=0.875)))  # no per_reset: 2 of 16 fell
    rows = rows_for(tmp_path)
    assert (row(rows)["falls"], row(rows)["resets"]) == (8, 64)
    assert (row(rows, "asym")["falls"], row(rows, "asym")["resets"]) == (8, 64)
    assert row(rows)["pass"] == 0  # a fall fails the paper's criterion
    assert markdown_cells(report.table1_markdown(rows))["falls"] == "8/64"


def test_worst_block_is_the_highest_8_reset_mean_against_the_budget_limit(tmp_path):
    up = [200.0] * 8 + [1200.0] * 8  # the second block of each seed sends more than 25 % allows
    down = [1000.0] * 16
    write_policy(tmp_path, "flycns_b025", evaluation=dict(
        held_out=eval_set([0.8] * 4, completed=[True] * 16, per_reset_bits=(up, down))))
    r = row(rows_for(tmp_path))
    assert r["worst_block_bits"] == pytest.approx(2200.0)
    assert r["bit_limit"] == round(0.25 * 8224)
    assert markdown_cells(report.table1_markdown(rows_for(tmp_path)))["worst 8-reset C / limit"] == "2200 / 2056 (over)"


def test_worst_block_skips_resets_without_bits(tmp_path):
    up = [None] + [300.0] * 15  # the evaluator stores None for a reset that fell before its first step
    write_policy(tmp_path, "flycns_b025", evaluation=dict(
        held_out=eval_set([0.8] * 4, completed=[False] + [True] * 15, per_reset_bits=(up, [1000.0] * 16))))
    assert row(rows_for(tmp_path))["worst_block_bits"] == pytest.approx(1300.0)


def test_missing_keys_give_dashes_and_no_extra_columns(tmp_path):
    write_policy(tmp_path, "flycns_b025", evaluation=dict(held_out=eval_set([0.8] * 4)))  # no per_reset
    write_policy(tmp_path, "asym_b025", method="asym", evaluation=dict(noise_on=eval_set([0.3])["1000"]))
    central = eval_set([0.9] * 4)
    for entry in central.values():
        for mode in report.MODES:
            del entry[mode]["bits_up"], entry[mode]["bits_down"]
    write_policy(tmp_path, "central", method="central", budget=1.0, evaluation=dict(held_out=central))
    markdown = report.table1_markdown(rows_for(tmp_path))
    assert markdown_cells(markdown)["worst 8-reset C / limit"] == "–"
    asym = markdown_cells(markdown, "ASYM")
    assert asym["policy"] == "asym_b025" and {asym[k] for k in ("S", "C (up / down)", "falls", "pass")} == {"–"}
    assert markdown_cells(markdown, "Central", "ref")["C (up / down)"] == "–"
    assert markdown_cells(markdown, "PERIODIC", "50 %")["policy"] == "–"  # a paper row we have no policy for
    assert "noise off" not in markdown


def test_noise_off_and_robustness_sets_get_columns_when_stored(tmp_path):
    write_policy(tmp_path, "flycns_b025", evaluation=dict(
        held_out=eval_set([0.8] * 4), held_out_noise_off=eval_set([0.85] * 4, completed=[True] * 15 + [False]),
        held_out_solver_converged=eval_set([0.75] * 4)))
    rows = rows_for(tmp_path)
    cells = markdown_cells(report.table1_markdown(rows))
    assert cells["S noise off (falls)"] == "0.850 (4/64)"
    assert cells["S solver converged (falls)"] == "0.750 (0/64)"
    assert "S domain rand. (falls)" not in cells
    assert row(rows)["domain_randomization_S"] is None


def test_validation_scores_stay_out_of_table1(tmp_path):
    write_policy(tmp_path, "flycns_b025", evaluation=dict(
        validation=eval_set([0.99])["1000"], held_out=eval_set([0.8] * 4)))
    assert row(rows_for(tmp_path))["S"] == pytest.approx(0.8)
    (val,) = [v for v in report.validation_rows(report.load_policies(tmp_path)) if v["mode"] == "O"]
    assert (val["set"], val["S"], val["resets"]) == ("validation", 0.99, 16)


def test_archived_policies_are_not_read(tmp_path):
    write_policy(tmp_path, "flycns_b025", evaluation=dict(held_out=eval_set([0.8] * 4)))
    write_policy(tmp_path / "archive", "flycns_b025_old", seed=1, evaluation=dict(held_out=eval_set([0.1] * 4)))
    assert [p.name for p in report.load_policies(tmp_path)] == ["flycns_b025"]


def test_csv_and_markdown_agree(tmp_path):
    for seed in (0, 1):
        write_policy(tmp_path, f"flycns_b025_s{seed}", seed=seed, evaluation=dict(
            held_out=eval_set([0.7 + 0.05 * seed] * 4, completed=[True] * 15 + [False])))
    rows = rows_for(tmp_path)
    table = list(csv.DictReader(io.StringIO(report.to_csv(rows, report.TABLE1_COLUMNS))))
    markdown = report.table1_markdown(rows)
    assert len(table) == len(rows)
    for c in table:
        cells = markdown_cells(markdown, report.PAPER_METHOD[c["method"]], report.budget_display(c["budget"]), c["mode"])
        assert cells["paper S"] == f"{float(c['paper_S']):.3f} ± {float(c['paper_S_sd']):.3f}"
        if not c["S"]:
            assert cells["S"] == "–"
            continue
        assert cells["S"] == f"{float(c['S']):.3f} ± {float(c['S_sd']):.3f}"
        assert cells["C (up / down)"] == f"{float(c['C']):.0f} ({float(c['C_up']):.0f} / {float(c['C_down']):.0f})"
        assert cells["falls"] == f"{c['falls']}/{c['resets']}" == "8/128"  # one fall per evaluation seed
        assert cells["pass"] == f"{c['pass']}/{c['pass_of']}"


def test_readme_splice_replaces_only_between_the_markers_and_is_idempotent():
    text = f"# title\n\nprose before\n{report.BEGIN}\nold table\n{report.END}\nprose after\n"
    once = report.splice_readme(text, "new table\n")
    assert once == f"# title\n\nprose before\n{report.BEGIN}\nnew table\n{report.END}\nprose after\n"
    assert report.splice_readme(once, "new table\n") == once


def test_readme_without_markers_is_refused():
    with pytest.raises(ValueError):
        report.splice_readme("# no markers\n", "table")


def test_build_writes_tables_figures_and_the_readme_block(tmp_path):
    policies, curves, out = tmp_path / "policies", tmp_path / "curves", tmp_path / "out"
    rates = ([0.1, 0.3, 0.2, 0.15], [0.3, 0.35, 0.4, 0.3])
    write_policy(policies, "flycns_b025", evaluation=dict(held_out=eval_set([0.8] * 4, completed=[True] * 16,
                                                                            send_rates=rates)))
    curves.mkdir()
    (curves / "flycns_b025.csv").write_text("iteration,env_steps,eval_S\n1,20480,\n50,1024000,0.3\n100,2048000,0.5\n")
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{report.BEGIN}\n{report.END}\noutro\n")
    report.build(policies, curves, PAPER, out, readme)
    for name in ("table1.md", "table1.csv", "validation.md", "validation.csv"):
        assert (out / name).stat().st_size > 0
    for name in ("s_vs_bits.png", "learning_curves_b025.png", "send_rates.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = readme.read_text()
    assert text.startswith("intro\n") and text.endswith(f"{report.END}\noutro\n")
    assert (out / "table1.md").read_text().strip() in text and "](out/send_rates.png)" in text
    report.build(policies, curves, PAPER, out, readme)
    assert readme.read_text() == text


def test_no_curves_and_no_send_rates_leave_those_figures_out(tmp_path):
    write_policy(tmp_path / "policies", "flycns_b025", evaluation=dict(held_out=eval_set([0.8] * 4)))
    written = report.build(tmp_path / "policies", tmp_path / "no_curves", PAPER, tmp_path / "out")
    assert [p.name for p in written if p.suffix == ".png"] == ["s_vs_bits.png"]


def test_help_explains_the_command(capsys):
    with pytest.raises(SystemExit) as done:
        report.main(["--help"])
    assert done.value.code == 0
    assert "held-out" in capsys.readouterr().out


def test_central_sends_no_packets_so_its_cost_cells_are_dashes(tmp_path):
    write_policy(tmp_path, "central", method="central", budget=None,
                 evaluation=dict(held_out=eval_set([0.9] * 4, completed=[1] * 16, bits=(0.0, 0.0))))
    r = row(rows_for(tmp_path), method="central", budget="ref")
    assert r["S"] == pytest.approx(0.9) and r["C"] is None and r["worst_block_bits"] is None
    cells = markdown_cells(report.table1_markdown(rows_for(tmp_path)), method="Central", budget="ref")
    assert cells["C (up / down)"] == "–" and cells["worst 8-reset C / limit"] == "–"


def test_a_calibrated_periodic_policy_sits_in_the_row_of_the_budget_it_was_calibrated_at(tmp_path):
    write_policy(tmp_path, "periodic_b025", method="periodic", budget=0.23985,
                 evaluation=dict(held_out=eval_set([0.8] * 4)))
    assert row(rows_for(tmp_path), method="periodic", budget="0.25")["S"] == pytest.approx(0.8)


def test_a_remedy_of_the_same_method_budget_and_seed_gets_rows_of_its_own_without_the_papers_numbers(tmp_path):
    write_policy(tmp_path, "flycns_b025", evaluation=dict(held_out=eval_set([0.7] * 4)))
    write_policy(tmp_path, "flycns_b025_age", evaluation=dict(held_out=eval_set([0.8] * 4)),
                 dims=dict(router_sees_age=True))
    rows = rows_for(tmp_path)
    base, age = row(rows), row(rows, variant="age routers")
    assert base["S"] == pytest.approx(0.7) and base["train_seeds"] == 1 and base["paper_S"] is not None
    assert age["S"] == pytest.approx(0.8) and age["policies"] == "flycns_b025_age" and age["paper_S"] is None
    names = [(r["method"], r["variant"]) for r in rows if r["budget"] == "0.25" and r["mode"] == "O"]
    assert names.index(("flycns", "age routers")) > names.index(("periodic", ""))  # beneath the base rows
    assert markdown_cells(report.table1_markdown(rows), method="FlyCNS + age routers")["S"].startswith("0.800")


def test_the_error_diffusion_remedy_from_a_schedule_is_labelled_by_what_its_manifest_records(tmp_path):
    write_policy(tmp_path, "flycns_b025_ed", evaluation=dict(held_out=eval_set([0.8] * 4)),
                 gates=dict(mode="diffused"), router_bias_from_rates=True)
    assert row(rows_for(tmp_path), variant="diffused gate + routers from a schedule")["S"] == pytest.approx(0.8)


def test_the_default_policy_line_names_the_marker_and_the_validation_scores_it_was_chosen_on(tmp_path):
    validation = eval_set([0.81], completed=[True] * 15 + [False])["1000"]
    wide = eval_set([0.81] * 3, completed=[True] * 16)
    write_policy(tmp_path, "flycns_b025_age", evaluation=dict(validation=validation, validation_wide=wide))
    assert "needs `--policy`" in report.default_markdown(tmp_path, report.load_policies(tmp_path))
    (tmp_path / "DEFAULT").write_text("flycns_b025_age\n")
    line = report.default_markdown(tmp_path, report.load_policies(tmp_path))
    assert "`flycns_b025_age`" in line and "validation S 0.815" in line and "2 falls" in line
    rows = report.validation_rows(report.load_policies(tmp_path))
    (wide_o,) = [r for r in rows if r["set"] == "validation_wide" and r["mode"] == "O"]
    assert wide_o["seeds"] == "1000,1001,1002" and wide_o["resets"] == 48


def test_the_papers_locomotion_metrics_sit_beside_ours_in_csv_and_markdown(tmp_path):
    write_policy(tmp_path, "flycns_b025", evaluation=dict(held_out=eval_set([0.8] * 4)))
    write_policy(tmp_path, "flycns_b025_age", evaluation=dict(held_out=eval_set([0.8] * 4)),
                 dims=dict(router_sees_age=True))
    rows = rows_for(tmp_path)
    paper = report.read_paper(PAPER)[("flycns", "0.25", "O")]
    (c,) = [c for c in csv.DictReader(io.StringIO(report.to_csv(rows, report.TABLE1_COLUMNS)))
            if (c["method"], c["budget"], c["mode"], c["variant"]) == ("flycns", "0.25", "O", "")]
    assert [float(c[f"paper_{k}"]) for k in ("R_v", "NS_pct", "e_v", "e_w")] == [
        float(paper[k]) for k in ("R_v", "NS_pct", "e_v", "e_w")]
    cells = markdown_cells(report.table1_markdown(rows))
    assert cells["R_v (paper)"] == f"0.900 ({float(paper['R_v']):.3f})"  # ours: summary()'s R_v of 0.9
    assert cells["e_ω (paper)"] == f"0.190 ({float(paper['e_w']):.3f})"
    age = markdown_cells(report.table1_markdown(rows), method="FlyCNS + age routers")
    assert age["NS % (paper)"] == "0.200" and row(rows, variant="age routers")["paper_R_v"] is None


def test_a_paper_row_without_a_policy_shows_the_papers_metrics_beside_a_dash(tmp_path):
    write_policy(tmp_path, "flycns_b025", evaluation=dict(held_out=eval_set([0.8] * 4)))
    cells = markdown_cells(report.table1_markdown(rows_for(tmp_path)), method="ASYM", budget="50 %")
    assert cells["R_v (paper)"] == "– (0.694)" and cells["NS % (paper)"] == "– (10.036)"


def test_central_has_no_bus_so_it_gets_no_send_rate_panel(tmp_path):
    rates = ([0.0] * 4, [0.0] * 4)
    write_policy(tmp_path, "central", method="central", budget=None,
                 evaluation=dict(held_out=eval_set([0.9] * 4, send_rates=rates)))
    write_policy(tmp_path, "flycns_b025", evaluation=dict(held_out=eval_set([0.8] * 4, send_rates=rates)))
    assert list(report.send_rates(report.load_policies(tmp_path))) == ["flycns_b025"]


def test_stale_names_the_files_a_changed_manifest_would_rewrite(tmp_path):
    policies, out, readme = tmp_path / "policies", tmp_path / "out", tmp_path / "README.md"
    write_policy(policies, "flycns_b025", evaluation=dict(held_out=eval_set([0.8] * 4)))
    readme.write_text(f"intro\n{report.BEGIN}\n{report.END}\n")
    generate = lambda: report.generate(policies, tmp_path / "no_curves", PAPER, out, readme)  # noqa: E731
    assert report.stale(generate()) == [out / n for n in ("table1.md", "table1.csv", "validation.md",
                                                            "validation.csv")] + [readme]
    report.build(policies, tmp_path / "no_curves", PAPER, out, readme)
    assert report.stale(generate()) == []
    write_policy(policies, "asym_b025", method="asym", evaluation=dict(noise_on=eval_set([0.3])["1000"]))
    assert report.stale(generate()) == [out / "table1.md", out / "table1.csv", out / "validation.md",
                                        out / "validation.csv", readme]


def test_a_recipes_training_seeds_are_one_curve_with_their_band_at_the_steps_all_scored():
    curves = {"flycns_b025_age": [(1, 0.2), (2, 0.4), (3, 0.6)], "flycns_b025_age_s1": [(1, 0.4), (2, 0.8)],
              "flycns_b025_age_s2": [(1, 0.3), (2, 0.6), (3, 0.9)], "asym_b025": [(1, 0.1)]}
    groups = report.seed_groups(curves)
    assert sorted(groups) == ["asym_b025", "flycns_b025_age"] and len(groups["flycns_b025_age"]) == 3
    steps, mean, low, high = report.seed_band(groups["flycns_b025_age"])
    assert steps == [1, 2] and low == [0.2, 0.4] and high == [0.4, 0.8]
    assert mean == pytest.approx([0.3, 0.6])
