"""The ground's parameter table: every tunable of the executive and its tasks, by MAVLink param_id.

Pure (no socket): the link answers the parameter protocol from it, and replay re-applies a recorded
change through the same table, so both go through the same range checks and setters. Indices are the
sorted order of the names, stable for a given schedule and configuration (PARAM_VALUE's param_index).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from flight_sw.executive.task import Tunable

PARAM_ID_MAX = 16  # MAVLink param_id: char[16]


class ParamError(ValueError):
    """A parameter change refused; the text says why (shown to the ground as STATUSTEXT)."""


@dataclass(frozen=True)
class Change:
    name: str
    old: float
    new: float


class ParamTable:
    def __init__(self, tunables: Mapping[str, Tunable]) -> None:
        for name in tunables:
            if not name or len(name) > PARAM_ID_MAX or not name.isascii():
                raise ValueError(f"parameter name {name!r}: MAVLink param_ids are 1..16 ASCII characters")
        self.names: tuple[str, ...] = tuple(sorted(tunables))
        self._t = dict(tunables)
        self.index = {n: i for i, n in enumerate(self.names)}

    @classmethod
    def collect(cls, ex: Any) -> ParamTable:
        """The executive's own (budgets) and every task's; a name declared twice is a programming error."""
        out: dict[str, Tunable] = dict(ex.tunables())
        for task in ex.tasks.values():
            for name, t in task.tunables().items():
                if name in out:
                    raise ValueError(f"parameter {name!r} is declared twice (task {task.name})")
                out[name] = t
        return cls(out)

    def __len__(self) -> int:
        return len(self.names)

    def __contains__(self, name: object) -> bool:
        return name in self._t

    def tunable(self, name: str) -> Tunable:
        return self._t[name]

    def value(self, name: str) -> float:
        return float(self._t[name].get())

    def check(self, name: str, value: float) -> str | None:
        """Why ``value`` cannot be set (None: it can, as far as the declared range says)."""
        t = self._t.get(name)
        if t is None:
            return f"no parameter {name!r}"
        if not math.isfinite(value):
            return f"{name} = {value!r} is not a finite number"
        if not t.minimum <= value <= t.maximum:
            return f"{name} = {value:g} is out of range [{t.minimum:g}, {t.maximum:g}]"
        if t.integer and value != round(value):
            return f"{name} = {value:g} must be a whole number"
        return None

    def set(self, name: str, value: float) -> Change:
        """Apply a change (between two minor frames). Raises ParamError when refused; nothing changes then."""
        why = self.check(name, value)
        if why is not None:
            raise ParamError(why)
        t = self._t[name]
        old = float(t.get())
        try:
            t.set(float(round(value)) if t.integer else float(value))
        except ValueError as exc:
            raise ParamError(f"{name} = {value:g} refused: {exc}") from None
        return Change(name, old, float(t.get()))
