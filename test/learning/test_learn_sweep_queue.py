"""scripts/sweep's queue: an entry's extra scripts/train flags, and the Table I queue's order."""
import importlib.machinery
import importlib.util
import pathlib
import sys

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


def test_the_age_remedy_entries_sit_after_periodic_b025_and_keep_the_table_order():
    sweep = _sweep()
    recipe, entries = sweep.read_queue(REPO / "sweep" / "table1.txt")
    names = [e["name"] for e in entries]
    at = names.index("periodic_b025")
    assert names[at + 1:at + 4] == ["flycns_b025_age", "asym_b025_age", "flycns_b050"]
    assert [n for n in names if not n.endswith("_age")][:4] == ["flycns_b025", "asym_b025", "periodic_b025", "flycns_b050"]
    for name, method in (("flycns_b025_age", "flycns"), ("asym_b025_age", "asym")):
        entry = entries[names.index(name)]
        assert (entry["method"], entry["budget"], entry["seed"]) == (method, 0.25, 0)
        cmd = sweep.command(entry, recipe)
        assert cmd[cmd.index("--out") - 1] == "--router-age" and cmd[7:7 + len(recipe)] == recipe
