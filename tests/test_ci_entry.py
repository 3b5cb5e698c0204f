"""CI's entry point parses: every make target `.ci/run` calls exists in the Makefile and `make -n`
expands it (a broken Makefile failed CI after 1 s once, with every test green in the checkout)."""

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def ci_targets() -> list[str]:
    text = (ROOT / ".ci" / "run").read_text()
    return re.findall(r"^\s*make\s+([\w-]+)\s*$", text, flags=re.M)


def test_ci_calls_the_readme_test_command():
    targets = ci_targets()
    assert "test" in targets, targets
    assert "make test" in (ROOT / "README.md").read_text()


@pytest.mark.skipif(shutil.which("make") is None, reason="no make on this machine")
def test_every_ci_target_expands():
    targets = ci_targets()
    assert targets
    done = subprocess.run(
        ["make", "-n", *targets], cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr
    for target in targets:
        rule = re.search(rf"^{re.escape(target)}:", (ROOT / "Makefile").read_text(), flags=re.M)
        assert rule, f"no rule for {target}"
