"""A node's parameters as one dataclass: declared from it, documented from it, and its params
file generated from it (one source: `cmaml-ros reference --write` rewrites config/*.yaml and
docs/reference.md, and a test checks that the committed ones are what it writes).

    @dataclass
    class SimParams:
        rate_hz: float = param(50.0, "realtime step rate", lo=1.0, hi=500.0)
        mode: str = param("lockstep", "how the sim steps", choices=("lockstep", "realtime"))

`declare(node, SimParams)` declares each field with its ParameterDescriptor (description,
range, read-only) and returns the values as a SimParams. The type is the default's (rclpy's
own rule), so a wrong-typed override is refused by rclpy with the name in it. `choices` are
in the description and checked here at start (a node's set-parameters callback checks later
changes, e.g. with `check_choices`).

A `safety` field is read-only at runtime unless the node was started with
`allow_runtime_changes:=true` (itself read-only): its descriptor then says read-only, so
`param describe` (ours, or ros2's) says what a `param set` will meet, and rclpy refuses the
set before any callback; its `additional_constraints` say why and how to change it.
"""

from __future__ import annotations

import dataclasses
import math
import textwrap
from dataclasses import field

import yaml

# The read-only field that lets a node's safety settings change at runtime.
UNLOCK = "allow_runtime_changes"


def safety_note(name: str) -> str:
    """Why a safety setting is read-only, and how to change it (its descriptor's
    additional_constraints; `param set` adds it to rclpy's refusal)."""
    return (
        f"{name} is a safety setting, read-only at runtime: set it in the params file or on "
        f"the command line, or start the node with {UNLOCK}:=true"
    )


def param(
    default,
    description: str,
    *,
    lo: float | None = None,
    hi: float | None = None,
    choices: tuple[str, ...] | None = None,
    read_only: bool = False,
    safety: bool = False,
):
    """A parameter field: default (a list default is copied per instance), description, an
    inclusive range [lo, hi] for numbers, the valid strings, read-only after start; safety:
    read-only after start unless the node was started with allow_runtime_changes:=true."""
    meta = {"description": description, "lo": lo, "hi": hi, "choices": choices}
    meta["read_only"], meta["safety"] = read_only, safety
    if isinstance(default, list):
        return field(default_factory=lambda d=tuple(default): list(d), metadata=meta)
    return field(default=default, metadata=meta)


@dataclasses.dataclass(frozen=True)
class ParamSpec:
    name: str
    default: object
    type: str
    description: str
    lo: float | None
    hi: float | None
    choices: tuple[str, ...] | None
    read_only: bool
    safety: bool = False  # read-only at runtime unless allow_runtime_changes:=true

    @property
    def read_only_text(self) -> str:
        """The reference's read-only cell: yes, yes unless unlocked at start, or nothing."""
        if self.read_only:
            return "yes"
        return f"yes, unless {UNLOCK}:=true" if self.safety else ""

    @property
    def range_text(self) -> str:
        if self.choices:
            return " | ".join(self.choices)
        if self.lo is None and self.hi is None:
            return ""
        return f"{_num(self.lo, '-inf')} .. {_num(self.hi, 'inf')}"


def _num(v, none: str) -> str:
    return none if v is None else (f"{v:g}" if isinstance(v, float) else str(v))


def _type_name(default) -> str:
    if isinstance(default, bool):
        return "bool"
    if isinstance(default, list):
        inner = {type(x).__name__ for x in default} or {"str"}
        return f"{inner.pop()}[]" if len(inner) == 1 else "list"
    return type(default).__name__


def specs(cls) -> list[ParamSpec]:
    out = []
    for f in dataclasses.fields(cls):
        default = f.default_factory() if f.default is dataclasses.MISSING else f.default
        m = f.metadata
        out.append(
            ParamSpec(
                f.name,
                default,
                _type_name(default),
                m.get("description", ""),
                m.get("lo"),
                m.get("hi"),
                m.get("choices"),
                bool(m.get("read_only", False)),
                bool(m.get("safety", False)),
            )
        )
    return out


