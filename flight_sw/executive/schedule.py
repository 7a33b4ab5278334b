"""The schedule table: which task runs in which minor frame, with what budget.

The table is data (TOML), validated once at load, then immutable. An activity is placed either
by a rate (``rate_hz`` or ``divisor`` of the minor-frame rate, with ``offset`` in minor frames)
or the cFS SCH way (``slot`` in the major frame, every ``frequency``-th major frame when
``major_frame_count % frequency == remainder``). Activities of one minor frame run in table
order. Every error names the file, the entry and the value.

Example::

    minor_frame_hz = 100
    major_frame_s = 1.0

    [[activity]]
    task = "lateral_law"
    rate_hz = 100
    budget_us = 1000

    [[activity]]
    task = "housekeeping"
    slot = 50
    frequency = 1
    budget_us = 500
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bus.schema import ConfigError, Field, suggest, validate_section

NS_PER_S = 1_000_000_000

_TOP = {
    "minor_frame_hz": Field("float", doc="minor-frame rate", minimum=1e-3),
    "major_frame_s": Field("float", 1.0, doc="major frame length", minimum=1e-6),
    "max_utilisation_pct": Field(
        "float", 100.0, doc="limit on the sum of budgets in one minor frame", minimum=1.0, maximum=100.0
    ),
    "activity": Field("list", doc="the [[activity]] entries"),
    "description": Field("str", ""),
}
_ACTIVITY = {
    "task": Field("str", doc="task name"),
    "budget_us": Field("float", doc="execution-time budget of one activation", minimum=0.0),
    "rate_hz": Field("float", None),
    "divisor": Field("int", None),
    "offset": Field("int", 0, doc="minor frames after the major-frame start"),
    "slot": Field("int", None),
    "frequency": Field("int", None),
    "remainder": Field("int", 0),
    "essential": Field("bool", False, doc="still runs in safe mode"),
    "resumable": Field(
        "bool",
        False,
        doc="the task may leave work unfinished (ctx.more): it is resumed in the following minor frames, "
        "in this activity's place and budget, until done; its next release is the deadline",
    ),
    "enabled": Field("bool", True),
    "comment": Field("str", ""),
    "cost_us": Field(
        "float",
        None,
        minimum=0.0,
        doc="target-CPU cost model: one activation's execution time on the reference computer (before cpu_scale)",
    ),
    "cost_per_unit_us": Field(
        "float", 0.0, minimum=0.0, doc="target-CPU cost model: added per unit of work the task reports (ctx.work)"
    ),
}


@dataclass(frozen=True)
class Activity:
    task: str
    entry: int  # index in the table, for messages
    period_frames: int  # runs when frame % period_frames == phase
    phase: int
    budget_ns: int
    essential: bool
    resumable: bool = False
    cost_ns: int | None = None  # the cost model's constant term (None: not given)
    cost_per_unit_ns: int = 0  # and its per-work-unit term

    def runs_in(self, frame: int) -> bool:
        return frame % self.period_frames == self.phase

    @property
    def label(self) -> str:
        return f"activity[{self.entry}] ({self.task})"


@dataclass(frozen=True)
class Schedule:
    path: Path
    text: str
    minor_frame_hz: float
    minor_period_ns: int
    major_frame_ns: int
    slots_per_major: int
    activities: tuple[Activity, ...]
    cycle: tuple[tuple[Activity, ...], ...]  # activities of each frame over the hyperperiod
    max_utilisation_pct: float = 100.0  # what a budget changed at run time must obey as well

    @property
    def hyperperiod(self) -> int:
        return len(self.cycle)

    def frame(self, k: int) -> tuple[Activity, ...]:
        return self.cycle[k % len(self.cycle)]

    @property
    def tasks(self) -> tuple[str, ...]:
        seen: dict[str, None] = {}
        for a in self.activities:
            seen.setdefault(a.task, None)
        return tuple(seen)

    def task_period_ns(self, task: str) -> int:
        """Nominal period of a task: the mean spacing of its activations over the hyperperiod."""
        n = sum(1 for frame in self.cycle for a in frame if a.task == task)
        if n == 0:
            raise KeyError(task)
        return self.hyperperiod * self.minor_period_ns // n

    def budget_ns(self, task: str) -> int:
        return max(a.budget_ns for a in self.activities if a.task == task)


def load_schedule(path: Path | str, known_tasks: Iterable[str]) -> Schedule:
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{p}: schedule table not found") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: not a text file ({exc.reason} at byte {exc.start})") from None
    except (OSError, ValueError) as exc:  # a directory, no permission, a NUL in the name, ...
        raise ConfigError(f"{p}: cannot read the schedule table: {getattr(exc, 'strerror', None) or exc}") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    return parse_schedule(raw, p, text, tuple(known_tasks))


def parse_schedule(raw: dict[str, Any], p: Path, text: str, known: tuple[str, ...]) -> Schedule:
    top = validate_section(raw, _TOP, f"{p}")
    hz = top["minor_frame_hz"]
    period_ns = NS_PER_S / hz
    if abs(period_ns - round(period_ns)) > 1e-6:
        raise ConfigError(
            f"{p}: minor_frame_hz = {hz:g} gives a period of {period_ns:.3f} ns; "
            "the period must be a whole number of nanoseconds"
        )
    minor_ns = round(period_ns)
    major_ns = round(top["major_frame_s"] * NS_PER_S)
    if major_ns % minor_ns:
        raise ConfigError(
            f"{p}: major_frame_s = {top['major_frame_s']:g} is not a whole number of minor frames ({minor_ns} ns each)"
        )
    slots = major_ns // minor_ns
    entries = top["activity"]
    if not entries:
        raise ConfigError(f"{p}: the table has no [[activity]] entries")
    acts: list[Activity] = []
    for i, e in enumerate(entries):
        where = f"{p} activity[{i}]"
        if isinstance(e, dict) and "task" in e:
            where += f" (task {e['task']!r})"
        a = validate_section(e, _ACTIVITY, where)
        if a["task"] not in known:
            raise ConfigError(
                f"{where}: unknown task {a['task']!r}{suggest(a['task'], known)}; "
                f"known tasks: {', '.join(sorted(known))}"
            )
        ways = [k for k in ("rate_hz", "divisor", "slot") if a[k] is not None]
        if len(ways) != 1:
            raise ConfigError(f"{where}: give exactly one of rate_hz, divisor or slot (got {ways or 'none'})")
        if a["rate_hz"] is not None:
            ratio = hz / a["rate_hz"] if a["rate_hz"] > 0 else math.inf
            if not math.isfinite(ratio) or abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
                raise ConfigError(
                    f"{where}: rate_hz = {a['rate_hz']:g} is not harmonic with the minor frame "
                    f"({hz:g} Hz): the minor-frame rate must be a whole multiple of it"
                )
            a["divisor"] = round(ratio)
        if a["divisor"] is not None:
            d = a["divisor"]
            if d < 1:
                raise ConfigError(f"{where}: divisor = {d} must be at least 1")
            if slots % d:
                raise ConfigError(
                    f"{where}: divisor = {d} does not divide the {slots} minor frames of a major frame, "
                    "so the activity would drift against the major frame"
                )
            if a["frequency"] is not None or a["remainder"]:
                raise ConfigError(f"{where}: frequency/remainder go with slot, not with a rate")
            if not 0 <= a["offset"] < d:
                raise ConfigError(f"{where}: offset = {a['offset']} out of range 0..{d - 1} for divisor {d}")
            period_frames, phase = d, a["offset"]
        else:
            s = a["slot"]
            f = 1 if a["frequency"] is None else a["frequency"]
            if not 0 <= s < slots:
                raise ConfigError(f"{where}: slot = {s} out of range 0..{slots - 1}")
            if f < 1:
                raise ConfigError(f"{where}: frequency = {f} must be at least 1 (major frames between activations)")
            if not 0 <= a["remainder"] < f:
                raise ConfigError(f"{where}: remainder = {a['remainder']} out of range 0..{f - 1} for frequency {f}")
            if a["offset"]:
                raise ConfigError(f"{where}: offset goes with a rate; with slot, the slot is the offset")
            period_frames, phase = slots * f, a["remainder"] * slots + s
        if not a["enabled"]:
            continue
        acts.append(
            Activity(
                a["task"],
                i,
                period_frames,
                phase,
                round(a["budget_us"] * 1000),
                a["essential"],
                a["resumable"],
                None if a["cost_us"] is None else round(a["cost_us"] * 1000),
                round(a["cost_per_unit_us"] * 1000),
            )
        )
    if not acts:
        raise ConfigError(f"{p}: every activity is disabled")
    hyper = slots
    for act in acts:
        hyper = hyper * act.period_frames // math.gcd(hyper, act.period_frames)
    if hyper > 1_000_000:
        raise ConfigError(f"{p}: the activities repeat only every {hyper} minor frames; use harmonic rates")
    cycle = tuple(tuple(act for act in acts if act.runs_in(k)) for k in range(hyper))
    limit_ns = minor_ns * top["max_utilisation_pct"] / 100.0
    for k, frame in enumerate(cycle):
        # A resumable activity may take its budget in any frame (as a continuation slice).
        total = sum(a.budget_ns for a in acts if a.resumable or a in frame)
        if total > limit_ns:
            parts = ", ".join(
                f"{a.task} {a.budget_ns / 1000:g}" + ("" if a in frame else " as a resumable slice")
                for a in acts
                if a.resumable or a in frame
            )
            raise ConfigError(
                f"{p}: minor frame {k} (slot {k % slots}): budgets sum to {total / 1000:g} µs ({parts}), more than "
                f"{limit_ns / 1000:g} µs ({top['max_utilisation_pct']:g} % of the {minor_ns / 1000:g} µs minor frame)"
            )
    return Schedule(p, text, hz, minor_ns, major_ns, slots, tuple(acts), cycle, float(top["max_utilisation_pct"]))
