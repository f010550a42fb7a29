"""The ros2 launch file starts start_graph's nodes with start_graph's parameters and defaults.

`launch` and `launch_ros` are not installable here, so the launch file runs against stand-ins
that record what it asks for: its launch arguments, and the Node actions its OpaqueFunction
returns once the arguments have values.
"""
import pathlib
import re
import runpy
import sys
import types

import pytest

from flycns_bridge import auth
from flycns_bringup import launcher
from flycns_bringup.launch_spec import launch_config
from flycns_bringup.launcher import EXECUTABLES, GraphConfig, node_specs

REPO = pathlib.Path(__file__).resolve().parents[2]
SRC = REPO / "src"
LAUNCH = SRC / "flycns_bringup" / "launch" / "flycns_graph.launch.py"


class _Recorded:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


class _LaunchConfiguration:
    def __init__(self, name):
        self.name = name

    def perform(self, context):
        return context[self.name]


@pytest.fixture
def launch_file(monkeypatch):
    """The launch file's module, run against stand-ins for launch and launch_ros."""
    actions = types.SimpleNamespace(DeclareLaunchArgument=type("DeclareLaunchArgument", (_Recorded,), {}),
                                    OpaqueFunction=type("OpaqueFunction", (_Recorded,), {}),
                                    SetEnvironmentVariable=type("SetEnvironmentVariable", (_Recorded,), {}))
    stubs = {"launch": types.SimpleNamespace(LaunchDescription=type("LaunchDescription", (_Recorded,), {})),
             "launch.actions": actions,
             "launch.substitutions": types.SimpleNamespace(LaunchConfiguration=_LaunchConfiguration),
             "launch_ros": types.SimpleNamespace(),
             "launch_ros.actions": types.SimpleNamespace(Node=type("Node", (_Recorded,), {}))}
    for name, module in stubs.items():
        monkeypatch.setitem(sys.modules, name, module)
    monkeypatch.setenv("FLYCNS_ROOT", str(REPO))
    return runpy.run_path(str(LAUNCH))


def _launch(launch_file, **arguments) -> tuple[dict[str, str], list]:
    """The launch's argument values (defaults overridden by `arguments`) and the Nodes it starts."""
    return _launch_entities(launch_file["generate_launch_description"]().args[0], **arguments)


def _launch_entities(entities: list, **arguments) -> tuple[dict[str, str], list]:
    values = {e.args[0]: e.kwargs["default_value"] for e in entities if type(e).__name__ == "DeclareLaunchArgument"}
    assert set(arguments) <= set(values), f"undeclared {set(arguments) - set(values)}"
    values.update(arguments)
    opaque = [e for e in entities if type(e).__name__ == "OpaqueFunction"]
    assert len(opaque) == 1
    return values, opaque[0].kwargs["function"](values, **opaque[0].kwargs["kwargs"])


def _start_graph_config(monkeypatch, tmp_path, argv: list[str]) -> GraphConfig:
    """The GraphConfig scripts/start_graph runs for `argv`, caught before anything starts."""
    seen = []
    monkeypatch.setattr(launcher, "stop_on_signals", lambda: None)
    monkeypatch.setattr(launcher, "run", lambda cfg: seen.append(cfg) or {})
    assert launcher.main([*argv, "--out", str(tmp_path)]) == 0
    return seen[0]


def test_the_launch_file_starts_start_graphs_nodes_with_its_parameters(launch_file, tmp_path):
    _, nodes = _launch(launch_file, out=str(tmp_path), qos="throttled_40000", episodes="0-1", noise="false")
    cfg = GraphConfig(policy=launcher.default_policy(REPO), out=tmp_path, episodes="0-1", noise=False,
                      qos="throttled_40000")
    specs = node_specs(cfg)
    assert [n.kwargs["name"] for n in nodes] == [name for name, _, _ in specs]
    for node, (name, role, params) in zip(nodes, specs):
        assert (node.kwargs["package"], node.kwargs["executable"]) == EXECUTABLES[role]
        assert node.kwargs["parameters"] == [params]
    bus = nodes[0].kwargs["parameters"][0]
    assert bus["budget_fraction"] > 0 and bus["episodes"] == "0-1"  # the budget the audit checks against
    assert all(n.kwargs["parameters"][0]["qos"] == "throttled_40000" for n in nodes)


def test_the_launch_arguments_default_to_start_graphs_options(launch_file, monkeypatch, tmp_path):
    values, _ = _launch(launch_file, out=str(tmp_path))
    launched = launch_config(values, REPO)
    started = _start_graph_config(monkeypatch, tmp_path, [])
    for field in ("policy", "timing", "commands", "episodes", "steps", "seed", "noise", "record", "record_all",
                  "qos", "qos_overrides", "hard_cap_bits", "link_faults", "out"):
        assert getattr(launched, field) == getattr(started, field), field


