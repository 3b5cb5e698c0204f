"""What the subcommands share: the user-error type and the common arguments.

Imports inside the functions, on purpose: building the parser loads no profile, backend or
checkpoint code (the subcommands' own modules say the same)."""

from __future__ import annotations

import argparse

from cmaml_ros.env.config import SUITES
from cmaml_ros.env.tasks import TASK_SETS


class CliError(Exception):
    """A user error: printed as one line, exit status 2."""


def suite_arg(p: argparse.ArgumentParser, default: str | None = "env1") -> None:
    p.add_argument("--suite", default=default, choices=sorted(SUITES), help="task suite")


def task_arg(text: str) -> int | str:
    if text == "random":
        return text
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"must be a layout seed (an int) or 'random', got {text!r}"
        ) from None


def profile_from_args(args):
    from cmaml_ros.meta.profiles import load_profile, parse_overrides

    try:
        return load_profile(args.profile, **parse_overrides(getattr(args, "set", None)))
    except (ValueError, TypeError) as e:
        raise CliError(str(e)) from None


def backend_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--backend",
        default="local",
        choices=["local", "ray"],
        help="where the task jobs run: local processes (--workers) or Ray tasks (docs/scaling.md)",
    )
    p.add_argument(
        "--ray-address",
        help="Ray cluster to join (HOST:PORT of the head, ray://HOST:PORT, auto); "
        "default: RAY_ADDRESS, else a local Ray",
    )


def check_backend(args, uses_pool: bool = True) -> None:
    """Backend errors (Ray missing, no cluster at the address) before any output is written:
    with --backend ray, Ray is joined or started here, and the run's pool uses it."""
    from cmaml_ros.meta.backends import BackendError, check_backend, init_ray

    try:
        check_backend(args.backend, args.ray_address)
        if args.backend == "ray" and uses_pool:
            init_ray(args.ray_address)
    except BackendError as e:
        raise CliError(str(e)) from None


def critic_file(path: str | None) -> str | None:
    """A --critic-init file, checked before any work starts."""
    if not path:
        return None
    from cmaml_ros.rl import checkpoint
    from cmaml_ros.rl.offline import OfflineError, load_critic

    try:
        state = load_critic(path)
    except (checkpoint.CheckpointError, OfflineError) as e:
        raise CliError(f"--critic-init: {e}") from None
    if state["target"] != "cost":
        raise CliError(f"--critic-init: {path} is a {state['target']} critic, not a cost critic")
    return path


def parse_tasks(text: str, names: tuple[str, ...] = TASK_SETS) -> str | list[int]:
    """`--tasks`: one of `names` (a task set by name), or comma-separated task ids."""
    if text in names:
        return text
    try:
        return [int(t) for t in text.split(",")]
    except ValueError:
        raise CliError(
            f"--tasks must be {' | '.join(names)} or comma-separated ids, got {text!r}"
        ) from None


def _none_or(cast):
    def parse(text: str):
        return None if text.lower() in ("none", "null") else cast(text)

    parse.__name__ = cast.__name__  # argparse names the type in its errors
    return parse


def add_config_flags(p: argparse.ArgumentParser, cls, title: str, aliases=None, help_extra=None):
    """A flag per field of the dataclass `cls` (`--critic-iters N` for critic_iters), its type,
    choices and help from the field (`rl.config.setting`). Every flag defaults to None, "not
    given": the caller puts the given ones over its own defaults (`given_config`). aliases:
    field -> more flag names; help_extra: field -> text appended to its help."""
    import dataclasses

    group = p.add_argument_group(title)
    aliases, help_extra = aliases or {}, help_extra or {}
    for f in dataclasses.fields(cls):
        kind, meta = str(f.type).replace(" ", ""), f.metadata
        names = [f"--{f.name.replace('_', '-')}", *aliases.get(f.name, [])]
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        text = f"{meta.get('help', '')} (default {default if default is not None else 'none'})"
        text += help_extra.get(f.name, "")
        kw = {"dest": f.name, "default": None, "help": text}
        if kind == "bool":
            kw["action"] = argparse.BooleanOptionalAction
        elif kind.startswith("tuple["):
            kw.update(type=int if "int" in kind else float, nargs="+", metavar="N")
        else:
            cast = {"int": int, "float": float, "str": str}[kind.split("|")[0]]
            kw["type"] = _none_or(cast) if "None" in kind else cast
            if meta.get("choices"):
                kw["choices"] = meta["choices"]
        group.add_argument(*names, **kw)


def given_config(args, cls) -> dict:
    """The fields of `cls` whose flags `add_config_flags` made and the command line gave."""
    import dataclasses

    out = {}
    for f in dataclasses.fields(cls):
        v = getattr(args, f.name, None)
        if v is not None:
            out[f.name] = tuple(v) if str(f.type).startswith("tuple[") else v
    return out