def descriptor(spec: ParamSpec, read_only: bool | None = None):
    """spec's ParameterDescriptor; read_only: as declared (None: spec.read_only)."""
    # ROS loads only on this path (the module imports without rclpy)
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    text = spec.description
    if spec.choices:
        text = f"{text} ({' | '.join(spec.choices)})"
    d = ParameterDescriptor(
        description=text, read_only=spec.read_only if read_only is None else bool(read_only)
    )
    if spec.safety:
        d.additional_constraints = safety_note(spec.name)
    if spec.lo is not None or spec.hi is not None:
        if spec.type == "int":
            lo = int(spec.lo) if spec.lo is not None else -(2**63)
            hi = int(spec.hi) if spec.hi is not None else 2**63 - 1
            d.integer_range = [IntegerRange(from_value=lo, to_value=hi, step=1)]
        else:
            lo = float(spec.lo) if spec.lo is not None else -math.inf
            hi = float(spec.hi) if spec.hi is not None else math.inf
            d.floating_point_range = [FloatingPointRange(from_value=lo, to_value=hi)]
    return d


def check_choices(cls, values: dict) -> str | None:
    """The first reason `values` (name -> value) break a field's choices, or None."""
    by_name = {s.name: s for s in specs(cls)}
    for name, value in values.items():
        s = by_name.get(name)
        if s is not None and s.choices and value not in s.choices:
            return f"{name} must be one of {', '.join(s.choices)}, got {value!r}"
    return None


def declare(node, cls):
    """Declare every field of `cls` on `node` and return their values as a `cls`."""
    # ROS loads only on this path (the module imports without rclpy)
    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException

    from cmaml_ros.ros.session import NodeConfigError  # one line, exit 2 (node_main)

    values = {}
    every = specs(cls)  # allow_runtime_changes first: the safety fields' read-only follows it
    for s in sorted(every, key=lambda s: s.name != UNLOCK):
        read_only = s.read_only or (s.safety and not values.get(UNLOCK, False))
        try:
            values[s.name] = node.declare_parameter(
                s.name, s.default, descriptor(s, read_only)
            ).value
        except InvalidParameterValueException:
            # (rclpy keeps the command line's values here; no public accessor)
            given = getattr(node, "_parameter_overrides", {}).get(s.name)
            raise NodeConfigError(
                f"{node.get_name()}: {s.name} must be in {s.range_text}"
                + (f", got {given.value!r}" if given is not None else "")
            ) from None
        except InvalidParameterTypeException as e:
            raise NodeConfigError(f"{node.get_name()}: {s.name}: {e}") from None
    reason = check_choices(cls, values)
    if reason:
        raise NodeConfigError(f"{node.get_name()}: {reason}")
    return cls(**values)


def yaml_value(v) -> str:
    return (
        yaml.safe_dump(v, default_flow_style=True, width=1000).strip().removesuffix("...").strip()
    )


def params_yaml(cls, node_key: str, command: str, filename: str) -> str:
    """The params file of a node: every parameter with its default, its description above."""
    lines = [
        f"# {command} --ros-args --params-file config/{filename}",
        "# Generated from the node's parameter dataclass by `cmaml-ros reference --write`;",
        "# edit the dataclass, not this file (a test checks that they agree).",
        f"{node_key}:",
        "  ros__parameters:",
    ]
    for s in specs(cls):
        read_only = s.read_only_text.replace("yes", "read-only", 1)
        extra = [t for t in (s.range_text, read_only) if t]
        text = s.description + (f" [{'; '.join(extra)}]" if extra else "")
        for line in textwrap.wrap(text, 90):
            lines.append(f"    # {line}")
        lines.append(f"    {s.name}: {yaml_value(s.default)}")
    return "\n".join(lines) + "\n"
