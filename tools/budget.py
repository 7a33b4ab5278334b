"""``fswemu budget RUN.mcap``: a timing-budget verdict on a recorded run.

Does every task fit its slot, with what margin, at what bus load, and does every message meet its deadline?
Read from the log alone (the schedule table and the scenario are attachments of every run.mcap):

- per task: activations, execution time min/mean/p99/p99.9/max on each clock (wall and thread CPU of this
  host; and the onboard computer's when the run emulated one, ``executive.cost_model``/``cpu_scale``),
  budget (the largest over the run, as summary.json's; ``budget_last_us`` the one in force at the end when it
  varied), margin (budget - time of the tightest activation), overruns; each activation against the budget
  of its own record (two activities of one task, a BUD_* change);
- per minor frame: the utilisation histogram, the worst frame and what ran in it;
- per rate group: slips (releases in a frame that started late, or was skipped);
- per CAN message: latency from queued to delivered (min/p99/max, as the hub measured it) against its
  analysed worst-case response time (``fswemu bus analyze``), when the analysis is available.

The verdict clock is the onboard computer's when emulated (the point of emulation), else the run's overrun
clock (thread CPU in lockstep, wall in realtime). Every limit is a verdict; LIMITS.toml::

    [tasks.guidance]          # any of p99_us, max_us, margin_pct, overruns, target_overruns, deadline_misses
    p99_us = 1500
    margin_pct = 20
    [messages.ROBOT_QREF]     # latency_us
    latency_us = 500
    [frame]
    utilisation_pct = 80
    late_us = 50              # a frame starting later than this is late (default: 0 lockstep, 10 % realtime)

Defaults, from the schedule: on an emulated onboard computer (deterministic times) every task ``max_us`` =
its budget and ``overruns`` = 0, and the frame's maximum utilisation <= the schedule's ``max_utilisation_pct``
(100); measured on this host, which is no real-time machine, the p99 instead of the maximum (the maximum and
the overruns are reported; a limits file can demand them). In lockstep with the ideal or table cost model the
onboard computer's clock is deterministic: every task ``target_overruns`` = 0 and ``deadline_misses`` = 0, the frame's
target utilisation <= that bound, no frame skipped, none in safe mode. Every message ``latency_us`` <= its
analysed WCRT where the analysis bounds it (not in realtime, nor with the CPU loaded beyond its frames: those
are reported as not checked, with the reason). A task that never ran is not checked either.
And the run itself: the log complete (a crashed run's is not) and the run not failed (a process died).
Exit 0 when every verdict passes, 1 otherwise, 2 on bad input.
"""

from __future__ import annotations

import json
import math
import sys
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from xml.sax.saxutils import escape, quoteattr

import msgspec
import numpy as np

from tools.runlog.reader import (
    iter_topic_data,
    log_error_text,
    read_attachments,
    read_metadata,
    read_run_summary,
)

TASK_LIMITS = ("p99_us", "max_us", "margin_pct", "overruns", "target_overruns", "deadline_misses")
ONBOARD_LIMITS = ("target_overruns", "deadline_misses")  # default 0 in lockstep, whatever the other limits
STAT_KEYS = ("min", "mean", "p99", "p99_9", "max")


class BudgetError(ValueError):
    pass


@dataclass
class TaskData:
    frame: list[int] = field(default_factory=list)
    releases: list[int] = field(default_factory=list)  # frames of the releases (not the continuation slices)
    wall: list[float] = field(default_factory=list)
    cpu: list[float] = field(default_factory=list)
    target: list[float] = field(default_factory=list)
    budget_us: float = 0.0
    budgets: list[float] = field(default_factory=list)  # per activation, from its own record (BUD_* may change it)
    last_budget_us: float | None = None  # the last record's, safe-mode-skipped ones included (summary.json's too)
    budget_lo_us: float | None = None  # the range over every record, safe-mode-skipped ones included
    budget_hi_us: float | None = None
    slices: int = 0
    deadline_misses: int = 0
    safe_skipped: int = 0


@dataclass
class RunData:
    path: Path
    meta: dict[str, dict[str, str]]
    schedule: dict[str, Any]
    resolved: dict[str, Any] | None
    period_us: float
    slots: int
    cost_model: str
    cpu_scale: float
    overrun_clock: str
    tasks: dict[str, TaskData]
    frame: np.ndarray  # minor-frame index per frame record
    util_wall: np.ndarray  # % of the minor frame
    util_cpu: np.ndarray
    util_target: np.ndarray
    lateness_us: np.ndarray
    skipped: np.ndarray  # bool
    bus: dict[str, Any]  # summary.json's "bus" (hub-measured), or {}
    complete: bool
    attachments: dict[str, bytes] = field(default_factory=dict)
    run_status: str | None = None  # "ok", "failed", or None (a crashed log, a replay's log)
    run_error: str | None = None
    mode: str = "lockstep"
    safe_mode: np.ndarray | None = None  # bool per frame record: the frame ran in safe mode

    @property
    def clock(self) -> str:
        return "target" if self.cost_model in ("table", "measured") else self.overrun_clock


