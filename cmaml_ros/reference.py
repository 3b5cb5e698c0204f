"""The reference, generated from the code: every CLI command with its flags (from the argparse
parser) and every node's parameters (from its parameter dataclass), and each node's params
file. `cmaml-ros reference` prints it; `--write` rewrites docs/reference.md and
config/<node>.yaml; `--check` exits 1 when the committed files differ (a test runs it).
"""

from __future__ import annotations

import argparse
import importlib
from dataclasses import dataclass
from pathlib import Path

from cmaml_ros.ros.params import params_yaml, specs, yaml_value

ROOT = Path(__file__).resolve().parent.parent
REFERENCE = Path("docs") / "reference.md"


@dataclass(frozen=True)
class NodeDoc:
    module: str  # python -m <module>
    params: str  # its parameter dataclass, "module:Class"
    name: str  # the node's default name
    params_file: str  # config/<this>.yaml


NODES = (
    NodeDoc("cmaml_ros.sim_node", "cmaml_ros.sim.params:SimParams", "sim", "sim_node.yaml"),
    NodeDoc(
        "cmaml_ros.learner_node",
        "cmaml_ros.learner.params:LearnerParams",
        "learner",
        "learner_node.yaml",
    ),
    NodeDoc(
        "cmaml_ros.safety_monitor",
        "cmaml_ros.safety_monitor:MonitorParams",
        "safety_monitor",
        "safety_monitor.yaml",
    ),
    NodeDoc(
        "cmaml_ros.safety_filter",
        "cmaml_ros.safety_filter:FilterParams",
        "safety_filter",
        "safety_filter.yaml",
    ),
    NodeDoc(
        "cmaml_ros.deploy_node",
        "cmaml_ros.deploy.params:DeployParams",
        "deploy",
        "deploy_node.yaml",
    ),
    NodeDoc("cmaml_ros.viz_node", "cmaml_ros.viz_node:VizParams", "viz", "viz_node.yaml"),
    NodeDoc(
        "cmaml_ros.bags.recorder",
        "cmaml_ros.bags.recorder:RecorderParams",
        "recorder",
        "recorder.yaml",
    ),
)


def params_class(doc: NodeDoc):
    module, name = doc.params.split(":")
    return getattr(importlib.import_module(module), name)


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _value(v) -> str:
    return f"`{yaml_value(v)}`"


def _commands(
    parser: argparse.ArgumentParser, prefix: str
) -> list[tuple[str, argparse.ArgumentParser, str]]:
    """(command path, its parser, its help) for every leaf subcommand, in registration order."""
    out = []
    for action in parser._actions:  # argparse keeps no public list of its subparsers
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help or "" for a in action._choices_actions}
            for name, sub in action.choices.items():
                path = f"{prefix} {name}"
                children = _commands(sub, path)
                out.extend(children or [(path, sub, helps.get(name, ""))])
    return out


def _flags(parser: argparse.ArgumentParser) -> list[str]:
    rows = []
    for a in parser._actions:
        if isinstance(a, (argparse._HelpAction, argparse._SubParsersAction)):
            continue
        name = ", ".join(a.option_strings) if a.option_strings else (a.metavar or a.dest)
        default = (
            ""
            if a.default in (None, argparse.SUPPRESS, False) or not a.option_strings
            else _value(a.default)
        )
        choices = " | ".join(map(str, a.choices)) if a.choices else ""
        help_ = (a.help or "").replace("%(default)s", str(a.default)).replace("%%", "%")
        rows.append(f"| `{name}` | {_cell(help_)} | {default} | {_cell(choices)} |")
    return rows


def _field_rows(cls) -> list[str]:
    """A settings table from a dataclass declared with fieldspec (cmaml_ros/fieldspec.py):
    each field's type, default, range or choices, the source of its default and its help."""
    # here, not at the top: the nodes' part of the page needs none of it
    import dataclasses

    from cmaml_ros.fieldspec import range_text

    rows = [
        "| key | type | default | range / choices | source | description |",
        "|---|---|---|---|---|---|",
    ]
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            default = _value(f.default)
        elif f.default_factory is not dataclasses.MISSING:
            default = _value(f.default_factory())
        else:
            default = "required"
        rows.append(
            f"| `{f.name}` | {_cell(str(f.type))} | {default} | {_cell(range_text(f))} "
            f"| {_cell(f.metadata.get('source') or '')} | {_cell(f.metadata.get('help', ''))} |"
        )
    return rows


