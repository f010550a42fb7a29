"""scripts/export_policy never overwrites a policy folder unasked and refuses a bad checkpoint
before touching anything."""
import errno
import json
import pathlib
import shutil
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
SHIPPED = ROOT / "policies" / "full"


def _export(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "scripts" / "export_policy"), *map(str, args)],
                          capture_output=True, text=True)


def _snapshot(folder: pathlib.Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_a_folder_holding_a_policy_is_refused_and_left_as_it_was(tmp_path):
    folder = tmp_path / "full"
    shutil.copytree(SHIPPED, folder)
    before = _snapshot(folder)
    res = _export(SHIPPED / "checkpoint.pt", folder)
    assert res.returncode != 0 and "already holds a policy" in res.stderr and "--force" in res.stderr
    assert _snapshot(folder) == before


def test_force_replaces_the_folder_and_the_manifest_lists_only_what_was_written(tmp_path):
    folder = tmp_path / "pol"
    folder.mkdir()
    (folder / "central.pt").write_bytes(b"a stale artifact of another method")
    (folder / "checkpoint.pt").write_bytes(b"a stale checkpoint")
    (folder / "notes.txt").write_text("not a policy file: kept")
    res = _export(SHIPPED / "checkpoint.pt", folder, "--no-checkpoint", "--force")
    assert res.returncode == 0, res.stderr
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["artifacts"] == ["coordinator.pt", "limb.pt"]
    assert sorted(p.name for p in folder.iterdir()) == ["coordinator.pt", "limb.pt", "manifest.json", "notes.txt"]


def test_a_corrupt_checkpoint_is_named_and_the_folder_is_not_touched(tmp_path):
    bad = tmp_path / "checkpoint.pt"
    bad.write_bytes((SHIPPED / "checkpoint.pt").read_bytes()[:5000])  # a torn copy
    folder = tmp_path / "pol"
    shutil.copytree(SHIPPED, folder)
    before = _snapshot(folder)
    for args in ((bad, folder, "--force"), (tmp_path / "missing.pt", tmp_path / "new")):
        res = _export(*args)
        assert res.returncode != 0 and str(args[0]) in res.stderr and "Traceback" not in res.stderr
    assert "not a readable checkpoint" in _export(bad, folder, "--force").stderr
    assert _snapshot(folder) == before and not (tmp_path / "new").exists()


def test_a_checkpoint_is_never_exported_over_its_own_folder_even_with_force(tmp_path):
    folder = tmp_path / "run"
    shutil.copytree(SHIPPED, folder)
    before = _snapshot(folder)
    for extra in ((), ("--no-checkpoint",)):
        res = _export(folder / "checkpoint.pt", folder, "--force", *extra)
        assert res.returncode != 0 and "lies in" in res.stderr and "Traceback" not in res.stderr
    assert _snapshot(folder) == before


def _replacing_fails_with(folder: pathlib.Path, code: int) -> None:
    """Export the shipped checkpoint over `folder` in process (--force) and expect OSError `code`."""
    from flycns_learning import policy_io

    with pytest.raises(OSError) as failed:
        policy_io.export_checkpoint(SHIPPED / "checkpoint.pt", folder, replace=True)
    assert failed.value.errno == code


def test_an_export_that_fails_midway_leaves_the_folder_as_it_was(tmp_path, monkeypatch):
    from flycns_learning import policy_io

    folder = tmp_path / "pol"
    shutil.copytree(SHIPPED, folder)
    before = _snapshot(folder)

    def full_disk(policy, out_dir, manifest):
        pathlib.Path(out_dir).mkdir(parents=True)
        (pathlib.Path(out_dir) / "limb.pt").write_bytes(b"half an artifact")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(policy_io, "export_policy", full_disk)
    _replacing_fails_with(folder, errno.ENOSPC)
    assert _snapshot(folder) == before  # a staging folder left behind would be in it
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pol"]


def test_a_swap_that_fails_at_the_last_move_puts_the_old_policy_back(tmp_path, monkeypatch):
    from flycns_learning import policy_io

    folder = tmp_path / "pol"
    shutil.copytree(SHIPPED, folder)
    before = _snapshot(folder)
    replace = policy_io.os.replace

    def cross_device(src, dst):
        if pathlib.Path(dst).name == "manifest.json" and ".export-" in str(src):
            raise OSError(errno.EXDEV, "Invalid cross-device link")
        replace(src, dst)

    monkeypatch.setattr(policy_io.os, "replace", cross_device)
    _replacing_fails_with(folder, errno.EXDEV)
    assert _snapshot(folder) == before