def _meta(meta: dict[str, dict[str, str]], name: str, key: str, default: Any = None) -> Any:
    raw = meta.get(name, {}).get(key)
    if raw is None:
        return default
    try:
        return json.loads(raw)
    except json.JSONDecodeError:
        return raw


# What reading a damaged or foreign log raises (a chunk that does not decompress, a record missing a field or
# of another type); BudgetError is a ValueError as well and is passed on as it is.
_LOG_ERRORS = (FileNotFoundError, msgspec.DecodeError, KeyError, TypeError, IndexError, ValueError)


def load_run(path: Path) -> RunData:
    try:
        return _load_run(path)
    except BudgetError:
        raise
    except _LOG_ERRORS as exc:
        raise BudgetError(log_error_text(path, exc)) from None


def add_timing_record(tasks: dict[str, TaskData], m: dict[str, Any]) -> None:
    """One /fsw/timing record into its task's data."""
    td = tasks.get(m["task"])
    if td is None:
        td = tasks[m["task"]] = TaskData(budget_us=float(m["budget_us"]))
    bud = float(m["budget_us"])
    td.last_budget_us = bud
    td.budget_lo_us = bud if td.budget_lo_us is None else min(td.budget_lo_us, bud)
    td.budget_hi_us = bud if td.budget_hi_us is None else max(td.budget_hi_us, bud)
    if m["safe_mode_skipped"]:
        td.safe_skipped += 1
        return
    td.frame.append(m["frame"])
    td.wall.append(m["exec_wall_us"])
    td.cpu.append(m["exec_cpu_us"])
    td.target.append(m["exec_target_us"])
    td.budgets.append(bud)
    if m.get("slice"):
        td.slices += 1
    else:
        td.releases.append(m["frame"])
    if m.get("deadline_missed"):
        td.deadline_misses += 1


def _load_run(path: Path) -> RunData:
    summ = read_run_summary(path)
    meta = read_metadata(path)
    atts = read_attachments(path)
    if "schedule.toml" not in atts:
        raise BudgetError(f"{path}: no schedule.toml attachment (not a fswemu run log?)")
    schedule = tomllib.loads(atts["schedule.toml"].decode())
    resolved = json.loads(atts["scenario.resolved.json"]) if "scenario.resolved.json" in atts else None
    period_ns = int(_meta(meta, "fsw", "minor_period_ns", 0) or 0)
    if period_ns <= 0:
        raise BudgetError(f"{path}: the log has no flight-software metadata (minor_period_ns)")
    tasks: dict[str, TaskData] = {}
    frames: list[tuple[int, float, float, float, float, bool, bool]] = []
    raw: dict[str, list[bytes]] = {"/fsw/timing": [], "/fsw/frame": []}
    for topic, _t, data in iter_topic_data(path, raw):
        raw[topic].append(data)
    # One JSON array per topic: the C parser's per-call overhead is most of the cost of small documents.
    timing = msgspec.json.decode(b"[" + b",".join(raw["/fsw/timing"]) + b"]")
    frame_recs = msgspec.json.decode(b"[" + b",".join(raw["/fsw/frame"]) + b"]")
    del raw
    for m in timing:
        add_timing_record(tasks, m)
    for m in frame_recs:
        frames.append(
            (
                m["frame"],
                100.0 * m["exec_cpu_us"] / (period_ns / 1000),
                100.0 * m["exec_wall_us"] / (period_ns / 1000),
                m["target_utilisation_pct"],
                m["lateness_us"],
                bool(m["skipped"]),
                bool(m.get("safe_mode")),
            )
        )
    for name, b in (_meta(meta, "fsw", "budgets_ns", {}) or {}).items():
        tasks.setdefault(name, TaskData(budget_us=b / 1000))
    fa = np.array(frames, dtype=float).reshape(-1, 7)
    summary = _meta(meta, "summary", "bus", None)
    bus = summary if isinstance(summary, dict) else {}
    slots = round(float(schedule.get("major_frame_s", 1.0)) * float(schedule["minor_frame_hz"]))
    clock = str(_meta(meta, "fsw", "overrun_clock", "cpu"))
    return RunData(
        path=path,
        meta=meta,
        schedule=schedule,
        resolved=resolved,
        period_us=period_ns / 1000,
        slots=max(1, slots),
        cost_model=str(_meta(meta, "fsw", "cost_model", "ideal") or "ideal"),
        cpu_scale=float(_meta(meta, "fsw", "cpu_scale", 1.0) or 1.0),
        overrun_clock=clock,
        tasks=tasks,
        frame=fa[:, 0].astype(np.int64),
        util_cpu=fa[:, 1],
        util_wall=fa[:, 2],
        util_target=fa[:, 3],
        lateness_us=fa[:, 4],
        skipped=fa[:, 5].astype(bool),
        safe_mode=fa[:, 6].astype(bool),
        bus=bus,
        complete=summ.complete,
        attachments=atts,
        run_status=_meta(meta, "summary", "status", None),
        run_error=_meta(meta, "summary", "error", None),
        mode=str((resolved or {}).get("run", {}).get("mode") or _meta(meta, "run", "mode", "lockstep")),
    )


