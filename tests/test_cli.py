"""The `cmaml-ros` command line: in process (`clirun.cli`) and, where the process matters
(exit status, no traceback on stderr), as a user runs it (`clirun.cli_process`)."""

import json

import pytest
from clirun import cli, cli_process

from cmaml_ros.env import task_suite


@pytest.mark.parametrize("suite", ["env1", "env2"])
def test_tasks_json(suite):
    r = cli("tasks", "--suite", suite, "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert set(out) == {
        "suite",
        "count",
        "seeds",
        "train",
        "heldout",
        "validation",
        "meta_train",
        "test",
        "test2",
        "safety_test",
        "test3",
        "safety_test2",
    }
    ts = task_suite(suite)
    assert out["suite"] == suite and out["count"] == ts.count == len(out["seeds"])
    assert sorted(out["train"] + out["heldout"]) == out["seeds"]
    assert sorted(out["meta_train"] + out["validation"]) == sorted(out["train"])
    assert out["test"] and out["test2"] and not set(out["test"]) & set(out["test2"])
    assert out["safety_test"] and not set(out["safety_test"]) & set(out["test"] + out["test2"])
    fresh = out["test"] + out["test2"] + out["safety_test"] + out["test3"] + out["safety_test2"]
    assert out["test3"] and out["safety_test2"] and len(set(fresh)) == len(fresh)


def test_render_one_task_and_the_whole_suite(tmp_path):
    one, grid = tmp_path / "task.png", tmp_path / "sub" / "all.png"
    r = cli(
        "render", "--suite", "env2", "--task", str(task_suite("env2").seeds[0]), "--out", str(one)
    )
    assert r.returncode == 0, r.stderr
    r = cli("render", "--suite", "env2", "--all", "--out", str(grid))
    assert r.returncode == 0, r.stderr
    for p in (one, grid):
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert grid.stat().st_size > one.stat().st_size


def test_render_a_seed_outside_the_arc_says_so(tmp_path):
    r = cli("render", "--suite", "env2", "--task", "0", "--out", str(tmp_path / "t.png"))
    assert r.returncode == 0
    assert "not a task of env2" in r.stderr


def test_unknown_suite_is_a_clean_usage_error():
    r = cli_process("tasks", "--suite", "env9")
    assert r.returncode == 2
    assert "invalid choice: 'env9'" in r.stderr and "Traceback" not in r.stderr


def test_negative_task_is_a_clean_error(tmp_path):
    r = cli("render", "--suite", "env1", "--task", "-3", "--out", str(tmp_path / "t.png"))
    assert r.returncode == 2
    assert "error:" in r.stderr and "Traceback" not in r.stderr


def test_demo_refuses_to_overwrite_without_force(tmp_path):
    (tmp_path / "keep.txt").write_text("results")
    r = cli("world-demo", "--out", str(tmp_path))
    assert r.returncode == 2 and "--force" in r.stderr
    assert (tmp_path / "keep.txt").read_text() == "results"


def test_bench_env_json_smoke():
    r = cli("bench", "env", "--json", "--smoke")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    rows = out["results"]
    keys = {
        "suite",
        "batch",
        "env_steps_per_s",
        "physics_steps_per_s",
        "overhead_ratio",
        "reset_ms",
    }
    assert all(keys <= set(row) for row in rows)
    assert {(row["suite"], row["batch"]) for row in rows if row["kind"] == "vector"} == {
        (s, b) for s in ("env1", "env2") for b in (1, 16, 64)
    }
    assert all(row["env_steps_per_s"] > 0 and row["overhead_ratio"] > 0 for row in rows)
    assert out["rss_mb"] > 0


def test_the_demo_task_is_drawn_from_the_fresh_test_set_by_its_seed():
    from cmaml_ros.demo import draw_task
    from cmaml_ros.env import task_suite

    test = task_suite("env2").test
    drawn = [draw_task(s) for s in range(20)]
    assert all(t in test for t in drawn)
    assert draw_task(0) == draw_task(0) and len(set(drawn)) > 10  # the seed picks, not us


