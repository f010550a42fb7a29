"""Every package.xml names what its Python code really imports (ROS and workspace packages)."""
import ast
import pathlib
import xml.etree.ElementTree as ET

import pytest

SRC = pathlib.Path(__file__).resolve().parents[2] / "src"
ROS_PACKAGES = {"rclpy", "rcl_interfaces", "std_msgs", "geometry_msgs", "nav_msgs", "sensor_msgs",
                "rosgraph_msgs", "builtin_interfaces"}
SYSTEM_KEYS = {"numpy": "python3-numpy", "matplotlib": "python3-matplotlib"}
PYTHON_PACKAGES = sorted(p.parent.name for p in SRC.glob("*/setup.py"))


def _imports(pkg: str) -> set[str]:
    names = set()
    for path in (SRC / pkg / pkg).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names |= {alias.name.split(".")[0] for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("pkg", PYTHON_PACKAGES)
def test_package_xml_declares_every_imported_package(pkg):
    manifest = ET.parse(SRC / pkg / "package.xml").getroot()
    declared = {e.text for e in manifest if e.tag in ("depend", "exec_depend")}
    workspace = {p.name for p in SRC.iterdir() if (p / "package.xml").exists()}
    needed = set()
    for name in _imports(pkg) - {pkg}:
        if name in ROS_PACKAGES or name in workspace:
            needed.add(name)
        elif name in SYSTEM_KEYS:
            needed.add(SYSTEM_KEYS[name])
    assert needed <= declared, f"{pkg}/package.xml lacks {sorted(needed - declared)}"