def _stats(v: np.ndarray) -> dict[str, float | None]:
    if v.size == 0:
        return dict.fromkeys(STAT_KEYS)
    return {
        "min": round(float(v.min()), 3),
        "mean": round(float(v.mean()), 3),
        "p99": round(float(np.percentile(v, 99, method="higher")), 3),
        "p99_9": round(float(np.percentile(v, 99.9, method="higher")), 3),
        "max": round(float(v.max()), 3),
    }


def late_tolerance_us(run: RunData, limits: dict[str, Any]) -> float:
    """How late a minor frame may start before it counts as late (a slip of what it releases).

    Lockstep: 0, the lateness is simulated and exact. Realtime: the host wakes every frame a few µs late,
    which is no slip: 10 % of the minor frame by default ([frame] late_us in a limits file)."""
    if "late_us" in limits.get("frame", {}):
        return float(limits["frame"]["late_us"])
    return 0.0 if run.mode != "realtime" else 0.1 * run.period_us


def _rate_groups(run: RunData, tolerance_us: float = 0.0) -> dict[str, dict[str, Any]]:
    """Slips per rate group: releases of the group's tasks in frames that started late or were skipped."""
    periods = _meta(run.meta, "fsw", "task_periods_ns", {}) or {}
    groups: dict[int, list[str]] = {}
    for task, p in periods.items():
        groups.setdefault(int(p), []).append(task)
    late = run.frame[(run.lateness_us > tolerance_us) & ~run.skipped]
    skipped = run.frame[run.skipped]
    out = {}
    for p, names in sorted(groups.items()):
        # a task's release frames, from its activations (slices are continuations, not releases)
        rel: set[int] = set()
        for n in names:
            td = run.tasks.get(n)
            if td:
                rel.update(td.releases)
        n_frames = max(1, round(p / 1000 / run.period_us))
        late_rel = int(np.isin(late, np.fromiter(rel, dtype=np.int64, count=len(rel))).sum()) if rel else 0
        # a skipped frame slips the group when one of its tasks is released at that phase (tasks of a group
        # may sit at different slots: guidance and housekeeping at 1 Hz)
        phases = np.fromiter({r % n_frames for r in rel}, dtype=np.int64)
        skipped_at = skipped[np.isin(skipped % n_frames, phases)] if rel else skipped[:0]
        skipped_rel = int(skipped_at.size)
        # A release in a skipped frame is a release that did not run (the log has no activation for it): a slip
        # is a release, so it counts among the releases as well.
        releases = len(rel | {int(f) for f in skipped_at})
        out[f"{1e9 / p:g} Hz"] = {
            "period_ms": p / 1e6,
            "tasks": names,
            "releases": releases,
            "late_releases": late_rel,
            "skipped_releases": skipped_rel,
            "slips": late_rel + skipped_rel,
        }
    return out


def analysed_bounds(run: RunData) -> tuple[dict[str, float], str | None, dict[str, str]]:
    """Analysed WCRT per message (µs) for the run's scenario, why there is none (or None), and per message
    why its WCRT bounds nothing this run measured (realtime; a CPU loaded beyond the minor frames).

    From the log: its catalogue and the flight software's files (schedule, gains, missions) as they flew;
    the plant's data files come from the disk (the log does not hold them)."""
    if run.resolved is None:
        return {}, "the log has no scenario.resolved.json attachment", {}
    if "catalogue.dbc" not in run.attachments:
        return {}, "the log has no catalogue.dbc attachment", {}
    import tempfile

    from bus.schema import ConfigError
    from tools.bus_analyze import analyze_scenario
    from tools.flightfiles import from_recording, recorded_catalogue

    with tempfile.TemporaryDirectory(prefix="fswemu-budget-") as tmp:
        try:
            resolved, _ = from_recording(run.resolved, run.attachments, set(), Path(tmp))
            cat = recorded_catalogue(resolved, run.attachments, run.path)
            res = analyze_scenario(resolved, cat)
        except (ConfigError, ValueError, KeyError, OSError) as exc:
            return {}, f"the CAN response-time analysis could not run: {exc}", {}
    bounds = {name: float(m["wcrt_us"]) for name, m in res["messages"].items() if m.get("wcrt_us") is not None}
    no_bound = {name: str(m["no_bound"]) for name, m in res["messages"].items() if m.get("no_bound")}
    return bounds, None, no_bound


