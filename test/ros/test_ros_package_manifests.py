"""Every package.xml names what its Python code imports: ROS packages, workspace packages and
third-party modules by their rosdep keys, or, for a module rosdep has no usable key for, a comment
saying where it comes from.

Imports are read from every Python file of the package (its module folder and launch files),
function-level ones included; the bridge also imports the message packages of the topic table
at run time (node_common.message_class), so those count as its imports too.
"""
import ast
import os
import pathlib
import sys
import xml.etree.ElementTree as ET

import pytest

from flycns_bridge import topics

SRC = pathlib.Path(__file__).resolve().parents[2] / "src"
PYTHON_PACKAGES = sorted(p.parent.name for p in SRC.glob("*/setup.py"))
WORKSPACE = {p.name for p in SRC.iterdir() if (p / "package.xml").exists()}
# ROS packages that the PyPI wheels do not ship, so the ament index here does not list them.
ROS_NOT_IN_WHEELS = {"launch", "launch_ros"}
# Third-party modules -> their rosdep keys (ros/rosdistro rosdep/python.yaml).
ROSDEP_KEYS = {
    "numpy": "python3-numpy", "matplotlib": "python3-matplotlib", "tqdm": "python3-tqdm", "yaml": "python3-yaml",
    "PIL": "python3-pil", "imageio": "python3-imageio", "mujoco": "python3-mujoco-pip",
    "onnxruntime": "python3-onnxruntime-pip",
}
# Modules rosdep cannot install on Jazzy's platform: the package.xml names them in a comment.
COMMENTED = {"torch", "mcap"}


def _ament_packages() -> set[str]:
    names = set()
    for prefix in filter(None, os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)):
        index = pathlib.Path(prefix) / "share" / "ament_index" / "resource_index" / "packages"
        if index.is_dir():
            names |= {p.name for p in index.iterdir()}
    return names


ROS_PACKAGES = _ament_packages() | ROS_NOT_IN_WHEELS


def _imports(pkg: str) -> set[str]:
    names = set()
    for path in [*(SRC / pkg / pkg).rglob("*.py"), *(SRC / pkg / "launch").glob("*.py")]:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names |= {alias.name.split(".")[0] for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
    if pkg == "flycns_bridge":
        names |= {t.type.split("/")[0] for t in topics.TOPICS}
    return names - {pkg, "__future__"} - set(sys.stdlib_module_names)


def _manifest(pkg: str) -> tuple[set[str], str]:
    """The package's run-time dependencies, and the text of its comments."""
    text = (SRC / pkg / "package.xml").read_text()
    root = ET.fromstring(text)
    declared = {e.text for e in root if e.tag in ("depend", "exec_depend")}
    comments = " ".join(part.split("-->")[0] for part in text.split("<!--")[1:])
    return declared, comments


def test_the_ament_index_is_there_to_tell_ros_packages_apart():
    assert {"rclpy", "visualization_msgs", "flycns_msgs"} <= ROS_PACKAGES, "source .flycns_env (scripts/test)"


@pytest.mark.parametrize("pkg", PYTHON_PACKAGES)
def test_package_xml_declares_every_imported_package(pkg):
    declared, comments = _manifest(pkg)
    missing, unknown = [], []
    for name in sorted(_imports(pkg)):
        if name in ROS_PACKAGES or name in WORKSPACE:
            missing += [name] if name not in declared else []
        elif name in ROSDEP_KEYS:
            missing += [ROSDEP_KEYS[name]] if ROSDEP_KEYS[name] not in declared else []
        elif name in COMMENTED:
            missing += [f"a comment naming {name}"] if name not in comments else []
        else:
            unknown.append(name)
    assert not unknown, f"{pkg} imports {unknown}: add each to ROSDEP_KEYS (or COMMENTED) and to package.xml"
    assert not missing, f"{pkg}/package.xml lacks {missing}"
