"""The ros2 launch file starts executables that exist, with parameters their nodes declare.

`launch` is not installable here, so the file is checked statically; scripts/start_graph runs
the same nodes with the same parameters in the graph tests.
"""
import ast
import pathlib
import re

SRC = pathlib.Path(__file__).resolve().parents[2] / "src"
LAUNCH = SRC / "flycns_bringup" / "launch" / "flycns_graph.launch.py"


def _entry_points() -> dict[tuple[str, str], pathlib.Path]:
    out = {}
    for setup in SRC.glob("*/setup.py"):
        for exe, module in re.findall(r'"(\w+) = ([\w.]+):main"', setup.read_text()):
            out[(setup.parent.name, exe)] = SRC / setup.parent.name / (module.replace(".", "/") + ".py")
    return out


def _declared(module: pathlib.Path) -> set[str]:
    return set(re.findall(r'param\(self, "(\w+)"', module.read_text())) | {"qos", "qos_overrides"}


def test_launch_file_nodes_and_parameters_exist():
    tree = ast.parse(LAUNCH.read_text())
    entry_points = _entry_points()
    nodes = [n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "Node"]
    assert len(nodes) == 5
    for node in nodes:
        kw = {k.arg: k.value for k in node.keywords}
        key = (kw["package"].value, kw["executable"].value)
        assert key in entry_points, f"no executable {key}"
        params = {k.value for d in ast.walk(kw["parameters"]) if isinstance(d, ast.Dict) for k in d.keys}
        assert params <= _declared(entry_points[key]), f"{key}: undeclared {params - _declared(entry_points[key])}"