def report(run: RunData, limits: dict[str, Any]) -> dict[str, Any]:
    clock = run.clock
    tolerance = late_tolerance_us(run, limits)
    tasks_out: dict[str, Any] = {}
    key = {"target": "target_us", "cpu": "cpu_us", "wall": "wall_us"}[clock]
    for name, td in run.tasks.items():
        arrays = {k: np.asarray(getattr(td, k), dtype=float) for k in ("wall", "cpu", "target")}
        v = arrays[clock if clock in arrays else "cpu"]
        # Each activation against the budget of its own record: a task in two activities has two budgets, and
        # a BUD_* parameter changes it during the run.
        b = np.asarray(td.budgets, dtype=float) if len(td.budgets) == v.size else np.full(v.size, td.budget_us)
        margins = b - v
        pos = b > 0
        # budget_us and budget_range_us: over every record of the task, as summary.json (tools/runstats.py) has them
        # (the schedule's when the log has none); budget_us is the largest: with two activities "the last" would
        # be whichever ran last. budget_last_us: the one in force at the end, when it varied (a BUD_* change).
        lo = td.budget_lo_us if td.budget_lo_us is not None else (float(b.min()) if v.size else td.budget_us)
        hi = td.budget_hi_us if td.budget_hi_us is not None else (float(b.max()) if v.size else td.budget_us)
        t_out: dict[str, Any] = {
            "activations": int(v.size),
            "slices": td.slices,
            "deadline_misses": td.deadline_misses,
            "safe_mode_skipped": td.safe_skipped,
            "budget_us": hi,
            "budget_range_us": [lo, hi],
            **({"budget_last_us": td.last_budget_us if td.last_budget_us is not None else hi} if lo != hi else {}),
            "wall_us": _stats(arrays["wall"]),
            "cpu_us": _stats(arrays["cpu"]),
            **({"target_us": _stats(arrays["target"])} if clock == "target" else {}),
            # the tightest activation (budget - time); null when the task never ran
            "margin_us": round(float(margins.min()), 3) if v.size else None,
            "margin_pct": round(float((100.0 * margins[pos] / b[pos]).min()), 2) if pos.any() else None,
            "overruns": int((v > b).sum()),
            # on the onboard computer's clock, whatever the verdict clock (deterministic in lockstep)
            "target_overruns": int((arrays["target"] > b).sum()),
        }
        if v.size and b.min() != b.max():
            # the default verdicts compare each budget's activations with that budget
            t_out["per_budget"] = [
                {"budget_us": float(x), "activations": int((b == x).sum()), key: _stats(v[b == x])}
                for x in np.unique(b)
            ]
        tasks_out[name] = t_out
    util = {"target": run.util_target, "cpu": run.util_cpu, "wall": run.util_wall}[clock]
    ran = ~run.skipped
    u = util[ran]
    hist_edges = [0, 10, 20, 30, 40, 50, 60, 70, 80, 90, 100, math.inf]
    counts = np.histogram(u, bins=hist_edges)[0] if u.size else np.zeros(len(hist_edges) - 1)
    safe = run.safe_mode if run.safe_mode is not None else np.zeros(run.frame.size, dtype=bool)
    frame_out: dict[str, Any] = {
        "frames": int(run.frame.size),
        "skipped": int(run.skipped.sum()),
        "safe_mode": int(safe.sum()),  # frames run in safe mode
        "target_utilisation_max_pct": round(float(run.util_target[ran].max()), 3) if ran.any() else None,
        "late": int(((run.lateness_us > tolerance) & ran).sum()),
        "late_tolerance_us": tolerance,
        "utilisation_pct": {
            "mean": round(float(u.mean()), 3) if u.size else None,
            "p99": round(float(np.percentile(u, 99, method="higher")), 3) if u.size else None,
            "max": round(float(u.max()), 3) if u.size else None,
        },
        "histogram": {
            (f"{lo}-{hi}%" if math.isfinite(hi) else f">{lo}%"): int(c)
            for lo, hi, c in zip(hist_edges[:-1], hist_edges[1:], counts, strict=True)
        },
    }
    if u.size:
        i = int(np.argmax(util * ran))
        k = int(run.frame[i])
        ran_in = []
        for name, td in run.tasks.items():
            arr = {"target": td.target, "cpu": td.cpu, "wall": td.wall}[clock]
            for j, f in enumerate(td.frame):
                if f == k:
                    bj = td.budgets[j] if len(td.budgets) == len(td.frame) else td.budget_us
                    ran_in.append({"task": name, "exec_us": arr[j], "budget_us": bj})
        frame_out["worst"] = {
            "frame": k,
            "t_s": round(k * run.period_us / 1e6, 6),
            "slot": k % run.slots,
            "utilisation_pct": round(float(util[i]), 3),
            "activations": ran_in,
        }
    bounds, analysis_error, no_bound = analysed_bounds(run)
    msgs_out: dict[str, Any] = {}
    for name, m in sorted((run.bus.get("messages") or {}).items()):
        lat = m.get("latency_us", {})
        msgs_out[name] = {
            "frames": m.get("frames"),
            "latency_us": lat,
            "wcrt_us": bounds.get(name),
            # why the analysed WCRT is no bound for this run (it is then not checked), or null
            "wcrt_not_applied": no_bound.get(name) or (analysis_error if name not in bounds else None),
        }
    verdicts, not_checked = _verdicts(run, tasks_out, frame_out, msgs_out, limits)
    return {
        "file": str(run.path),
        "complete": run.complete,
        "run_status": run.run_status,
        "run_error": run.run_error,
        "message_analysis_error": analysis_error,  # why no message has an analysed WCRT, or null
        "clock": clock,
        "emulated": clock == "target",
        "cost_model": run.cost_model,
        "cpu_scale": run.cpu_scale,
        "minor_frame_us": run.period_us,
        "tasks": tasks_out,
        "frame": frame_out,
        "rate_groups": _rate_groups(run, tolerance),
        "bus": {"load_pct": run.bus.get("load_pct"), "frames": run.bus.get("frames")},
        "messages": msgs_out,
        "verdicts": verdicts,
        "not_checked": not_checked,  # limits that could not be checked on this run, each with the reason
        "passed": all(v["passed"] for v in verdicts),
    }


