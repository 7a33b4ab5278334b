"""Timing and bus statistics of a run, accumulated record by record.

The logger feeds it live (from the binary telemetry) and ``fswemu info`` feeds it from a run.mcap,
so summary.json and ``fswemu info`` report the same numbers the same way.
"""

from __future__ import annotations

from array import array
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bus.telemetry import (
    ACT_DEADLINE_MISSED,
    ACT_MORE,
    ACT_OVERRUN,
    ACT_SAFE_SKIPPED,
    ACT_SLICE,
    ACT_TARGET_OVERRUN,
    FRM_OVERRUN,
    FRM_SKIPPED,
    FRM_TARGET_OVERRUN,
)


def _pcts(
    values: array, scale: float, keys: tuple[str, ...] = ("min", "mean", "p99", "max")
) -> dict[str, float | None]:
    if len(values) == 0:
        return dict.fromkeys(keys)
    a = np.frombuffer(values, dtype=np.int64).astype(float) * scale
    out: dict[str, float | None] = {}
    for k in keys:
        if k == "min":
            v = a.min()
        elif k == "max":
            v = a.max()
        elif k == "mean":
            v = a.mean()
        else:
            v = np.percentile(a, float(k[1:].replace("_", ".")), method="higher")
        out[k] = round(float(v), 3)
    return out


@dataclass
class TaskStats:
    budget_ns: int = 0  # the last record's (safe-mode-skipped ones included): what a PARAM_SET left in force
    budget_lo_ns: int = 0  # and the range over the run: a task in two activities, or a budget changed from the ground
    budget_hi_ns: int = 0
    records: int = 0  # activations and safe-mode-skipped ones: a budget of 0 is a budget
    activations: int = 0
    overruns: int = 0
    target_overruns: int = 0
    safe_skipped: int = 0
    slices: int = 0  # continuation slices (resumable activities); counted in activations too
    jobs: int = 0  # jobs finished (resumable): activations that did not ask for more
    deadline_misses: int = 0
    wall: array = field(default_factory=lambda: array("q"))
    cpu: array = field(default_factory=lambda: array("q"))
    target: array = field(default_factory=lambda: array("q"))


@dataclass
class MessageStats:
    frames: int = 0
    latency: array = field(default_factory=lambda: array("q"))