def _profile_keys() -> list[str]:
    """The keys of a profile file (and of a study's `set:`), and the RLConfig fields its
    `rl` and `finetune_rl` hold, from their fields' metadata."""
    # here, not at the top: the nodes' part of the page needs none of meta/ or rl/
    from cmaml_ros.meta.profiles import Profile
    from cmaml_ros.rl.config import RLConfig

    return [
        "## Profile keys",
        "",
        "The keys of a profile file (`cmaml_ros/meta/profiles/*.yaml`), of `--set KEY=VALUE` on",
        "`meta-train` / `finetune` / `probe`, and of a study's `set:` (top level and per init).",
        "`rl` and `finetune_rl` hold RL settings (the next table), merged key by key. Each key",
        "is checked against its type and range or choices as the profile loads.",
        "",
        *_field_rows(Profile),
        "",
        "## RL settings",
        "",
        "The fields of `RLConfig` (`cmaml_ros/rl/config.py`): a profile's `rl` and",
        "`finetune_rl`, a study's `set:` of a training job, and the `cmaml-ros train` flags",
        "(`--target-kl` for `target_kl`). `cmaml-ros config` shows which layer set each one.",
        "",
        *_field_rows(RLConfig),
        "",
    ]


def _study_keys() -> list[str]:
    """A study file's keys (`cmaml-ros experiment`), from studies/study.py's tables."""
    # here, not at the top: the nodes' part of the page needs none of studies/
    from cmaml_ros.studies.study import INIT_KEYS, TOP_KEYS

    lines = [
        "## Study file keys",
        "",
        "A study file (`results/<study>/study.yaml`, run by `cmaml-ros experiment run`); an",
        "unknown key is refused, naming the valid ones.",
        "",
        "| key | meaning |",
        "|---|---|",
        *(f"| `{k}` | {_cell(v)} |" for k, v in TOP_KEYS.items()),
        "",
        "Each entry of `inits:` takes:",
        "",
        "| key | meaning |",
        "|---|---|",
        *(f"| `{k}` | {_cell(v)} |" for k, v in INIT_KEYS.items()),
    ]
    return [*lines, ""]


def render(parser: argparse.ArgumentParser) -> str:
    """The page, from the nodes' dataclasses and `parser` (the CLI's: `cli.build_parser()`,
    passed in so that this module needs nothing of the CLI)."""
    lines = [
        "# Reference",
        "",
        "Generated from the code by `cmaml-ros reference --write` (a test checks that this page",
        "and the params files in `config/` are what it writes): every node's parameters, from",
        "its parameter dataclass, and every `cmaml-ros` command with its flags, from its parser.",
        "Topics, services and actions: `docs/nodes.md`.",
        "",
        "## Nodes",
        "",
    ]
    for doc in NODES:
        cls = params_class(doc)
        lines += [
            f"### {doc.name} (`python -m {doc.module}`)",
            "",
            f"Params file: `config/{doc.params_file}` (`--ros-args --params-file ...`).",
            "",
            "| parameter | type | default | range / choices | read-only | description |",
            "|---|---|---|---|---|---|",
        ]
        for s in specs(cls):
            ro = s.read_only_text  # yes; yes, unless allow_runtime_changes:=true; or blank
            lines.append(
                f"| `{s.name}` | {s.type} | {_value(s.default)} | {_cell(s.range_text)} | {ro} "
                f"| {_cell(s.description)} |"
            )
        lines.append("")
    lines += _profile_keys()
    lines += _study_keys()
    lines += ["## Commands", ""]
    for path, sub, help_ in _commands(parser, "cmaml-ros"):
        lines += [f"### `{path}`", "", _cell(help_ or sub.description or ""), ""]
        rows = _flags(sub)
        if rows:
            lines += ["| flag | meaning | default | choices |", "|---|---|---|---|", *rows]
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def params_files() -> dict[Path, str]:
    return {
        Path("config") / d.params_file: params_yaml(
            params_class(d), f"/**/{d.name}", f"python -m {d.module}", d.params_file
        )
        for d in NODES
    }


def outputs(parser: argparse.ArgumentParser) -> dict[Path, str]:
    return {REFERENCE: render(parser), **params_files()}


def stale(parser: argparse.ArgumentParser, root: Path = ROOT) -> list[Path]:
    """The generated files whose committed text differs from what the code gives."""
    return [
        p
        for p, text in outputs(parser).items()
        if not (root / p).is_file() or (root / p).read_text() != text
    ]


def write(parser: argparse.ArgumentParser, root: Path = ROOT) -> list[Path]:
    changed = stale(parser, root)
    for p, text in outputs(parser).items():
        if p in changed:
            (root / p).write_text(text)
    return changed
