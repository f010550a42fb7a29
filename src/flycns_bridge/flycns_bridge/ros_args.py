"""The parameters a process's ROS command line gives its nodes, read before rclpy starts.

rclpy hands a node its parameter overrides only once the node exists, and creating the first
node creates the process's DDS participant. Two things must be known before that: the Fast DDS
profile file a throttled QoS needs (flycns_bridge.qos) and the node's own name (a limb is named
after its index). This reads the rules rcl applies to every node of the process: `-p`/`--param
name:=value` and the `/**` section of each `--params-file`, in command-line order as rcl
merges them. Rules for one node name (`node:name:=value`, a file's section for one node) are
left out, since the node's name is not known yet; the node then sees its real parameters when
it declares them, and checks what was read here against them.
"""
from __future__ import annotations

from typing import Any, Iterator

import yaml

_WILDCARDS = ("/**", "**")
_PARAM_FLAGS = ("-p", "--param")


def cli_parameters(argv: list[str]) -> dict[str, Any]:
    """name -> value of the parameters `argv` sets for every node of the process."""
    out: dict[str, Any] = {}
    for flag, value in _ros_flags(argv):
        if flag in _PARAM_FLAGS:
            out.update(_param_rule(value))
        else:
            out.update(_wildcard_section(value))
    return out


def _ros_flags(argv: list[str]) -> Iterator[tuple[str, str]]:
    """(flag, value) of each parameter flag inside the --ros-args ... [--] sections of `argv`."""
    inside, tokens = False, iter(argv)
    for token in tokens:
        if token == "--ros-args":
            inside = True
        elif token == "--":
            inside = False
        elif inside and token in (*_PARAM_FLAGS, "--params-file"):
            value = next(tokens, None)
            if value is not None:
                yield token, value


def _param_rule(rule: str) -> dict[str, Any]:
    name, sep, text = rule.partition(":=")
    if not sep or ":" in name:  # malformed (rcl refuses it) or for one node only
        return {}
    try:
        return {name: yaml.safe_load(text) if text else ""}
    except yaml.YAMLError:
        return {}  # rcl refuses it too, with its own message


def _wildcard_section(path: str) -> dict[str, Any]:
    try:
        with open(path, encoding="utf-8") as f:
            document = yaml.safe_load(f) or {}
    except (OSError, yaml.YAMLError):
        return {}  # rcl refuses an unreadable file at init, naming it
    out: dict[str, Any] = {}
    for key in _WILDCARDS:
        section = document.get(key) if isinstance(document, dict) else None
        if isinstance(section, dict) and isinstance(section.get("ros__parameters"), dict):
            out.update(section["ros__parameters"])
    return out
