"""A ROS user's workspace: `colcon build` (colcon from PyPI) puts the package where ROS tools
look, and the nodes it installs run from the workspace."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).parents[1]
# What a clone of the package holds that colcon needs (results and docs are not installed).
PACKAGE = ["pyproject.toml", "setup.py", "setup.cfg", "package.xml", "README.md"]
TREES = ["resource", "cmaml_ros", "config", "launch"]
NODES = [
    "sim_node",
    "learner_node",
    "safety_monitor",
    "safety_filter",
    "deploy_node",
    "viz_node",
    "cmaml_recorder",
]


def test_colcon_build_installs_the_package_into_a_workspace(ros, tmp_path):
    _, procs = ros
    src = tmp_path / "ws" / "src" / "cmaml_ros"
    src.mkdir(parents=True)
    for name in PACKAGE:
        shutil.copy2(ROOT / name, src / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    for tree in TREES:
        shutil.copytree(ROOT / tree, src / tree, ignore=ignore)
    colcon = Path(sys.executable).parent / "colcon"
    r = subprocess.run(
        [str(colcon), "build", "--base-paths", "src"],
        cwd=tmp_path / "ws", capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert r.returncode == 0 and "1 package finished" in r.stdout, r.stdout[-3000:] + r.stderr
    prefix = tmp_path / "ws" / "install" / "cmaml_ros"
    # `ros2 run cmaml_ros <node>` looks in lib/<package>; `ros2 pkg list` reads the ament index.
    for node in NODES:
        assert (prefix / "lib" / "cmaml_ros" / node).stat().st_mode & 0o111, node
    assert (prefix / "share/ament_index/resource_index/packages/cmaml_ros").is_file()
    assert (prefix / "share/cmaml_ros/package.xml").read_text() == (
        ROOT / "package.xml"
    ).read_text()
    assert (prefix / "share/cmaml_ros/launch/demo.launch.yaml").is_file()
    assert (prefix / "share/cmaml_ros/launch/record.launch.yaml").is_file()
    assert (prefix / "share/cmaml_ros/config/sim_node.yaml").is_file()
    site = prefix / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}"
    assert (
        site / "site-packages/cmaml_ros/models/cmaml-trpo-lag-protocol/init.safetensors"
    ).is_file()
    # Sourced as a ROS user does, the workspace's copy is the one imported, and its node runs:
    # a bad value is the node's own one-line refusal (exit 2).
    script = (
        f"source {tmp_path / 'ws' / 'install' / 'setup.bash'} && "
        f"{sys.executable} -c 'import cmaml_ros; print(cmaml_ros.__file__)' && "
        f"{prefix / 'lib' / 'cmaml_ros' / 'safety_monitor'} --ros-args -p estop_policy:=sometimes"
    )
    r = subprocess.run(
        ["bash", "-c", script], env=procs.env, capture_output=True, text=True, timeout=120,
        cwd=tmp_path,
    )  # fmt: skip
    assert r.stdout.startswith(str(site)), r.stdout + r.stderr[-1500:]
    assert r.returncode == 2 and "estop_policy must be one of" in r.stderr, r.stderr[-1500:]
    assert "Traceback" not in r.stderr


def test_the_package_xml_and_pyproject_name_one_licence():
    """colcon and `ros2 pkg xml` read package.xml's licence, pip and PyPI pyproject's: the
    same SPDX identifier in both (package.xml said MIT while pyproject said Apache-2.0)."""
    import tomllib
    import xml.etree.ElementTree as ET

    licences = [e.text.strip() for e in ET.parse(ROOT / "package.xml").getroot().iter("license")]
    with (ROOT / "pyproject.toml").open("rb") as f:
        declared = tomllib.load(f)["project"]["license"]
    assert licences == [declared] == ["Apache-2.0"], (licences, declared)
