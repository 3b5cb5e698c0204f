"""Every third-party module the package imports is declared in pyproject.toml: a plain
`pip install .` (colcon's, or a user's without extras) must give a package that imports."""

import ast
import re
import sys
import tomllib
from importlib.metadata import PackageNotFoundError, packages_distributions, requires
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
# Built into the venv by scripts/build_interfaces.py (no wheel on PyPI has them).
PROJECT_BUILT = {"cmaml_ros_interfaces", "tf2_msgs"}


def _name(req: str) -> str:
    return re.split(r"[\s\[<>=!~;]", req.strip(), maxsplit=1)[0].lower().replace("_", "-")


def _imports() -> dict[str, bool]:
    """Top-level module -> whether some file imports it at module level (not only lazily,
    inside a function: a feature's own import)."""
    out: dict[str, bool] = {}
    for path in sorted((ROOT / "cmaml_ros").rglob("*.py")):
        tree = ast.parse(path.read_text())
        lazy = {
            id(n)
            for fn in ast.walk(tree)
            if isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef)
            for n in ast.walk(fn)
        }
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for n in names:
                root = n.split(".")[0]
                if root in sys.stdlib_module_names or root in ("cmaml_ros", "__future__"):
                    continue
                out[root] = out.get(root, False) or id(node) not in lazy
    return out


def _closure(names: set[str]) -> set[str]:
    """The distributions `names` require, transitively (as installed here)."""
    seen, todo = set(), list(names)
    while todo:
        n = todo.pop()
        if n in seen:
            continue
        seen.add(n)
        try:
            reqs = requires(n) or []
        except PackageNotFoundError:
            continue
        todo += [_name(r) for r in reqs if "extra ==" not in r]
    return seen


def test_every_third_party_import_is_declared():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    core = {_name(r) for r in project["dependencies"]}
    extras = {_name(r) for reqs in project["optional-dependencies"].values() for r in reqs}
    # The ROS wheels are a distribution: a message package comes with the ros-jazzy-* wheel
    # that declares it (common-interfaces is such a metapackage), not one by one.
    ros = _closure({n for n in core if n.startswith("ros-jazzy-")})
    dists = packages_distributions()
    bad = []
    for module, at_top in sorted(_imports().items()):
        if module in PROJECT_BUILT:
            continue
        found = {_name(d) for d in dists.get(module, [])}
        assert found, f"{module} is imported but installed by no distribution here"
        if found & core or found & ros:
            continue
        if not at_top and found & extras:
            continue  # a lazily imported feature's module, in its extra (e.g. ray)
        bad.append(f"{module} (from {sorted(found)})")
    assert bad == [], f"imported but not declared in pyproject.toml's dependencies: {bad}"


def test_every_declared_dependency_is_pinned():
    """`make` installs with -c constraints.txt: each direct dependency has its exact pin."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    pins = {
        _name(line)
        for line in (ROOT / "constraints.txt").read_text().splitlines()
        if "==" in line and not line.lstrip().startswith("#")
    }
    declared = {_name(r) for r in project["dependencies"]}
    declared |= {_name(r) for reqs in project["optional-dependencies"].values() for r in reqs}
    assert sorted(declared - pins) == []


@pytest.mark.install
def test_a_fresh_venv_without_extras_runs_the_cli_and_loads_the_shipped_model(tmp_path):
    """`pip install .` with no extras, as colcon or a user does (minutes: it installs every
    dependency; `make test-install`, which CI runs after the suite): the CLI starts and the
    shipped model loads, its signature checked (signing.py's cryptography)."""
    import shutil
    import subprocess

    # a copy of the source, so that the build leaves nothing in the checkout (build/, egg-info)
    src = tmp_path / "src"
    shutil.copytree(
        ROOT,
        src,
        ignore=shutil.ignore_patterns(
            ".git", ".venv", "runs", "results", "history", "build", "*.egg-info", "__pycache__"
        ),
    )
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=300)
    py = venv / "bin" / "python"
    r = subprocess.run(
        [str(py), "-m", "pip", "install", "-q", "-c", str(ROOT / "constraints.txt"), str(src)],
        capture_output=True,
        text=True,
        timeout=1800,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    r = subprocess.run([str(py), "-c", "import ray"], capture_output=True, timeout=60)
    assert r.returncode != 0  # no extras: what runs below runs without Ray's dependencies
    r = subprocess.run(
        [str(venv / "bin" / "cmaml-ros"), "--version"], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0 and r.stdout.strip(), r.stderr
    model = ROOT / "cmaml_ros" / "models" / "cmaml-trpo-lag-protocol"
    code = (
        "from cmaml_ros.meta.finetune import load_init; "
        "from cmaml_ros.models import RELEASE_KEYS; from cmaml_ros.signing import load_trusted; "
        f"name, state = load_init({str(model)!r}, trusted=load_trusted(RELEASE_KEYS)); "
        "print(name, state['obs_dim'])"
    )
    r = subprocess.run(
        [str(py), "-c", code], capture_output=True, text=True, timeout=300, cwd=tmp_path
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.split()[1].isdigit(), r.stdout
