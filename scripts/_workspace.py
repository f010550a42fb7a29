"""The one preamble of the Python programs in scripts/: where the workspace is, and how to run in it.

  import _workspace
  _workspace.use_venv()     # training and evaluation: the project's .venv, the src/ packages importable
  _workspace.use_ros_env()  # programs that start ROS nodes: bootstrap (scripts/setup) and .flycns_env
"""
from __future__ import annotations

import os
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
_VENV = ROOT / ".venv"


def use_venv() -> None:
    """Re-run this program under the project's venv (when it exists and is not the running one), and
    put the workspace's pure-Python packages (src/*/ with a package.xml) on sys.path."""
    python = _VENV / "bin" / "python"
    if python.exists() and pathlib.Path(sys.prefix).resolve() != _VENV.resolve():
        os.execv(str(python), [str(python), *sys.argv])
    for pkg in sorted((ROOT / "src").iterdir()):
        if (pkg / "package.xml").exists() and str(pkg) not in sys.path:
            sys.path.insert(0, str(pkg))


def use_ros_env() -> None:
    """Bootstrap whatever is missing, then re-run this program with .flycns_env sourced (ROS paths,
    the built interfaces); a no-op once inside it."""
    if "FLYCNS_ROOT" in os.environ:
        return
    subprocess.run(["bash", str(ROOT / "scripts" / "setup")], check=True, stdout=subprocess.DEVNULL)
    script = os.path.abspath(sys.argv[0])
    os.execvp("bash", ["bash", "-c", f'. "{ROOT}/.flycns_env" && exec python "{script}" "$@"',
                       os.path.basename(script), *sys.argv[1:]])
