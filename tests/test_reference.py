"""The reference and the params files are generated from the code, and say what it does."""

from dataclasses import dataclass, fields

import pytest

from cmaml_ros import reference
from cmaml_ros.ros.params import declare, param, params_yaml, specs


def test_the_committed_reference_and_params_files_are_what_the_code_generates():
    from cmaml_ros.cli import build_parser

    assert reference.stale(build_parser()) == [], "run `cmaml-ros reference --write`"


def test_every_command_and_every_nodes_parameter_is_in_the_reference():
    from cmaml_ros.cli import build_parser

    text = reference.render(build_parser())
    for path, _parser, _help in reference._commands(build_parser(), "cmaml-ros"):
        assert f"### `{path}`" in text
    for doc in reference.NODES:
        cls = reference.params_class(doc)
        for f in fields(cls):
            assert f"| `{f.name}` |" in text, (doc.name, f.name)


def test_a_new_field_reaches_the_node_its_params_file_and_the_reference():
    """One edit: a field added to a parameter dataclass is declared on a real rclpy node with
    its range, read-only flag and description, and appears in the generated params file."""
    import rclpy
    from rosproc import next_domain, use_domain

    from cmaml_ros.ros.session import NodeConfigError
    from cmaml_ros.viz_node import VizParams

    @dataclass
    class Extended(VizParams):
        zoom: float = param(2.0, "a new setting", lo=0.5, hi=4.0, read_only=True)
        style: str = param("dark", "another", choices=("dark", "light"))

    assert "zoom: 2.0" in params_yaml(Extended, "/**/viz", "python -m x", "x.yaml")
    assert [s.name for s in specs(Extended)][-2:] == ["zoom", "style"]
    use_domain(next_domain())  # own domain, discovery on localhost only
    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=["x", "--ros-args", "-p", "zoom:=3.0"])
    try:
        node = rclpy.create_node("ref_probe", context=ctx)
        got = declare(node, Extended)
        assert got.zoom == 3.0 and got.style == "dark" and got.port == 8765
        (d,) = node.describe_parameters(["zoom"])
        assert d.read_only and d.description == "a new setting"
        assert (d.floating_point_range[0].from_value, d.floating_point_range[0].to_value) == (
            0.5,
            4.0,
        )
        node.destroy_node()
        for args, why in (
            (["-p", "zoom:=9.0"], "zoom must be in 0.5 .. 4"),
            (["-p", "style:=red"], "style must be one of dark, light"),
        ):
            bad = rclpy.Context()
            rclpy.init(context=bad, args=["x", "--ros-args", *args])
            try:
                with pytest.raises(NodeConfigError, match=why):
                    declare(rclpy.create_node("ref_probe2", context=bad), Extended)
            finally:
                rclpy.shutdown(context=bad)
    finally:
        rclpy.shutdown(context=ctx)


def test_the_readme_is_a_short_manual_whose_links_resolve_in_a_clone():
    """README at most 120 lines; the README and docs link only to what a clone has, and name
    no issue numbers (the issues are not in the repository)."""
    import re
    from pathlib import Path

    root = Path(__file__).parents[1]
    readme = (root / "README.md").read_text()
    assert len(readme.splitlines()) <= 120
    pages = [root / "README.md", *sorted((root / "docs").glob("*.md"))]
    for page in pages:
        text = page.read_text()
        assert "../shared" not in text, page
        assert not re.search(r"\bissues? ?#?\d+", text, re.IGNORECASE), page
        for target in re.findall(r"\]\(([^)#\s]+)\)", text):
            if "://" not in target:
                assert (page.parent / target).exists(), (page.name, target)


def test_the_findings_pages_tables_are_what_the_committed_results_give():
    """docs/findings.md's tables, made by scripts/findings.py from the committed CSVs: the
    page says what its results say (the script's --check: every table equal)."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).parents[1]
    r = subprocess.run(
        [sys.executable, str(root / "scripts" / "findings.py"), "--check"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stdout + r.stderr


def test_every_profile_key_has_its_help_and_is_in_the_reference():
    from cmaml_ros.cli import build_parser
    from cmaml_ros.meta.profiles import Profile

    page = reference.render(build_parser())
    section = page.split("## Profile keys", 1)[1].split("## Commands", 1)[0]
    for f in fields(Profile):
        assert f.metadata.get("help"), f"Profile.{f.name} has no help"
        assert f"| `{f.name}` |" in section, f.name


def test_every_study_key_is_in_the_reference_with_its_meaning():
    from cmaml_ros.cli import build_parser
    from cmaml_ros.studies.study import INIT_KEYS, TOP_KEYS

    page = reference.render(build_parser())
    section = page.split("## Study file keys", 1)[1].split("## Commands", 1)[0]
    for k, meaning in (*TOP_KEYS.items(), *INIT_KEYS.items()):
        assert meaning and f"| `{k}` |" in section, k
