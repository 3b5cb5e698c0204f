"""The package's import graph (scripts/import_graph.py): no loop among its files, counting the
imports inside functions, and no ROS import in the ROS-free core."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location("import_graph", ROOT / "scripts/import_graph.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_no_file_of_the_package_imports_itself_round_a_loop(tmp_path):
    g = _script()
    r = g.report(ROOT)
    assert r["loops_all"] == [] and r["loops_module_level"] == []
    assert r["core_imports_ros"] == []
    # and it finds a loop where there is one: two files importing each other
    pkg = tmp_path / "cmaml_ros" / "meta"
    pkg.mkdir(parents=True)
    (tmp_path / "cmaml_ros" / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from cmaml_ros.meta import b\n")
    (pkg / "b.py").write_text("def f():\n    from cmaml_ros.meta.a import x\n    import rclpy\n")
    r = g.report(tmp_path)
    assert r["loops_all"] == [["cmaml_ros.meta.a", "cmaml_ros.meta.b"]]
    assert r["loops_module_level"] == []
    assert r["core_imports_ros"] == ["cmaml_ros.meta.b imports rclpy"]
