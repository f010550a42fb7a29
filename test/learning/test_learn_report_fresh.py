"""The committed results are what `scripts/report --readme` builds from the committed manifests.

A commit that lands or changes a policies/*/manifest.json (or a curve, or the paper's CSV) without
regenerating fails here. Only text is compared: tables, CSVs and the README block; the PNGs' bytes
depend on the matplotlib build, so they are not. Nothing is drawn and no model is loaded.
"""
import difflib
import pathlib

from flycns_learning import report

ROOT = pathlib.Path(__file__).resolve().parents[2]
COMMAND = "scripts/report --readme"


def generated() -> report.Generated:
    # the same inputs and outputs as scripts/report's defaults
    return report.generate(ROOT / "policies", ROOT / "sweep" / "curves", ROOT / "data" / "flycns_paper_results.csv",
                           ROOT / "docs" / "results", ROOT / "README.md")


def explain(paths: list[pathlib.Path], texts: dict[pathlib.Path, str]) -> str:
    """Which files are out of date, the command that rewrites them, and the start of the first diff."""
    first = paths[0]
    old = first.read_text().splitlines() if first.is_file() else []
    diff = list(difflib.unified_diff(old, texts[first].splitlines(), "committed", "generated", lineterm="", n=0))
    names = ", ".join(str(p.relative_to(ROOT)) for p in paths)
    shown = "\n".join(line[:160] + ("…" if len(line) > 160 else "") for line in diff[:12])  # table rows are long
    return f"{names} out of date with the manifests: run `{COMMAND}` and commit the result\n{shown}"


def test_committed_tables_are_what_the_report_builds_from_the_committed_manifests():
    g = generated()
    tables = [p for p in report.stale(g) if p.parent == ROOT / "docs" / "results"]
    assert not tables, explain(tables, g.texts)


def test_the_readme_results_block_is_what_the_report_builds():
    g = generated()
    readme = [p for p in report.stale(g) if p == ROOT / "README.md"]
    assert not readme, explain(readme, g.texts)
