"""The flight software's configuration: the [executive] section, [[inject]] entries, and assembly.

``build_flight_software`` turns a resolved scenario into a schedule, tasks and executive settings,
validating all of it; ``fswemu run`` calls it before starting any process, so a bad scenario
fails at once with a message naming the file and key.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bus.catalogue import Catalogue
from bus.faults import Fault, FaultError, parse_fault
from bus.schema import ConfigError, Field, validate_section
from flight_sw.apps.registry import TASK_NAMES, build_tasks
from flight_sw.executive.executive import (
    CostModel,
    ExecutiveConfig,
    Injection,
    frames_for,
    ideal_cpu,
    measured_cost,
    table_cost,
)
from flight_sw.executive.inputs import MonitorConfig
from flight_sw.executive.lateness import POLICIES, LatenessPolicy
from flight_sw.executive.schedule import Schedule, load_schedule
from flight_sw.executive.task import Task

COST_MODELS = ("auto", "ideal", "table", "measured")
EXECUTIVE_SECTION = {
    "schedule": Field("str", "../schedules/lateral.toml", doc="schedule table, relative to the scenario file"),
    "lateness_policy": Field("str", "catch_up", choices=POLICIES, doc="what to do when a frame starts late"),
    "max_catch_up": Field("int", 5, minimum=1, doc="catch_up: frames run back to back at one wake-up"),
    "skip_after_slots": Field(
        "int", 0, minimum=0, doc="catch_up: behind by more than this, skip (0: half a major frame)"
    ),
    "overrun_clock": Field(
        "str",
        "auto",
        choices=("auto", "cpu", "wall"),
        doc="time compared with budgets; auto = cpu in lockstep, wall in realtime",
    ),
    "safe_mode_exit_after": Field("int", 0, minimum=0, doc="on-time frames that end safe mode (0: latched)"),
    "sched_fifo": Field("bool", False, doc="realtime: run the executive under SCHED_FIFO if permitted"),
    "spin_us": Field(
        "float",
        200.0,
        minimum=0.0,
        doc="realtime: busy-wait this long before each deadline (the OS wakes a sleeper tens of µs late)",
    ),
    "telemetry_flush_ms": Field("float", 100.0, minimum=0.0, doc="simulation time between log flushes"),
    "cost_model": Field(
        "str",
        "auto",
        choices=COST_MODELS,
        doc="lockstep: the onboard computer's execution times. ideal: none; table: the schedule's cost_us "
        "(+ cost_per_unit_us x work) x cpu_scale, deterministic; measured: this host's CPU time x cpu_scale, "
        "not reproducible; auto: ideal at cpu_scale = 1, else table (every activity needs cost_us)",
    ),
    "cpu_scale": Field(
        "float", 1.0, minimum=0.0, doc="lockstep: the onboard computer is this many times slower (0.5: twice as fast)"
    ),
}
BUS_NODES = ("fsw", "plant")  # the bus nodes a run has (bus_off targets)
MONITOR_SECTION = {
    "full_scale_invalid": Field(
        "bool", True, doc="refuse a plant signal at its raw minimum or maximum (saturated, or not available: NaN)"
    ),
    "range": Field("table", {}, doc='plausibility limits: "MSG.signal" = [lo, hi]; a value outside is refused'),
    "max_step": Field("table", {}, doc='"MSG.signal" = largest believable change between two frames'),
    "frozen_frames": Field("table", {}, doc='"MSG" = N: N payloads in a row unchanged (counter aside) = stuck'),
    "max_sync_gap": Field(
        "int", 500, minimum=1, doc="lockstep: a SYNC up to this many ticks ahead is believed if its counter agrees"
    ),
    "stall_warn_s": Field("float", 2.0, minimum=0.0, doc="lockstep: wall seconds of plant silence reported as a stall"),
    "stall_timeout_s": Field("float", 60.0, minimum=0.0, doc="lockstep: wall seconds of silence that end the run"),
    "sync_timeout_ms": Field("float", 50.0, minimum=0.0, doc="realtime: no SYNC for this long is a SYNC timeout"),
}


@dataclass(frozen=True)
class FlightSoftware:
    schedule: Schedule
    tasks: dict[str, Task]
    config: ExecutiveConfig
    injections: tuple[Injection, ...]
    sched_fifo: bool
    spin_ns: int
    cost_model_name: str = "ideal"  # resolved: ideal, table or measured (realtime: the host's wall time)
    cpu_scale: float = 1.0
    faults: tuple[Fault, ...] = ()  # every [[inject]] entry, validated (each applied by its owner)

    @property
    def cost_model(self) -> CostModel:
        """The lockstep cost model (realtime uses the host's wall time whatever this says)."""
        if self.cost_model_name == "table":
            return table_cost(self.cpu_scale)
        if self.cost_model_name == "measured":
            return measured_cost(self.cpu_scale)
        return ideal_cpu

    @property
    def consumed_messages(self) -> frozenset[str]:
        """Catalogue messages some scheduled task reads."""
        return frozenset(i.signal.split(".", 1)[0] for t in self.tasks.values() for i in t.inputs)

    def hello(self, task_names: list[str], mode: str) -> dict[str, Any]:
        """What the flight software tells the logger at start (REC_HELLO): the log's 'fsw' metadata."""
        return {
            "source": "fsw",
            "tasks": task_names,
            "mode": mode,
            "minor_period_ns": self.schedule.minor_period_ns,
            "overrun_clock": self.config.overrun_clock,
            "lateness_policy": self.config.policy.kind,
            # target-CPU emulation: the onboard computer's times come from this model (lockstep)
            "cost_model": self.cost_model_name if mode == "lockstep" else "host",
            "cpu_scale": self.cpu_scale,
            "budgets_ns": {t: self.schedule.budget_ns(t) for t in task_names},
            "task_periods_ns": {t: self.schedule.task_period_ns(t) for t in task_names},
            "task_config": {name: t.describe() for name, t in self.tasks.items()},
        }

    def task_summaries(self) -> dict[str, dict[str, Any]]:
        """End-of-run results of the tasks that keep some (``summary()``), e.g. guidance's PSG statistics."""
        out = {}
        for name, task in self.tasks.items():
            summary = getattr(task, "summary", None)
            if callable(summary):
                out[name] = summary()
        return out


def build_flight_software(resolved: dict[str, Any], catalogue: Catalogue) -> FlightSoftware:
    base = Path(resolved["scenario"]["dir"])
    ex = validate_section(resolved.get("executive", {}), EXECUTIVE_SECTION, "[executive]")
    schedule = load_schedule(base / ex["schedule"], TASK_NAMES)
    tasks = build_tasks(schedule.tasks, resolved, base, schedule)
    for t in tasks.values():
        for o in t.outputs:
            catalogue.message(o.message)
        for i in t.inputs:
            catalogue.signal(i.signal)
    mode = resolved["run"]["mode"]
    clock = ex["overrun_clock"]
    if clock == "auto":
        clock = "cpu" if mode == "lockstep" else "wall"
    skip_after = ex["skip_after_slots"] or max(1, schedule.slots_per_major // 2)
    faults = scenario_faults(resolved, catalogue, list(tasks))
    mon = validate_section(resolved.get("monitor", {}), MONITOR_SECTION, "[monitor]")
    injections = [overrun_injection(f, schedule.minor_period_ns) for f in faults if f.kind == "overrun"]
    cfg = ExecutiveConfig(
        monitor=build_monitor(resolved.get("monitor", {}), catalogue),
        max_sync_gap=int(mon["max_sync_gap"]),
        stall_warn_s=float(mon["stall_warn_s"]),
        stall_timeout_s=float(mon["stall_timeout_s"]),
        sync_timeout_ns=round(mon["sync_timeout_ms"] * 1e6),
        mode=mode,
        n_frames=int(resolved["run"]["n_ticks"]),
        policy=LatenessPolicy(ex["lateness_policy"], ex["max_catch_up"], skip_after),
        overrun_clock=clock,
        safe_mode_exit_after=ex["safe_mode_exit_after"],
        telemetry_flush_ns=round(ex["telemetry_flush_ms"] * 1e6),
        counters_every_ns=schedule.major_frame_ns,
    )
    cost_name = resolve_cost_model(ex["cost_model"], ex["cpu_scale"], schedule, mode)
    return FlightSoftware(
        schedule,
        tasks,
        cfg,
        tuple(injections),
        ex["sched_fifo"],
        round(ex["spin_us"] * 1000),
        cost_name,
        ex["cpu_scale"],
        tuple(faults),
    )


def build_monitor(raw: dict[str, Any], catalogue: Catalogue) -> MonitorConfig:
    """The [monitor] section as the input table uses it; every signal and limit checked here."""
    m = validate_section(raw, MONITOR_SECTION, "[monitor]")
    ranges: dict[str, tuple[float, float]] = {}
    for sig, lim in m["range"].items():
        catalogue_signal(catalogue, sig, "range")
        if (
            not isinstance(lim, list)
            or len(lim) != 2
            or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in lim)
            or not lim[0] < lim[1]
        ):
            raise ConfigError(f"[monitor] range.{sig} = {lim!r}: expected [lo, hi] with lo < hi")
        ranges[sig] = (float(lim[0]), float(lim[1]))
    steps: dict[str, float] = {}
    for sig, lim in m["max_step"].items():
        catalogue_signal(catalogue, sig, "max_step")
        if isinstance(lim, bool) or not isinstance(lim, int | float) or not lim > 0:
            raise ConfigError(f"[monitor] max_step.{sig} = {lim!r}: expected a positive number")
        steps[sig] = float(lim)
    frozen: dict[str, int] = {}
    for msg, n in m["frozen_frames"].items():
        try:
            catalogue.message(msg)
        except ValueError as exc:
            raise ConfigError(f"[monitor] frozen_frames.{msg}: {exc}") from None
        if isinstance(n, bool) or not isinstance(n, int) or n < 2:
            raise ConfigError(f"[monitor] frozen_frames.{msg} = {n!r}: expected an integer >= 2")
        frozen[msg] = n
    return MonitorConfig(bool(m["full_scale_invalid"]), ranges, steps, frozen)


def catalogue_signal(catalogue: Catalogue, sig: str, key: str) -> None:
    try:
        catalogue.signal(sig)
    except ValueError as exc:
        raise ConfigError(f"[monitor] {key}.{sig}: {exc}") from None


def scenario_faults(resolved: dict[str, Any], catalogue: Catalogue, tasks: list[str] | None = None) -> list[Fault]:
    """Every [[inject]] entry validated against the catalogue (and the schedule's tasks, when given)."""
    messages = [m.name for m in catalogue.messages]
    signals = {m.name: [s.name for s in m.signals if s.name != "counter"] for m in catalogue.messages}
    out = []
    for n, raw in enumerate(resolved.get("inject", [])):
        where = f"[[inject]] #{n}"
        try:
            f = parse_fault(raw, where, messages=messages, signals=signals, nodes=BUS_NODES, tasks=tasks)
        except FaultError as exc:
            raise ConfigError(str(exc)) from None
        msg = f.params.get("message")
        if f.owner == "plant" and msg is not None and "PLANT" not in catalogue.message(msg).senders:
            raise ConfigError(f"{where}: message = {msg!r} is not a plant sensor message (sensor faults hit those)")
        if f.kind == "overrun" and not f.params["frames"] and f.at_ns is None:
            raise ConfigError(f"{where}: an overrun needs frames = [...] or at_s")
        if f.at_ns is None and f.kind != "overrun":
            raise ConfigError(f"{where}: kind {f.kind!r} needs at_s (simulation time the fault starts)")
        out.append(f)
    return out


def overrun_injection(f: Fault, period_ns: int) -> Injection:
    """An overrun fault as the executive applies it: extra CPU in a set of minor frames."""
    frames = set(f.params["frames"])
    if f.at_ns is not None:
        first = f.at_ns // period_ns
        frames.update(range(first, first + frames_for(f.duration_ns, period_ns)))
    return Injection("overrun", str(f.params["task"]), frozenset(frames), round(float(f.params["extra_us"]) * 1000))


def resolve_cost_model(name: str, scale: float, schedule: Schedule, mode: str) -> str:
    """Which cost model a lockstep run uses; errors name the schedule and the activity."""
    if mode != "lockstep":
        if scale != 1.0 or name in ("table", "measured"):
            raise ConfigError(
                "[executive] cpu_scale / cost_model: target-CPU emulation is a lockstep feature "
                "(in realtime the onboard computer is this host)"
            )
        return "ideal"
    missing = [a.label for a in schedule.activities if a.cost_ns is None]
    if name == "auto":
        name = "ideal" if scale == 1.0 else "table"
        if name == "table" and missing:
            raise ConfigError(
                f"[executive] cpu_scale = {scale:g} needs a cost model: give {schedule.path} cost_us for "
                f"{', '.join(missing)}, or set executive.cost_model = 'measured' (this host's CPU time, scaled)"
            )
    if name == "table" and missing:
        raise ConfigError(f"[executive] cost_model = 'table': {schedule.path}: no cost_us for {', '.join(missing)}")
    if name == "ideal" and scale != 1.0:
        raise ConfigError(f"[executive] cpu_scale = {scale:g} has no effect with cost_model = 'ideal'")
    return name
