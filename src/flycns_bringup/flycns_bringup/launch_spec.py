"""What `ros2 launch flycns_bringup flycns_graph.launch.py` starts: scripts/start_graph's nodes with
their parameters (launcher.node_specs, the one definition), under launch arguments that take
start_graph's defaults. Kept apart from the launch file, which needs `launch` to import.
"""
from __future__ import annotations

import pathlib

from flycns_bridge.topics import COMMAND_SOURCES, TIMINGS

from .launcher import EXECUTABLES, GraphConfig, check_config, default_policy, node_specs, throttle_env

# The arguments of `ros2 launch flycns_bringup flycns_graph.launch.py`: start_graph's options under
# the names of the old launch file, with start_graph's defaults (test_ros_launch_file holds them
# to launcher.main's), as name -> (default, description).
LAUNCH_ARGUMENTS: dict[str, tuple[str, str]] = {
    "policy_dir": ("", "exported policy folder (empty: the one policies/DEFAULT names)"),
    "timing": ("lockstep", " | ".join(TIMINGS)),
    "command_source": ("official", " | ".join(COMMAND_SOURCES)),
    "episodes": ("0-7", "episode (reset) ids: 0-7 is the paper's 8 resets"),
    "steps": ("1000", "control steps per episode"),
    "seed": ("0", "environment seed"),
    "noise": ("true", "observation noise as in training"),
    "qos": ("reliable", "reliable | best_effort | throttled_<bytes per second>"),
    "qos_overrides": ("", "/topic=profile,... per-topic profiles"),
    "hard_cap_bits": ("0.0", "hard budget cap, bits/step (0 = off)"),
    "link_faults": ("", "realtime: loss/delay per packet topic, e.g. '*=loss:0.1;delay_ms:5'"),
    "record": ("", "record a bag into this new folder (empty: no recorder)"),
    "record_all": ("false", "record every topic, not only the bus"),
    "out": ("", "folder for the sim's and the bus's files (empty: runs/graph)"),
}
_LAUNCH_CHOICES = {"timing": TIMINGS, "command_source": COMMAND_SOURCES}


def launch_config(values: dict[str, str], root: pathlib.Path) -> GraphConfig:
    """The GraphConfig of a launch's arguments (strings, as `ros2 launch` hands them over)."""
    for name, choices in _LAUNCH_CHOICES.items():
        if values[name] not in choices:
            raise ValueError(f"launch argument {name}:={values[name]!r} is not one of {choices}")

    def flag(name: str) -> bool:
        if values[name].lower() not in ("true", "false"):
            raise ValueError(f"launch argument {name}:={values[name]!r} is not true or false")
        return values[name].lower() == "true"

    def folder(name: str) -> pathlib.Path | None:
        return pathlib.Path(values[name]).expanduser() if values[name] else None

    try:
        policy = folder("policy_dir") or default_policy(root)
    except FileNotFoundError as exc:
        raise FileNotFoundError(f"{exc} (ros2 launch: policy_dir:=FOLDER)") from None
    return GraphConfig(policy=policy, out=folder("out") or root / "runs" / "graph", timing=values["timing"],
                       commands=values["command_source"], episodes=values["episodes"], steps=int(values["steps"]),
                       seed=int(values["seed"]), noise=flag("noise"), record=folder("record"),
                       record_all=flag("record_all"), qos=values["qos"], qos_overrides=values["qos_overrides"],
                       hard_cap_bits=float(values["hard_cap_bits"]), link_faults=values["link_faults"])


def launch_nodes(cfg: GraphConfig) -> list[tuple[str, str, str, dict[str, object], dict[str, str]]]:
    """(package, executable, node name, parameters, environment additions) of every node the launch
    file starts: node_specs's nodes and parameters, and each node's throttle profile file."""
    check_config(cfg)  # what start_graph refuses before anything starts
    cfg.out.mkdir(parents=True, exist_ok=True)
    return [(*EXECUTABLES[role], name, params, throttle_env(cfg, name, params))
            for name, role, params in node_specs(cfg)]