def test_version_and_help_import_no_torch_mujoco_or_rclpy():
    """The CLI's start-up: `--version` and `--help` answer without the heavy imports (torch
    alone took ~2.3 s of a 2.9 s `--version`); the usage errors are looked up lazily."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from cmaml_ros.cli import main\n"
        "for argv in (['--version'], ['--help'], ['experiment', '--help']):\n"
        "    try:\n"
        "        main(argv)\n"
        "    except SystemExit:\n"
        "        pass\n"
        "print(sorted(m for m in ('torch', 'mujoco', 'rclpy') if m in sys.modules))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "[]"


def test_train_takes_any_rl_setting_by_set_and_refuses_unknown_ones():
    """A setting needs no flag of its own: every RLConfig field goes through `train --set`,
    typed as YAML, after the named flags; an unknown key is a one-line error naming the
    valid ones."""
    import dataclasses

    import yaml

    from cmaml_ros.cli import build_parser
    from cmaml_ros.cli.common import CliError
    from cmaml_ros.cli.learn.train import train_config
    from cmaml_ros.rl.config import RLConfig

    parser = build_parser()
    base = ["train", "--task", "0", "--out", "x"]
    plain = train_config(parser.parse_args(base))
    for f in dataclasses.fields(RLConfig):
        value = plain.to_dict()[f.name]
        args = parser.parse_args(
            [
                *base,
                "--set",
                f"{f.name}={yaml.safe_dump(value, default_flow_style=True).strip().removesuffix('...').strip()}",
            ]
        )
        assert train_config(args) == plain, f.name
    cfg = train_config(
        parser.parse_args(
            [*base, "--cost-margin", "0.2", "--set", "critic_iters=5", "--set", "hidden=[32, 32]",
             "--set", "cost_margin=0.3"]
        )
    )  # fmt: skip
    assert (cfg.critic_iters, cfg.hidden, cfg.cost_margin) == (5, (32, 32), 0.3)
    with pytest.raises(CliError, match="unknown RL settings \\['critic_iterz'\\]; valid: "):
        train_config(parser.parse_args([*base, "--set", "critic_iterz=5"]))
    with pytest.raises(CliError, match="cost_margin"):
        train_config(parser.parse_args([*base, "--set", "cost_margin=2.0"]))


def test_plot_takes_a_fine_tuning_csv_plain_or_gzipped(tmp_path, capsys):
    """A results folder's CSV is plotted as it is committed (the README's development-set
    figures come from such files)."""
    import gzip
    import shutil
    from pathlib import Path

    from cmaml_ros.cli import main

    gz = Path(__file__).parent / "data" / "ft-random-protocol-cap5.csv.gz"
    src = tmp_path / "ft-random.csv"
    with gzip.open(gz, "rb") as g, src.open("wb") as f:
        shutil.copyfileobj(g, f)
    tables = []
    for path in (src, gz):
        out = tmp_path / path.name.replace(".", "_")
        assert main(["plot", str(path), "--out", str(out)]) == 0
        assert (out / "finetune_runs.png").read_bytes()[:4] == b"\x89PNG"
        tables.append(
            [line for line in capsys.readouterr().out.splitlines() if line.startswith("|")]
        )
    assert tables[0] == tables[1] and any(line.startswith("| random | 69 |") for line in tables[0])
    assert main(["plot", str(tmp_path / "nope.txt"), "--out", str(tmp_path / "x")]) == 2


def test_a_reader_that_goes_away_is_no_error():
    """`cmaml-ros tasks | head -0`: the pipe is closed before the command writes; it exits 0
    without a traceback (the reader had what it wanted)."""
    import subprocess
    import sys

    p = subprocess.Popen(
        [sys.executable, "-m", "cmaml_ros.cli", "tasks", "--suite", "env1"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    p.stdout.close()  # before anything is written: its first write meets a closed pipe
    _, err = p.communicate(timeout=120)
    assert p.returncode == 0 and b"Traceback" not in err, err.decode()


def test_a_broken_pipe_that_is_not_stdout_is_an_error():
    """A BrokenPipeError from another pipe (a worker's, a child's) is not a reader that went
    away: it propagates (here: stdout is pytest's capture, never redirected)."""
    import pytest

    from cmaml_ros import cli

    def boom(_args):
        raise BrokenPipeError("a worker's pipe")

    parser = cli.build_parser()
    args = parser.parse_args(["tasks"])
    args.func = boom
    original = cli.build_parser
    try:
        cli.build_parser = lambda: type("P", (), {"parse_args": lambda self, argv: args})()
        with pytest.raises(BrokenPipeError):
            cli.main(["tasks"])
    finally:
        cli.build_parser = original


def test_plot_and_eval_take_the_d_their_runs_were_made_with(tmp_path, capsys):
    """One default for d: a flag given wins; otherwise the d the run recorded (its
    config.json), never a literal 5 that disagrees with the run; runs made with different d
    need the flag."""
    import json
    import shutil
    from pathlib import Path

    from cmaml_ros.cli import main
    from cmaml_ros.rl.config import PAPER_COST_LIMIT, RLConfig, recorded_cost_limit

    assert RLConfig().cost_limit == PAPER_COST_LIMIT
    src = Path(__file__).parents[1] / "results/noeta-validation/noeta-s0/finetune"
    runs = []
    for name, d in (("a", 7.5), ("b", 2.0)):
        run = tmp_path / name
        shutil.copytree(src, run)
        cfg = json.loads((run / "config.json").read_text())
        cfg["cost_limit"] = d
        (run / "config.json").write_text(json.dumps(cfg))
        runs.append(run)
    assert recorded_cost_limit(runs[0]) == 7.5 and recorded_cost_limit(tmp_path) is None
    assert main(["plot", str(runs[0]), "--out", str(tmp_path / "p1")]) == 0
    assert "(d = 7.5;" in capsys.readouterr().out
    assert main(["plot", str(runs[0]), "--cost-limit", "3", "--out", str(tmp_path / "p2")]) == 0
    assert "(d = 3;" in capsys.readouterr().out
    assert main(["plot", *map(str, runs), "--out", str(tmp_path / "p3")]) == 2
    assert "different d ([2.0, 7.5])" in capsys.readouterr().err