class RunStats:
    def __init__(self) -> None:
        self.tasks: dict[str, TaskStats] = {}
        self.frames_run = 0
        self.frames_skipped = 0
        self.frame_overruns = 0
        self.lateness = array("q")
        self.input_latency = array("q")
        self.frame_wall = array("q")
        self.frame_cpu = array("q")
        self.frame_target = array("q")
        self.target_frame_overruns = 0
        self.last_frame = -1
        self.period_ns = 0
        self.bus_frames = 0
        self.bus_busy_ns = 0
        self.bus_first_ns: int | None = None
        self.bus_last_ns = 0
        self.messages: dict[str, MessageStats] = {}
        self.events: dict[str, int] = {}
        self.counters: dict[str, int] = {}
        self.overrun_clock = "cpu"

    def task(self, name: str) -> TaskStats:
        t = self.tasks.get(name)
        if t is None:
            t = self.tasks[name] = TaskStats()
        return t

    def add_activation(
        self, name: str, wall_ns: int, cpu_ns: int, budget_ns: int, flags: int, target_ns: int = 0
    ) -> None:
        t = self.task(name)
        if not t.records:
            t.budget_lo_ns = t.budget_hi_ns = budget_ns
        else:
            t.budget_lo_ns = min(t.budget_lo_ns, budget_ns)
            t.budget_hi_ns = max(t.budget_hi_ns, budget_ns)
        t.records += 1
        t.budget_ns = budget_ns
        if flags & ACT_SAFE_SKIPPED:
            t.safe_skipped += 1
            return
        t.activations += 1
        if flags & ACT_SLICE:
            t.slices += 1
        if flags & ACT_DEADLINE_MISSED:
            t.deadline_misses += 1
        if not flags & ACT_MORE:
            t.jobs += 1
        t.wall.append(wall_ns)
        t.cpu.append(cpu_ns)
        t.target.append(target_ns)
        if flags & ACT_OVERRUN:
            t.overruns += 1
        if flags & ACT_TARGET_OVERRUN:
            t.target_overruns += 1

    def add_frame(
        self,
        frame: int,
        t_sched: int,
        t_start: int,
        t_ready: int,
        wall_ns: int,
        cpu_ns: int,
        flags: int,
        target_ns: int = 0,
    ) -> None:
        if frame > self.last_frame:
            self.last_frame = frame
        if flags & FRM_SKIPPED:
            self.frames_skipped += 1
            return
        self.frames_run += 1
        self.lateness.append(t_start - t_sched)
        self.input_latency.append(t_ready - t_sched)
        self.frame_wall.append(wall_ns)
        self.frame_cpu.append(cpu_ns)
        self.frame_target.append(target_ns)
        if flags & FRM_OVERRUN:
            self.frame_overruns += 1
        if flags & FRM_TARGET_OVERRUN:
            self.target_frame_overruns += 1

    def add_bus_frame(self, message: str | None, t_ns: int, tq_ns: int, duration_ns: int) -> None:
        self.bus_frames += 1
        self.bus_busy_ns += duration_ns
        if self.bus_first_ns is None:
            self.bus_first_ns = tq_ns
        if t_ns > self.bus_last_ns:
            self.bus_last_ns = t_ns
        name = message or "<unknown>"
        m = self.messages.get(name)
        if m is None:
            m = self.messages[name] = MessageStats()
        m.frames += 1
        m.latency.append(t_ns - tq_ns)

    def add_event(self, name: str) -> None:
        self.events[name] = self.events.get(name, 0) + 1

    def sim_time_ns(self) -> int:
        return (self.last_frame + 1) * self.period_ns if self.last_frame >= 0 else 0

    def summary(self) -> dict[str, Any]:
        span = self.sim_time_ns()
        tasks = {}
        for name, t in self.tasks.items():
            tasks[name] = {
                "activations": t.activations,
                # The largest, as ``fswemu budget`` reports it: with two activities "the last" would be whichever
                # ran last. Each activation's overrun is still against its own budget (the executive's flag).
                "budget_us": (t.budget_hi_ns if t.records else t.budget_ns) / 1000,  # the schedule's: never ran
                "exec_us": _pcts(t.wall, 1e-3),
                "cpu_us": _pcts(t.cpu, 1e-3),
                "overruns": t.overruns,
                "target_us": _pcts(t.target, 1e-3),
                "target_overruns": t.target_overruns,
                "safe_mode_skipped": t.safe_skipped,
            }
            if t.slices or t.deadline_misses or t.jobs != t.activations:
                # A resumable activity: every slice above is one activation; these say how the jobs went.
                tasks[name].update({"slices": t.slices, "jobs_completed": t.jobs, "deadline_misses": t.deadline_misses})
            if t.budget_lo_ns != t.budget_hi_ns:
                tasks[name]["budget_range_us"] = [t.budget_lo_ns / 1000, t.budget_hi_ns / 1000]
                tasks[name]["budget_last_us"] = t.budget_ns / 1000  # in force at the end (a BUD_* change)
        util = array("q", self.frame_cpu if self.overrun_clock == "cpu" else self.frame_wall)
        period = self.period_ns or 1
        return {
            "frames": self.frames_run,
            "frames_skipped": self.frames_skipped,
            "sim_time_s": span / 1e9,
            "tasks": tasks,
            "frame_start_lateness_us": _pcts(self.lateness, 1e-3, ("p50", "p99", "max")),
            "input_latency_us": _pcts(self.input_latency, 1e-3, ("p50", "p99", "max")),
            "frame_utilisation_pct": _pcts(util, 100.0 / period, ("mean", "p99", "max")),
            "target_frame_utilisation_pct": _pcts(self.frame_target, 100.0 / period, ("mean", "p99", "max")),
            "bus": {
                "frames": self.bus_frames,
                "load_pct": round(100.0 * self.bus_busy_ns / span, 3) if span else 0.0,
                "messages": {
                    name: {"frames": m.frames, "latency_us": _pcts(m.latency, 1e-3, ("min", "p99", "max"))}
                    for name, m in sorted(self.messages.items())
                },
            },
            "events": dict(sorted(self.events.items())),
        }