def load_limits(
    path: Path | None, tasks: set[str], messages: set[str], where_msgs: str = "measured by the hub"
) -> dict[str, Any]:
    """The limits file, checked against the run's tasks and messages (``where_msgs``: where those come from)."""
    if path is None:
        return {}
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise BudgetError(f"{path}: limits file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise BudgetError(f"{path}: not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:
        raise BudgetError(f"{path}: not a UTF-8 text file (byte {exc.start}): a limits file is TOML") from None
    except OSError as exc:
        raise BudgetError(f"{path}: cannot read the limits file: {exc.strerror or exc}") from None
    for key in raw:
        if key not in ("tasks", "messages", "frame", "bus"):
            raise BudgetError(f"{path}: unknown table [{key}] (known: tasks, messages, frame, bus)")

    def number(where: str, v: Any) -> float:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
            raise BudgetError(f"{path}: {where} = {v!r} must be a non-negative number")
        return float(v)

    for key in ("tasks", "messages", "frame", "bus"):
        if key in raw and not isinstance(raw[key], dict):
            raise BudgetError(f"{path}: {key} = {raw[key]!r} must be a table ([{key}...])")
    out: dict[str, Any] = {"tasks": {}, "messages": {}, "frame": {}, "bus": {}}
    for name, tab in raw.get("tasks", {}).items():
        if name not in tasks:
            raise BudgetError(f"{path}: [tasks.{name}]: no such task in the run (tasks: {', '.join(sorted(tasks))})")
        if not isinstance(tab, dict):
            raise BudgetError(f"{path}: [tasks.{name}] must be a table")
        for k, v in tab.items():
            if k not in TASK_LIMITS:
                raise BudgetError(f"{path}: [tasks.{name}] {k}: unknown limit (known: {', '.join(TASK_LIMITS)})")
            out["tasks"].setdefault(name, {})[k] = number(f"[tasks.{name}] {k}", v)
    for name, tab in raw.get("messages", {}).items():
        if name not in messages:
            raise BudgetError(f"{path}: [messages.{name}]: no such message on the bus of this run ({where_msgs})")
        if not isinstance(tab, dict) or set(tab) - {"latency_us"}:
            raise BudgetError(f"{path}: [messages.{name}]: the one limit is latency_us")
        out["messages"][name] = {"latency_us": number(f"[messages.{name}] latency_us", tab.get("latency_us"))}
    fr = raw.get("frame", {})
    if set(fr) - {"utilisation_pct", "late_us"}:
        raise BudgetError(f"{path}: [frame]: the limits are utilisation_pct and late_us")
    for k in ("utilisation_pct", "late_us"):
        if k in fr:
            out["frame"][k] = number(f"[frame] {k}", fr[k])
    bus = raw.get("bus", {})
    if set(bus) - {"load_pct"}:
        raise BudgetError(f"{path}: [bus]: the one limit is load_pct")
    if "load_pct" in bus:
        out["bus"]["load_pct"] = number("[bus] load_pct", bus["load_pct"])
    return out


def _verdicts(
    run: RunData, tasks: dict[str, Any], frame: dict[str, Any], msgs: dict[str, Any], limits: dict[str, Any]
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The verdicts checked, and those that could not be (each with the reason: no pass, no failure)."""
    clock = run.clock
    key = {"target": "target_us", "cpu": "cpu_us", "wall": "wall_us"}[clock]
    # In lockstep with the ideal or the table cost model the onboard computer's clock is simulated and
    # deterministic (ideal: it takes no time, but an injected overrun takes its time): what it shows happened
    # on the target. The measured model scales this host's CPU time: host noise, so no default gate there.
    onboard = run.mode != "realtime" and run.cost_model != "measured"
    out: list[dict[str, Any]] = []
    skipped: list[dict[str, Any]] = []

    def add(kind: str, name: str, limit: str, value: float | None, bound: float, le: bool, source: str) -> None:
        passed = value is not None and (value <= bound if le else value >= bound)
        out.append(
            {
                "kind": kind,
                "name": name,
                "limit": limit,
                "value": value,
                "bound": bound,
                "op": "<=" if le else ">=",
                "passed": bool(passed),
                "source": source,
            }
        )

    def not_checked(kind: str, name: str, limit: str, bound: float | None, source: str, reason: str) -> None:
        skipped.append(
            {"kind": kind, "name": name, "limit": limit, "bound": bound, "source": source, "reason": reason}
        )

    user_t = limits.get("tasks", {})
    for name, t in tasks.items():
        user = dict(user_t.get(name, {}))
        # target_overruns and deadline_misses are the onboard computer's facts: a limits file replaces each
        # only by naming it
        lim = {k: v for k, v in user.items() if k not in ONBOARD_LIMITS}
        src = "limits file" if lim else "schedule budget"
        if not lim:
            # On the emulated computer times are deterministic: the worst case must fit. Measured on this
            # host (no real-time OS, other processes on the cores) the rare spike is the host's, not the
            # task's: p99 must fit; max and overruns are reported, and a limits file can demand them.
            lim = {"max_us": t["budget_us"], "overruns": 0.0} if clock == "target" else {"p99_us": t["budget_us"]}
        onboard_src = {}
        if onboard:
            if clock != "target":
                onboard_src["target_overruns"] = "onboard computer (lockstep)"
            onboard_src["deadline_misses"] = "onboard computer (lockstep)"
        for k in ONBOARD_LIMITS:
            if k in user:
                onboard_src[k] = "limits file"
        checks = [(k, bound, src) for k, bound in lim.items()]
        checks += [(k, user.get(k, 0.0), s) for k, s in onboard_src.items()]
        if t["activations"] == 0:
            for k, bound, s in checks:
                not_checked("task", name, k, bound, s, "no activations in the run")
            continue
        st = t[key]
        for k, bound, s in checks:
            if k in ("p99_us", "max_us") and s == "schedule budget" and "per_budget" in t:
                # a task whose budget varies (two activities, a BUD_* change): each budget's activations
                for g in t["per_budget"]:
                    stat = g[key]["p99" if k == "p99_us" else "max"]
                    add("task", f"{name} (budget {g['budget_us']:g} µs)", k, stat, g["budget_us"], True, s)
            elif k == "p99_us":
                add("task", name, k, st["p99"], bound, True, s)
            elif k == "max_us":
                add("task", name, k, st["max"], bound, True, s)
            elif k == "margin_pct":
                if t["margin_pct"] is None:  # a margin is a share of the budget: none to take of 0 µs
                    not_checked("task", name, k, bound, s, "its budget is 0 µs")
                else:
                    add("task", name, k, t["margin_pct"], bound, False, s)
            elif k in ("overruns", "target_overruns", "deadline_misses"):
                add("task", name, k, float(t[k]), bound, True, s)
    fl = limits.get("frame", {})
    bound = fl.get("utilisation_pct", float(run.schedule.get("max_utilisation_pct", 100.0)))
    # the same reasoning as the tasks' defaults
    stat = "max" if "utilisation_pct" in fl or clock == "target" else "p99"
    util_limit = "utilisation_pct" if stat == "max" else "utilisation_pct (p99)"
    util_src = "limits file" if "utilisation_pct" in fl else "schedule"
    # No utilisation when no frame ran: "None not <= 100" would fail the run for what it does not show
    no_frames = "no minor-frame records in the log (/fsw/frame)" if not frame["frames"] else None
    if frame["utilisation_pct"][stat] is None:
        not_checked("frame", "minor frame", util_limit, bound, util_src, no_frames or "no minor frame ran")
    else:
        add("frame", "minor frame", util_limit, frame["utilisation_pct"][stat], bound, True, util_src)
    if onboard:
        src = "onboard computer (lockstep)"
        if clock != "target" and frame["target_utilisation_max_pct"] is not None:
            add("frame", "minor frame", "target_utilisation_pct", frame["target_utilisation_max_pct"], bound, True, src)
        for limit in ("skipped", "safe_mode"):
            if no_frames:
                not_checked("frame", "minor frame", limit, 0.0, src, no_frames)
            else:
                add("frame", "minor frame", limit, float(frame[limit]), 0.0, True, src)
    # the run itself: a gate must not pass a run that crashed or failed on the strength of what it did log
    out.append(_run_verdict("log", "complete", run.complete, "the log is unfinished (the run crashed)"))
    out.append(
        _run_verdict("status", "ok", run.run_status != "failed", f"the run failed: {run.run_error or 'no reason'}")
    )
    # the bus: above 100 % it cannot carry the traffic at all (queues grow for the whole run); a design rule
    # (50-70 % on most projects) goes in the limits file
    load = run.bus.get("load_pct")
    bus_limit = limits.get("bus", {}).get("load_pct")
    if load is not None or bus_limit is not None:
        src = "limits file" if bus_limit is not None else "bus capacity"
        add("bus", "load", "load_pct", load, 100.0 if bus_limit is None else bus_limit, True, src)
    user_m = limits.get("messages", {})
    for name, m in msgs.items():
        if name in user_m:
            b = user_m[name]["latency_us"]
            add("message", name, "latency_us", m["latency_us"].get("max"), b, True, "limits file")
        elif m.get("wcrt_not_applied"):
            # the analysis says its WCRT is no bound here: failing the run on it would be a false alarm, passing
            # it a false assurance
            not_checked("message", name, "latency_us", m.get("wcrt_us"), "analysed WCRT", m["wcrt_not_applied"])
        elif m.get("wcrt_us") is not None:
            add("message", name, "latency_us", m["latency_us"].get("max"), m["wcrt_us"], True, "analysed WCRT")
    for name in sorted(set(user_m) - set(msgs)):
        # a limit on a message of the catalogue whose latency the log does not give (an unfinished log has no
        # summary; a message the run never sent)
        why = "no latency measured: the log is unfinished" if not run.complete else "no latency measured in the run"
        not_checked("message", name, "latency_us", user_m[name]["latency_us"], "limits file", why)
    return out, skipped


def _run_verdict(name: str, limit: str, passed: bool, why: str) -> dict[str, Any]:
    return {
        "kind": "run",
        "name": name,
        "limit": limit,
        "value": None,
        "bound": None,
        "op": "",
        "passed": bool(passed),
        "source": "the log",
        "text": None if passed else why,
    }


def _failure_text(v: dict[str, Any]) -> str:
    if v.get("text"):
        return f"{v['kind']} {v['name']}: {v['text']}"
    return f"{v['kind']} {v['name']}: {v['limit']} = {v['value']} not {v['op']} {v['bound']} ({v['source']})"


def junit_xml(rep: dict[str, Any]) -> str:
    cases = []
    fails = 0
    for v in rep["verdicts"]:
        name = f"{v['kind']}.{v['name']}.{v['limit']}"
        body = ""
        if not v["passed"]:
            fails += 1
            msg = _failure_text(v)
            body = f'<failure message={quoteattr(msg)} type="budget">{escape(msg)}</failure>'
        cases.append(f'  <testcase classname="fswemu.budget.{v["kind"]}" name={quoteattr(name)}>{body}</testcase>')
    skipped = rep.get("not_checked", [])
    for v in skipped:
        # neither passed nor failed: JUnit's skipped, with the reason
        name = f"{v['kind']}.{v['name']}.{v['limit']}"
        msg = f"not checked: {v['reason']}"
        cases.append(
            f'  <testcase classname="fswemu.budget.{v["kind"]}" name={quoteattr(name)}>'
            f"<skipped message={quoteattr(msg)}/></testcase>"
        )
    head = (
        f'<?xml version="1.0" encoding="UTF-8"?>\n<testsuite name="fswemu budget" tests="{len(cases)}" '
        f'failures="{fails}" errors="0" skipped="{len(skipped)}">'
    )
    return "\n".join([head, *cases, "</testsuite>"]) + "\n"


def _text(rep: dict[str, Any]) -> str:
    clk = rep["clock"]
    emu = (
        f"emulated onboard computer: cost model {rep['cost_model']}, cpu_scale {rep['cpu_scale']:g}"
        if rep["emulated"]
        else f"this host ({clk} time)"
    )
    states = [] if rep["complete"] else ["UNFINISHED log: the run crashed"]
    if rep["run_status"] == "failed":
        states.append("the run FAILED")
    state = f" ({'; '.join(states)})" if states else ""
    lines = [f"{rep['file']}{state}: timing budget on {emu}; minor frame {rep['minor_frame_us']:g} µs"]
    key = {"target": "target_us", "cpu": "cpu_us", "wall": "wall_us"}[clk]
    lines.append(
        f"  {'task':<14}{'activ.':>8}{'budget':>9}{'mean':>9}{'p99':>9}{'p99.9':>9}{'max':>9}{'margin':>9}"
        f"{'overruns':>9}   (µs, {clk})"
    )
    def f(x: float | None) -> str:
        return f"{x:9.1f}" if x is not None else f"{'-':>9}"

    varying = []
    for name, t in rep["tasks"].items():
        s = t[key]
        lo, hi = t.get("budget_range_us") or (t["budget_us"], t["budget_us"])
        if t["activations"] == 0:
            lines.append(f"  {name:<14}{0:>8}{t['budget_us']:>9.0f}   no activations in the run")
            continue
        lines.append(
            f"  {name:<14}{t['activations']:>8}{t['budget_us']:>9.0f}{f(s['mean'])}{f(s['p99'])}{f(s['p99_9'])}"
            f"{f(s['max'])}{f(t['margin_us'])}{t['overruns']:>9}"
            + ("  *" if lo != hi else "")
        )
        if lo != hi:
            varying.append(f"{name} {lo:g}-{hi:g} µs")
    if varying:
        lines.append(
            f"  * budget varies between activations ({'; '.join(varying)}): the largest shown, each activation "
            "checked against its own"
        )
    fr = rep["frame"]
    u = fr["utilisation_pct"]
    lines.append(
        f"  minor frames: {fr['frames']} ({fr['skipped']} skipped, {fr['late']} started late"
        + (f" by more than {fr['late_tolerance_us']:g} µs" if fr["late_tolerance_us"] else "")
        + "); utilisation mean "
        f"{u['mean']} %, p99 {u['p99']} %, max {u['max']} %"
    )
    if "worst" in fr:
        w = fr["worst"]
        ran = ", ".join(f"{a['task']} {a['exec_us']:.0f} µs" for a in w["activations"])
        lines.append(
            f"  worst frame {w['frame']} (t = {w['t_s']:g} s, slot {w['slot']}): {w['utilisation_pct']} %: {ran}"
        )
    for g, r in rep["rate_groups"].items():
        lines.append(f"  rate group {g} ({', '.join(r['tasks'])}): {r['releases']} releases, {r['slips']} slips")
    bus = rep["bus"]
    if bus.get("load_pct") is not None:
        lines.append(f"  bus: {bus['frames']} frames, load {bus['load_pct']:.2f} %")
    if rep["message_analysis_error"]:
        lines.append(f"    no message latency is checked against an analysed WCRT: {rep['message_analysis_error']}")
    for name, m in rep["messages"].items():
        lat = m["latency_us"]
        b = f"{m['wcrt_us']:.0f}" if m.get("wcrt_us") is not None else "-"
        if m.get("wcrt_us") is not None and m.get("wcrt_not_applied"):
            b += " (no bound here)"
        lines.append(
            f"    {name:<16} latency µs min {lat.get('min')}  p99 {lat.get('p99')}  max {lat.get('max')}  WCRT {b}"
        )
    failed = [v for v in rep["verdicts"] if not v["passed"]]
    skipped = rep.get("not_checked", [])
    lines.append(
        f"  verdicts: {len(rep['verdicts']) - len(failed)} of {len(rep['verdicts'])} pass"
        + (f", {len(skipped)} not checked" if skipped else "")
        + ("" if not failed else "; FAILED:")
    )
    for v in failed:
        lines.append(f"    {_failure_text(v)}")
    # one line per reason: a realtime run leaves every message's WCRT unchecked for the same one
    groups: dict[tuple[str, str, str], list[str]] = {}
    for v in skipped:
        groups.setdefault((v["kind"], f"{v['limit']} ({v['source']})", v["reason"]), []).append(v["name"])
    for (kind, limit, reason), names in groups.items():
        lines.append(f"    not checked: {kind} {', '.join(names)}: {limit}: {reason}")
    return "\n".join(lines)


def _pngs(run: RunData, rep: dict[str, Any], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    clk = rep["clock"]
    util = {"target": run.util_target, "cpu": run.util_cpu, "wall": run.util_wall}[clk]
    ran = ~run.skipped
    slot = run.frame[ran] % run.slots
    u = util[ran]
    mean = np.bincount(slot, weights=u, minlength=run.slots) / np.maximum(1, np.bincount(slot, minlength=run.slots))
    mx = np.zeros(run.slots)
    np.maximum.at(mx, slot, u)
    fig, ax = plt.subplots(figsize=(12, 4))
    ax.plot(np.arange(run.slots), mx, lw=0.8, label="max")
    ax.plot(np.arange(run.slots), mean, lw=0.8, label="mean")
    ax.axhline(100.0, color="k", lw=0.8, ls="--")
    ax.set_xlabel("slot (minor frame within the major frame)")
    ax.set_ylabel(f"utilisation (% of the minor frame, {clk})")
    ax.set_title(f"{run.path.name}: utilisation per slot across the major frame")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    p1 = out / "utilisation_per_slot.png"
    fig.savefig(p1, dpi=120)
    plt.close(fig)
    names = list(run.tasks)
    fig, axes = plt.subplots(len(names), 1, figsize=(9, 2.2 * len(names)), squeeze=False)
    for ax, name in zip(axes[:, 0], names, strict=True):
        td = run.tasks[name]
        v = np.asarray({"target": td.target, "cpu": td.cpu, "wall": td.wall}[clk], dtype=float)
        if v.size:
            ax.hist(v, bins=80, log=True)
        for i, b in enumerate(sorted(set(td.budgets) or {td.budget_us})):
            ax.axvline(b, color="r", lw=1.0, label="budget" if i == 0 else None)
        ax.set_title(f"{name}: execution time ({clk}, µs)", fontsize=9)
        ax.legend(fontsize=8)
    fig.tight_layout()
    p2 = out / "execution_time_histograms.png"
    fig.savefig(p2, dpi=110)
    plt.close(fig)
    return [p1, p2]


def message_names(run: RunData) -> tuple[set[str], str]:
    """The messages a limits file may name, and where they come from.

    The hub's measurements (summary metadata) when the log has them; an unfinished log has no summary, so
    the catalogue the run flew (its attachment): its limits are then reported as not checked, and the log's
    unfinished state fails the verdict, rather than the limits file being called wrong."""
    measured = set((run.bus.get("messages") or {}).keys())
    if measured or run.complete or "catalogue.dbc" not in run.attachments:
        return measured, "measured by the hub"
    from bus.catalogue import CatalogueError, load_catalogue

    try:
        dbc = run.path.with_name(f"{run.path.name}:catalogue.dbc")  # errors name the attachment
        cat = load_catalogue(dbc, text=run.attachments["catalogue.dbc"])
    except CatalogueError:
        return measured, "measured by the hub"
    return {m.name for m in cat.messages}, "in the log's catalogue"


def main_budget(mcap: str, limits: str | None, junit: str | None, as_json: bool, png: str | None) -> int:
    t0 = time.perf_counter()
    try:
        run = load_run(Path(mcap))
        msgs, where = message_names(run)
        lim = load_limits(Path(limits) if limits else None, set(run.tasks), msgs, where)
        rep = report(run, lim)
    except BudgetError as exc:
        print(f"fswemu budget: {exc}", file=sys.stderr)
        return 2
    if junit:
        Path(junit).write_text(junit_xml(rep))
    if png:
        rep["png"] = [str(p) for p in _pngs(run, rep, Path(png))]
    rep["elapsed_s"] = round(time.perf_counter() - t0, 3)
    if as_json:
        print(json.dumps(rep, indent=2))
    else:
        print(_text(rep))
    return 0 if rep["passed"] else 1
