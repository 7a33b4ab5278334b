"""Validation of configuration data at the boundary (scenario sections, schedule tables).

Every package declares the sections it owns as a mapping of key -> ``Field``; this module checks
a raw TOML table against it once, at load, and returns plain values with defaults filled in.
Errors name the file, the section and the key, and suggest the nearest known key, because the
person reading them is editing a file, not debugging Python.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

REQUIRED: Any = object()


class ConfigError(ValueError):
    """Invalid configuration. ``str(err)`` is a complete, user-facing sentence."""


@dataclass(frozen=True)
class Field:
    kind: str  # "float", "int", "str", "bool", "list", "table", "any"
    default: Any = REQUIRED
    doc: str = ""
    choices: tuple[Any, ...] | None = None
    minimum: float | None = None
    maximum: float | None = None
    check: Callable[[Any], str | None] | None = None  # returns a reason when the value is bad


def _kind_ok(kind: str, v: Any) -> tuple[bool, Any]:
    if kind == "any":
        return True, v
    if kind == "float":
        if isinstance(v, bool) or not isinstance(v, int | float):
            return False, v
        return True, float(v)
    if kind == "int":
        if isinstance(v, bool):
            return False, v
        if isinstance(v, float) and v.is_integer():
            return True, int(v)
        return isinstance(v, int), v
    if kind == "str":
        return isinstance(v, str), v
    if kind == "bool":
        return isinstance(v, bool), v
    if kind == "list":
        return isinstance(v, list), v
    if kind == "table":
        return isinstance(v, dict), v
    raise ValueError(f"unknown field kind {kind}")


def config_number(v: Any, where: str, minimum: float | None = None) -> float:
    """A finite number from a configuration table (``where`` names the key), at least ``minimum``."""
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ConfigError(f"{where} = {v!r} must be a finite number")
    if minimum is not None and v < minimum:
        raise ConfigError(f"{where} = {v!r} must be at least {minimum:g}")
    return float(v)


def suggest(name: str, known: list[str] | tuple[str, ...]) -> str:
    close = difflib.get_close_matches(name, list(known), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def validate_section(raw: Mapping[str, Any], fields: Mapping[str, Field], where: str) -> dict[str, Any]:
    """Check one table; ``where`` reads like 'scenarios/lateral.toml [lateral_law]'."""
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{where}: expected a table, got {type(raw).__name__}")
    for key in raw:
        if key not in fields:
            known = sorted(fields)
            raise ConfigError(f"{where}: unknown key {key!r}{suggest(key, known)}; known keys: {', '.join(known)}")
    out: dict[str, Any] = {}
    for key, f in fields.items():
        if key not in raw:
            if f.default is REQUIRED:
                raise ConfigError(
                    f"{where}: missing required key {key!r} ({f.doc})"
                    if f.doc
                    else f"{where}: missing required key {key!r}"
                )
            out[key] = f.default
            continue
        v = raw[key]
        ok, v = _kind_ok(f.kind, v)
        if not ok:
            raise ConfigError(f"{where}: {key} = {raw[key]!r} is not a {f.kind}")
        if f.kind == "float" and not math.isfinite(v):
            raise ConfigError(f"{where}: {key} = {v!r} is not a finite number")
        if f.choices is not None and v not in f.choices:
            opts = ", ".join(repr(c) for c in f.choices)
            raise ConfigError(f"{where}: {key} = {v!r} is not one of {opts}")
        if f.minimum is not None and v < f.minimum:
            raise ConfigError(f"{where}: {key} = {v!r} is below the minimum {f.minimum:g}")
        if f.maximum is not None and v > f.maximum:
            raise ConfigError(f"{where}: {key} = {v!r} is above the maximum {f.maximum:g}")
        if f.check is not None:
            why = f.check(v)
            if why:
                raise ConfigError(f"{where}: {key} = {v!r}: {why}")
        out[key] = v
    return out
