"""`make demo`'s ROS domain (issue 48, item 9): the user's ROS_DOMAIN_ID when exported,
otherwise one that no running graph on this machine uses; the demo prints which."""

from __future__ import annotations

import re
import subprocess
import sys

from rosproc import Output, next_domain, wait_until

from cmaml_ros.ros.procs import DEMO_DOMAINS, domains_in_use, pick_domain, ros_env_vars, stop

DOMAIN_LINE = re.compile(r"ROS_DOMAIN_ID=(\d+) \(")
SHORT = ["--updates", "1", "--steps-per-update", "100"]


def _free_domain() -> int:
    """One of this test's own domains (tests/rosproc.py) that nothing here uses now."""
    for _ in range(50):
        d = next_domain()
        if d not in domains_in_use():
            return d
    raise AssertionError("no free test domain")


def _demo(tmp_path, env: dict):
    """The demo at its shortest (1 update of 100 steps: ~11 s idle), its output read as it
    comes; returns (process, output)."""
    p = subprocess.Popen(
        [sys.executable, "-m", "cmaml_ros.cli", "demo", "--out", str(tmp_path / "demo"), *SHORT],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    return p, Output(p)


def _run_demo(tmp_path, env: dict) -> tuple[int, set[int], str]:
    """(the domain it printed, the domains its participants were seen in, its output)."""
    p, out = _demo(tmp_path, env)
    seen: set[int] = set()
    try:
        assert out.wait_for("ROS_DOMAIN_ID=", 120), out.text()[-3000:]
        m = DOMAIN_LINE.search(out.text())
        assert m, out.text()[-3000:]
        domain = int(m.group(1))
        # a participant of the demo's stack appears in the domain it printed
        assert wait_until(lambda: domain in domains_in_use() or p.poll() is not None, 120)
        seen = {domain} & domains_in_use()
        assert p.wait(timeout=300) == 0, out.text()[-3000:]
    finally:
        stop(p)
        out.thread.join(5.0)
    return domain, seen, out.text()


def test_the_demo_runs_in_the_users_ros_domain_id(tmp_path):
    mine = _free_domain()
    env = ros_env_vars(mine)  # ROS_DOMAIN_ID exported, as a user would
    domain, seen, text = _run_demo(tmp_path, env)
    assert domain == mine and seen == {mine}, text[-3000:]
    assert f"ROS_DOMAIN_ID={mine} (your ROS_DOMAIN_ID)" in text
    assert "exit codes: sim_node 0, safety_monitor 0, recorder 0, learner_node 0" in text


def test_without_ros_domain_id_the_demo_picks_a_free_domain_and_says_so(tmp_path):
    env = ros_env_vars(0)
    env.pop("ROS_DOMAIN_ID")
    domain, seen, text = _run_demo(tmp_path, env)
    assert domain in DEMO_DOMAINS and domain != 42 and seen == {domain}, text[-3000:]
    assert "ROS_DOMAIN_ID not set: a domain no running ROS graph here uses" in text


def test_a_domain_a_running_graph_uses_is_never_picked(ros):
    """A real node in domain d: d is seen in use whatever the discovery range, the pick
    passes over it to the next free one, and d is free again once the node has exited."""
    d, procs = ros
    free = _free_domain()
    assert d not in domains_in_use()
    p = procs.start("cmaml_ros.safety_monitor")
    procs.wait_ready(p)
    assert d in domains_in_use()
    assert pick_domain({}, candidates=[d, free], start=0) == (
        free,
        "ROS_DOMAIN_ID not set: a domain no running ROS graph here uses",
    )
    assert pick_domain({"ROS_DOMAIN_ID": str(d)})[0] == d  # the user's, even if in use
    assert procs.stop(p) == 0
    assert wait_until(lambda: d not in domains_in_use(), 10)
    assert pick_domain({}, candidates=[d, free], start=0)[0] == d


def test_a_bad_ros_domain_id_is_a_one_line_error(tmp_path):
    env = ros_env_vars(0)
    env["ROS_DOMAIN_ID"] = "300"
    p, out = _demo(tmp_path, env)
    try:
        assert p.wait(timeout=120) == 2
    finally:
        stop(p)
        out.thread.join(5.0)
    assert "ROS_DOMAIN_ID='300': expected a whole number in 0..232" in out.text()
    assert "Traceback" not in out.text()


def test_the_demo_takes_another_initialisation_or_says_why_not(tmp_path):
    """`demo --init RUN` starts from another run (the pretrained start is one flag away);
    an init with no checkpoint, or two initialisations at once, are refused before any
    node starts, naming the flag."""
    import pytest

    from cmaml_ros import demo

    with pytest.raises(ValueError, match=r"no init\.json there"):
        demo.run(tmp_path / "out", init=str(tmp_path))
    with pytest.raises(ValueError, match="--init and --smoke-meta"):
        demo.run(
            tmp_path / "out", init="results/noeta-validation/pretrain-s0/meta", smoke_meta=True
        )
    assert not (tmp_path / "out").exists()