def test_a_throttled_node_is_launched_with_its_profile_file(launch_file, tmp_path):
    _, nodes = _launch(launch_file, out=str(tmp_path), qos="throttled_40000")
    env = {n.kwargs["name"]: n.kwargs["additional_env"] for n in nodes}
    assert env["sim"] == {} and env["bus"] == {}  # they write no packet topic: synchronous publishing
    profile = pathlib.Path(env["limb_2"]["FASTRTPS_DEFAULT_PROFILES_FILE"])
    assert profile.parent == tmp_path and "/limb_2/ascending" in profile.read_text()


@pytest.mark.parametrize("argument, match", [
    ({"timing": "realtim"}, "realtim"), ({"qos_overrides": "/bus/slot=best_effort"}, "keeps its own QoS"),
    ({"noise": "maybe"}, "not true or false"), ({"steps": "0"}, "must be at least 1"),
    ({"episodes": "7-0"}, "runs backwards")])
def test_a_bad_launch_argument_is_refused_before_any_node_starts(launch_file, tmp_path, argument, match):
    with pytest.raises(ValueError, match=match):
        _launch(launch_file, out=str(tmp_path), **argument)


def test_a_bag_folder_the_recorder_would_refuse_is_refused_before_any_node_starts(launch_file, tmp_path):
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "bag_0.mcap").write_bytes(b"an earlier run")
    with pytest.raises(ValueError, match="not empty"):
        _launch(launch_file, out=str(tmp_path / "out"), record=str(bag))


def _wiring_parameters(scoped: bool) -> set[str]:
    """The parameters node_common.Wiring declares on its node; `scoped`: given its recorder scope
    by the node (the recorder), so it declares no `recorder` parameter."""
    rclpy = pytest.importorskip("rclpy", reason="run inside the workspace env (scripts/test)")
    from flycns_bridge.node_common import Wiring

    rclpy.init()
    node = rclpy.create_node("flycns_test_wiring")
    try:
        before = set(node.list_parameters([], 0).names)
        Wiring(node, "sim", "modular", recorder="bus" if scoped else None)
        return set(node.list_parameters([], 0).names) - before
    finally:
        node.destroy_node()
        rclpy.shutdown()


def _declared(module: pathlib.Path, wiring: dict[bool, set[str]]) -> set[str]:
    """What a node module declares itself, and what its Wiring declares for it."""
    text = module.read_text()
    own = set(re.findall(r'param\(self, "(\w+)"', text))
    if "Wiring(self" not in text:
        return own
    return own | wiring[bool(re.search(r"Wiring\(self, [^\n]*recorder=", text))]


def test_every_launched_parameter_is_declared_by_its_node(launch_file, tmp_path):
    _, nodes = _launch(launch_file, out=str(tmp_path), record=str(tmp_path / "bag"))
    wiring = {scoped: _wiring_parameters(scoped) for scoped in (False, True)}
    assert wiring[False] - wiring[True] == {"recorder"}
    entry_points = {}
    for setup in SRC.glob("*/setup.py"):
        for exe, module in re.findall(r'"(\w+) = ([\w.]+):main"', setup.read_text()):
            entry_points[(setup.parent.name, exe)] = SRC / setup.parent.name / (module.replace(".", "/") + ".py")
    assert "recorder" in {n.kwargs["name"] for n in nodes}
    for node in nodes:
        module = entry_points[(node.kwargs["package"], node.kwargs["executable"])]
        undeclared = set(node.kwargs["parameters"][0]) - _declared(module, wiring)
        assert not undeclared, f"{node.kwargs['name']}: undeclared {undeclared}"


def test_the_launch_leaves_its_drawn_key_owner_only_in_out_for_the_audit(launch_file, monkeypatch, tmp_path):
    monkeypatch.delenv(auth.KEY_ENV, raising=False)
    monkeypatch.delenv(auth.KEY_FILE_ENV, raising=False)
    entities = launch_file["generate_launch_description"]().args[0]
    handed = [e.args for e in entities if type(e).__name__ == "SetEnvironmentVariable"]
    assert len(handed) == 1 and handed[0][0] == auth.KEY_ENV  # the nodes' key, through their environment
    _launch_entities(entities, out=str(tmp_path))
    left = tmp_path / auth.RUN_KEY_FILE
    assert auth.finished_run_key(tmp_path).hex() == handed[0][1]
    assert left.stat().st_mode & 0o077 == 0


def test_a_key_given_to_the_launch_is_the_runs_and_is_copied_nowhere(launch_file, monkeypatch, tmp_path):
    key_file = tmp_path / "given.key"
    key_file.write_text("ab" * 32)
    monkeypatch.delenv(auth.KEY_ENV, raising=False)
    monkeypatch.setenv(auth.KEY_FILE_ENV, str(key_file))
    entities = launch_file["generate_launch_description"]().args[0]
    assert not [e for e in entities if type(e).__name__ == "SetEnvironmentVariable"]
    _launch_entities(entities, out=str(tmp_path / "out"))
    assert (tmp_path / "out").is_dir() and auth.finished_run_key(tmp_path / "out") is None
