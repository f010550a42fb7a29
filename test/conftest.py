"""Make the workspace's pure-Python packages importable straight from src/ in tests."""
import pathlib
import sys

_SRC = pathlib.Path(__file__).resolve().parents[1] / "src"
for pkg in sorted(_SRC.iterdir()):
    if (pkg / "package.xml").exists() and str(pkg) not in sys.path:
        sys.path.insert(0, str(pkg))
