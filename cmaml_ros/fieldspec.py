"""One way to declare a setting: a dataclass field whose metadata holds its help, its range
or choices and, where its default was taken from somewhere, that source. RLConfig's fields
(`rl/config.setting`), a profile's keys (`meta/profiles.key`) and so a study file's `set:`
are declared with it; `check_fields` validates an instance from the metadata alone, and the
generated reference (`cmaml_ros/reference.py`) lists type, default, range, source and help
from the same place, so a new setting is one field.

Written here rather than taken from a library: pydantic or attrs validators would do the
checks, but the project's dataclasses are plain (frozen, `dataclasses.asdict`-able, no extra
dependency for the ROS-free core), and what is needed is a page of code.

The range is a mathematician's interval, read once at declaration: "[0, 1)", "(0, inf)",
"[1, inf)". Numbers are also checked to be finite (inf is a bound, never a value).
"""

from __future__ import annotations

import dataclasses
import math
import re

_INTERVAL = re.compile(r"^\s*([\[(])\s*([^,\s]+)\s*,\s*([^\]\)\s]+)\s*([\])])\s*$")


@dataclasses.dataclass(frozen=True)
class Interval:
    lo: float
    hi: float
    lo_closed: bool
    hi_closed: bool
    text: str

    def rule(self, kind: str) -> str:
        """How an error says it: 'an int >= 0', '> 0', 'in [0, 1)'."""
        noun = "an int " if kind == "int" else ""
        if self.hi == math.inf and self.lo > -math.inf:
            return f"{noun}{'>=' if self.lo_closed else '>'} {self.lo:g}"
        return f"{noun}in {self.text}"

    def __contains__(self, v: float) -> bool:
        above = v >= self.lo if self.lo_closed else v > self.lo
        below = v <= self.hi if self.hi_closed else v < self.hi
        return above and below


def interval(text: str) -> Interval:
    """'[0, 1)' -> Interval(0, 1, closed below, open above); a bad one fails at import."""
    m = _INTERVAL.match(text)
    if not m:
        raise ValueError(f"a range is written like [0, 1) or (0, inf), got {text!r}")
    lo, hi = float(m.group(2)), float(m.group(3))
    if not lo <= hi:
        raise ValueError(f"range {text!r}: its low end is above its high end")
    return Interval(lo, hi, m.group(1) == "[", m.group(4) == "]", text.strip())


def spec(
    help: str,
    default=dataclasses.MISSING,
    *,
    choices: tuple | None = None,
    within: str | None = None,
    source: str | None = None,
    factory=None,
):
    """A setting: `help`, a default (or a `factory` for a mutable one), and optionally the
    valid `choices`, the numeric range `within` ("[0, 1)") and the `source` its default comes
    from (a paper, OmniSafe's config, a study)."""
    meta = {
        "help": help,
        "choices": choices,
        "within": None if within is None else interval(within),
        "source": source,
    }
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _kind(annotation) -> tuple[str, bool]:
    """(the base type's name, whether None is allowed) from a field's annotation (a string
    under `from __future__ import annotations`)."""
    text = annotation if isinstance(annotation, str) else getattr(annotation, "__name__", "")
    parts = [p.strip() for p in str(text).split("|")]
    nullable = "None" in parts
    base = next((p for p in parts if p != "None"), "")
    return base.split("[", 1)[0], nullable


def _type_ok(kind: str, v) -> bool:
    if kind == "bool":
        return isinstance(v, bool)
    if kind == "int":
        return isinstance(v, int) and not isinstance(v, bool)
    if kind == "float":
        return isinstance(v, int | float) and not isinstance(v, bool)
    if kind == "str":
        return isinstance(v, str)
    if kind == "dict":
        return isinstance(v, dict)
    if kind in ("tuple", "list"):
        return isinstance(v, list | tuple)
    return True  # a type this module does not know is the class's own business


def problem(f: dataclasses.Field, v) -> str | None:
    """What is wrong with value `v` for field `f` by its annotation and metadata, or None."""
    kind, nullable = _kind(f.type)
    if v is None:
        return None if nullable else f"{f.name} must be set (not null)"
    choices = f.metadata.get("choices")
    if choices:
        if v not in choices:
            said = ", ".join(map(str, choices[:-1])) + f" or {choices[-1]}"
            return f"{f.name} must be {said}, got {v!r}"
        return None
    if not _type_ok(kind, v):
        return f"{f.name} must be {'an' if kind == 'int' else 'a'} {kind}, got {v!r}"
    rng = f.metadata.get("within")
    if kind in ("int", "float"):
        if not math.isfinite(v):
            return f"{f.name} must be a finite number, got {v!r}"
        if rng is not None and v not in rng:
            return f"{f.name} must be {rng.rule(kind)}, got {v!r}"
    return None


def check_fields(obj) -> None:
    """Every field of dataclass instance `obj` against its annotation and metadata: the
    first problem, as a ValueError naming the field, the rule and the value."""
    for f in dataclasses.fields(obj):
        why = problem(f, getattr(obj, f.name))
        if why:
            raise ValueError(why)


def range_text(f: dataclasses.Field) -> str:
    """The reference's cell: the choices, or the range."""
    choices = f.metadata.get("choices")
    if choices:
        return " | ".join(map(str, choices))
    rng = f.metadata.get("within")
    return rng.text if rng is not None else ""
