"""The cyclic executive: runs each minor frame's activities in table order, times every one.

The executive owns the flight software's only contact with the outside: it takes decoded
inputs from the ``InputTable`` (fed by a time source), hands each task its declared inputs,
encodes the task's outputs into catalogue frames with rolling counters, and sends one packet
per minor frame through ``send``. It measures every activation (wall and thread-CPU time)
against its budget and every frame against its period, keeps the counters, and packs one
binary record per activation and per frame for the logger.

Simulation time (integer ns) is the only time base for scheduling: the frame's scheduled start
is ``frame * minor_period_ns``. The wall clock is read only to measure execution time and, in
realtime mode, by the time source to pace the frames.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

from bus.catalogue import Catalogue, MessageSpec
from bus.faults import FaultError, parse_fault
from bus.telemetry import (
    ACT_DEADLINE_MISSED,
    ACT_INJECTED,
    ACT_MORE,
    ACT_OVERRUN,
    ACT_SAFE_SKIPPED,
    ACT_SLICE,
    ACT_STALE,
    ACT_TARGET_OVERRUN,
    FRAME,
    FRAME_LEN,
    FRM_BARRIER_MISS,
    FRM_CATCH_UP,
    FRM_OVERRUN,
    FRM_SAFE_MODE,
    FRM_SKIPPED,
    FRM_TARGET_OVERRUN,
    REC_COUNTERS,
    REC_EVENT,
    REC_FRAME,
    REC_TIMING,
    REC_UPLINK,
    TIMING,
    TIMING_LEN,
    TelemetryLink,
    pack_json,
)
from bus.wire import FLAG_BRS, FLAG_EXTENDED, FLAG_FD
from flight_sw.executive.counters import Counters
from flight_sw.executive.inputs import InputBinding, InputTable, MonitorConfig
from flight_sw.executive.lateness import LatenessPolicy, Plan
from flight_sw.executive.schedule import Activity, Schedule
from flight_sw.executive.task import EVENT_ERROR, EVENT_INFO, EVENT_WARNING, Task, TaskContext, Tunable

OutFrame = tuple[int, int, int, bytes]  # (tq_ns, can_id, flags, data)
# (activity, wall_ns, cpu_ns, work units) -> the onboard computer's execution time of the activation, ns
CostModel = Callable[[Activity, int, int, int], int]


class OnboardCounters:
    """The counters as the flight software itself reports them (housekeeping telemetry).

    Execution-time counters are the onboard computer's (``target_*``): simulated in lockstep,
    so that telemetry is reproducible, and this host's own in realtime. Everything else is shared.
    """

    _TARGET: ClassVar[dict[str, str]] = {
        "budget_overruns": "target_budget_overruns",
        "frame_overruns": "target_frame_overruns",
        "peak_frame_exec_ns": "target_peak_frame_exec_ns",
        "consecutive_frame_overruns": "target_consecutive_frame_overruns",
        "max_consecutive_frame_overruns": "target_max_consecutive_frame_overruns",
    }

    def __init__(self, counters: Counters) -> None:
        self._c = counters

    def __getitem__(self, key: str) -> int:
        return int(getattr(self._c, self._TARGET.get(key, key)))


def ideal_cpu(_activity: Activity, _wall_ns: int, _cpu_ns: int, _work: int) -> int:
    """Lockstep default: the onboard computer takes no simulated time (outputs leave when inputs are in)."""
    return 0


def host_wall(_activity: Activity, wall_ns: int, _cpu_ns: int, _work: int) -> int:
    """Realtime: the onboard computer is this host; its time is the measured wall time."""
    return wall_ns


def table_cost(scale: float) -> CostModel:
    """Target-CPU emulation, deterministic: scale x (cost_us + cost_per_unit_us x work) from the schedule."""

    def cost(a: Activity, _wall_ns: int, _cpu_ns: int, work: int) -> int:
        return round(scale * ((a.cost_ns or 0) + a.cost_per_unit_ns * work))

    return cost


def measured_cost(scale: float) -> CostModel:
    """Target-CPU emulation from this host's thread CPU time, scaled: realistic, but not reproducible."""

    def cost(_a: Activity, _wall_ns: int, cpu_ns: int, _work: int) -> int:
        return round(scale * cpu_ns)

    return cost


@dataclass(frozen=True)
class Injection:
    kind: str  # "overrun"
    task: str
    frames: frozenset[int]
    extra_ns: int


@dataclass(frozen=True)
class ExecutiveConfig:
    mode: str = "lockstep"
    n_frames: int = 0
    policy: LatenessPolicy = field(default_factory=LatenessPolicy)
    overrun_clock: str = "cpu"  # which measured time is compared with budgets: "cpu" or "wall"
    safe_mode_exit_after: int = 0  # on-time frames that end safe mode; 0: latched
    telemetry_flush_ns: int = 100_000_000  # a crash loses at most this much simulation time of records
    counters_every_ns: int = 1_000_000_000
    monitor: MonitorConfig = field(default_factory=MonitorConfig)
    max_sync_gap: int = 500  # lockstep: a SYNC more ticks ahead than this is implausible until confirmed
    stall_warn_s: float = 2.0  # lockstep: wall seconds without a packet from the plant before a stall is reported
    stall_timeout_s: float = 60.0  # lockstep: ... before the run is given up
    sync_timeout_ns: int = 50_000_000  # realtime: no SYNC for this long (simulation time) is a timeout


@dataclass
class _Slot:
    """One activity, with everything resolved once at start-up so a frame does no lookups."""

    activity: Activity
    task: Task
    task_index: int
    binding: InputBinding
    out_codecs: tuple[tuple[Any, int, int, int], ...]  # (encode_c, can_id, flags, rolling-counter index)
    loopback: tuple[int, ...]  # per output: the input-table index if a task of this node reads it, else -1
    ctx: TaskContext
    inject_ns: dict[int, int]
    gather: Any = None
    step: Any = None
    pending: bool = False  # resumable: the task asked for another slice

    def __post_init__(self) -> None:
        self.gather = self.binding.gather
        self.step = self.task.step


def _frame_flags(m: MessageSpec) -> int:
    return (FLAG_EXTENDED if m.is_extended else 0) | (FLAG_FD | FLAG_BRS if m.is_fd else 0)


class Executive:
    def __init__(
        self,
        schedule: Schedule,
        tasks: Mapping[str, Task],
        catalogue: Catalogue,
        config: ExecutiveConfig,
        send: Callable[[list[OutFrame]], None],
        telemetry: TelemetryLink,
        *,
        injections: Sequence[Injection] = (),
        cost_model: CostModel = ideal_cpu,
        sim_clock: Callable[[], int] | None = None,
    ) -> None:
        self.schedule = schedule
        self.tasks = dict(tasks)
        self.catalogue = catalogue
        self.config = config
        self.send = send
        self.telemetry = telemetry
        self.cost_model = cost_model
        self.sim_clock = sim_clock  # realtime: simulation time now; lockstep: None (simulated CPU time)
        self.counters = Counters()
        self.task_names = list(schedule.tasks)
        self.inputs = InputTable(catalogue, self.counters, self._input_event, config.monitor)
        self.period_ns = schedule.minor_period_ns
        # A budget changed from the ground obeys the same limit as the table at load time.
        self.max_utilisation_pct = schedule.max_utilisation_pct
        self.next_frame = 0
        self.cpu_free_ns = 0
        self.safe_mode = False
        self._on_time_frames = 0
        self._now_ns = 0
        self.last_event_ns = 0  # the latest stamp an event carried: the run's end is not before it
        self._rolling: list[int] = []
        self._msg_ctr: dict[str, int] = {}
        self._frame_done = catalogue.message("FRAME_DONE")
        self._frame_done_key = (self._frame_done.frame_id, _frame_flags(self._frame_done))
        self._frame_done_ctr = self._counter_slot(self._frame_done.name)
        self.task_overruns = dict.fromkeys(self.task_names, 0)  # over budget as measured on this host
        self.task_target_overruns = dict.fromkeys(self.task_names, 0)  # over budget on the onboard computer
        self._next_flush_ns = config.telemetry_flush_ns
        self._next_counters_ns = 0
        self.logging_ns = 0  # time spent packing and sending records: the logging cost on the critical path
        # Adapters outside the frames (the MAVLink ground link) attach here. Both stay None in a run
        # without one, which then pays one attribute test per frame and per event.
        self.post_frame: Callable[[int], None] | None = None  # hook(k): after frame k's outputs and records
        self.event_tap: Callable[[int, str, str, int, str], None] | None = None  # (level, name, text, t_ns, task)
        self.stop_reason: str | None = None  # request_stop: the time source ends the run at the next boundary
        self._armed_overruns: list[dict[str, Any]] = []  # run-time overruns armed (control), as the uplink says
        inj_by_task: dict[str, dict[int, int]] = {}
        for inj in injections:
            if inj.kind != "overrun":
                raise ValueError(f"the executive does not handle injection kind {inj.kind!r}")
            if inj.task not in self.tasks:
                raise ValueError(f"injection for unknown task {inj.task!r}")
            d = inj_by_task.setdefault(inj.task, {})
            for f in inj.frames:
                d[f] = d.get(f, 0) + inj.extra_ns
        # Messages this node both sends and reads (guidance -> attitude reference) are taken in at
        # once, like a software bus: a task later in the same frame sees them.
        consumed = {
            self.inputs.index[catalogue.signal(i.signal)[0].name] for t in self.tasks.values() for i in t.inputs
        }
        self._slots_by_activity: dict[int, _Slot] = {}
        for a in schedule.activities:
            t = self.tasks[a.task]
            outs = tuple(catalogue.message(o.message) for o in t.outputs)
            self._slots_by_activity[a.entry] = _Slot(
                activity=a,
                task=t,
                task_index=self.task_names.index(a.task),
                binding=self.inputs.bind(t.inputs, a.task),
                out_codecs=tuple((m.encode_c, m.frame_id, _frame_flags(m), self._counter_slot(m.name)) for m in outs),
                loopback=tuple(
                    self.inputs.index[m.name] if self.inputs.index[m.name] in consumed else -1 for m in outs
                ),
                ctx=TaskContext(period_ns=schedule.task_period_ns(a.task), counters=OnboardCounters(self.counters)),
                inject_ns=dict(inj_by_task.get(a.task, {})),
            )
        # Per frame, in table order: (slot, released). A resumable activity is in every frame, so that
        # a job left unfinished continues in the next frame at the activity's place.
        self._cycle: tuple[tuple[tuple[_Slot, bool], ...], ...] = tuple(
            tuple(
                (self._slots_by_activity[a.entry], a in frame) for a in schedule.activities if a in frame or a.resumable
            )
            for frame in schedule.cycle
        )

    def _counter_slot(self, message: str) -> int:
        # One rolling counter per message, shared by everything that sends it.
        if message not in self._msg_ctr:
            self._msg_ctr[message] = len(self._rolling)
            self._rolling.append(0)
        return self._msg_ctr[message]

    @property
    def now_ns(self) -> int:
        """Simulation time of the frame in hand (the last one started)."""
        return self._now_ns

    # -- run-time control ----------------------------------------------------------------------------
    def control(self, msg: Mapping[str, Any]) -> dict[str, Any] | None:
        """A run-control message from the bus (the hub forwards run-time fault requests to every node).

        An overrun is armed only on frames still ahead: one naming a frame that has started (``frames``, or an
        ``at_s`` inside it) is refused whole, as is one identical to an overrun already armed on frames ahead
        (a repeated request would burn its CPU twice). Returns the executive's answer to an overrun request
        ({"ok": ...}; None: not one), for the requester once the hub passes node answers on."""
        if msg.get("op") != "inject":
            return None
        try:
            fault = parse_fault(msg.get("fault") or {}, "run-time fault", tasks=self.task_names)
        except FaultError as exc:
            if (msg.get("fault") or {}).get("kind") == "overrun":
                return self._refuse_fault(str(exc))
            return None
        if fault.owner != "fsw":
            return None  # another node's fault
        first = self.next_frame if fault.at_ns is None else fault.at_ns // self.period_ns
        extra = round(float(fault.params["extra_us"]) * 1000)
        frames = set(fault.params["frames"]) or set(range(first, first + frames_for(fault.duration_ns, self.period_ns)))
        # frames before next_frame have started (lockstep: requests are read while waiting for the next SYNC):
        # an overrun there is never burnt, so the request would be logged as armed and do less than it says
        started = sorted(f for f in frames if f < self.next_frame)
        if started:
            shown = ", ".join(str(f) for f in started[:5]) + (", ..." if len(started) > 5 else "")
            asked = f"at_s = {fault.at_ns / 1e9:g} falls in" if fault.at_ns is not None else "frames ="
            return self._refuse_fault(
                f"run-time fault: {fault.describe()}: {asked} minor frame{'s' if len(started) > 1 else ''} {shown}, "
                f"already started (the executive is at frame {self.next_frame}): nothing armed; give frames "
                f"from {self.next_frame} on, or leave --at out"
            )
        exact = {"kind": "overrun", "task": fault.params["task"], "extra_us": extra / 1000, "frames": sorted(frames)}
        if exact in self._armed_overruns:
            return self._refuse_fault(
                f"run-time fault: {fault.describe()} is already armed on frames {exact['frames'][0]}.."
                f"{exact['frames'][-1]}: an identical fault is not armed twice"
            )
        for s in self._slots_by_activity.values():
            if s.activity.task == fault.params["task"]:
                for f in frames:
                    s.inject_ns[f] = s.inject_ns.get(f, 0) + extra
        self._armed_overruns.append(exact)
        t = first * self.period_ns
        self.event(EVENT_INFO, "fault_armed", f"run-time fault armed: {fault.describe()}", t_ns=t)
        # What replay needs to do the same (the extra CPU moves this run's output times in lockstep).
        self.telemetry.put(pack_json(REC_UPLINK, t, {"frame": first, "action": "fault_armed", "fault": exact}))
        return {"op": "inject", "ok": True, "owner": "fsw", "at_s": t / 1e9}

    def _refuse_fault(self, why: str) -> dict[str, Any]:
        self.event(EVENT_WARNING, "fault_refused", why)
        return {"op": "inject", "ok": False, "owner": "fsw", "error": why}

    # -- events -----------------------------------------------------------------------------------
    def event(self, level: int, name: str, text: str, *, t_ns: int | None = None, task: str = "") -> None:
        t0 = time.perf_counter_ns()
        t = self._now_ns if t_ns is None else t_ns
        if t > self.last_event_ns:
            self.last_event_ns = t
        self.telemetry.put(
            pack_json(
                REC_EVENT, t, {"level": level, "name": name, "text": text, "task": task, "frame": self.next_frame}
            )
        )
        tap = self.event_tap
        if tap is not None:
            tap(level, name, text, t, task)
        self.logging_ns += time.perf_counter_ns() - t0

    def _input_event(self, level: int, name: str, text: str, t_ns: int | None) -> None:
        self.event(level, name, text, t_ns=t_ns)

    # -- frames -----------------------------------------------------------------------------------
    def apply_plan(self, p: Plan, start_ns: int, ready_ns: int, barrier_miss: bool = False) -> None:
        """Run what the lateness policy decided now (realtime: every frame it names is already due)."""
        if len(p.skipped):
            skipped = self.give_up(p.skipped, start_ns, p.enter_safe_mode)
            for k in skipped:
                self.skip_frame(k, start_ns)
        if p.catch_up:
            self.counters.multi_slot_catchups += 1
        for i, k in enumerate(p.run):
            self.run_frame(k, start_ns, ready_ns, catch_up=p.catch_up and i > 0, barrier_miss=barrier_miss)
            if self.sim_clock is not None:
                start_ns = self.sim_clock()

    def give_up(self, frames: range, t_ns: int, enter_safe_mode: bool = False) -> range:
        """Count and report one skip decision (cFS SCH: one skip event, so many slots skipped); the frames
        given up, which end with the run (a skip decided near the end may reach past its last frame)."""
        if self.config.n_frames and frames.stop > self.config.n_frames:
            frames = range(frames.start, max(frames.start, self.config.n_frames))
        c = self.counters
        c.skip_events += 1
        c.skipped_slots += len(frames)
        cycle = self._cycle
        c.skipped_activations += sum(1 for k in frames for _s, released in cycle[k % len(cycle)] if released)
        self.event(
            EVENT_WARNING,
            "slots_skipped",
            f"lateness policy '{self.config.policy.kind}' skips minor frames {frames.start}..{frames.stop - 1}",
            t_ns=t_ns,
        )
        if enter_safe_mode and not self.safe_mode:
            self.enter_safe_mode("late by more than one minor frame", t_ns)
        return frames

    def enter_safe_mode(self, why: str, t_ns: int) -> None:
        self.safe_mode = True
        self.counters.safe_mode = 1
        self.counters.safe_mode_entries += 1
        self._on_time_frames = 0
        self.event(EVENT_ERROR, "safe_mode", f"entering safe mode: {why}; only essential activities run", t_ns=t_ns)

    def skip_frame(self, k: int, t_ns: int) -> None:
        # Lockstep needs a completion for every tick, even one given up, or the plant would wait forever.
        t_sched = k * self.period_ns
        done = self._frame_done.encode_c((k & 0xFFFFFFFF, 0x02, 0), self._next_ctr(self._frame_done_ctr))
        self.send([(max(t_ns, t_sched), self._frame_done_key[0], self._frame_done_key[1], done)])
        self.counters.frames_sent += 1
        t0 = time.perf_counter_ns()
        self.telemetry.buffer.extend(
            FRAME.pack(FRAME_LEN, REC_FRAME, k, t_sched, t_ns, t_ns, 0, 0, 0, 0, FRM_SKIPPED, self.inputs.last_seq, 0)
        )
        self.logging_ns += time.perf_counter_ns() - t0
        if k >= self.next_frame:
            self.next_frame = k + 1

    def _next_ctr(self, slot: int) -> int:
        v = self._rolling[slot]
        self._rolling[slot] = (v + 1) & 0xF
        return v

    def run_frame(
        self, k: int, start_ns: int, ready_ns: int, *, catch_up: bool = False, barrier_miss: bool = False
    ) -> None:
        """Run minor frame ``k``: ``start_ns`` when the CPU took it up, ``ready_ns`` when its inputs were in."""
        perf = time.perf_counter_ns
        cpu = time.thread_time_ns
        c = self.counters
        period = self.period_ns
        t_sched = k * period
        self._now_ns = start_ns
        lateness = start_ns - t_sched
        if lateness > c.peak_lateness_ns:
            c.peak_lateness_ns = lateness
        use_cpu = self.config.overrun_clock == "cpu"
        clock = self.sim_clock
        cost = self.cost_model
        buf = self.telemetry.buffer
        tpack = TIMING.pack
        rolling = self._rolling
        out: list[OutFrame] = []
        # t_cpu: where the (simulated) onboard CPU is; outputs never leave before the inputs were in.
        t_cpu = start_ns
        n_act = 0
        values = self.inputs.values
        rx = self.inputs.rx_ns
        loop_in = self.inputs.loopback
        safe = self.safe_mode
        target_frame_ns = 0
        frame_wall0 = perf()
        frame_cpu0 = cpu()
        log_ns = 0
        for s, released in self._cycle[k % len(self._cycle)]:
            a = s.activity
            flags = 0
            if not released:
                if not s.pending or (safe and not a.essential):
                    continue
                flags = ACT_SLICE
                c.slices += 1
            elif a.resumable:
                missed = s.pending
                s.ctx.deadline_missed = missed
                s.ctx.slice = -1
                if missed:
                    flags = ACT_DEADLINE_MISSED
                    c.deadline_misses += 1
                    s.pending = False
                    self.event(
                        EVENT_WARNING,
                        "deadline_missed",
                        f"{a.task}: released again in frame {k} with its previous job unfinished",
                        t_ns=t_cpu,
                        task=a.task,
                    )
            if safe and not a.essential:
                lt0 = perf()
                buf += tpack(
                    TIMING_LEN, REC_TIMING, k, s.task_index, t_sched, t_cpu, 0, 0, 0, a.budget_ns, ACT_SAFE_SKIPPED
                )
                log_ns += perf() - lt0
                continue
            # An activation's execution time runs from handing it its inputs to its outputs encoded.
            w0 = perf()
            c0 = cpu()
            ctx = s.ctx
            vals, fresh, all_fresh = s.gather(values, rx, t_cpu if t_cpu > ready_ns else ready_ns)
            ctx.frame = k
            ctx.t_ns = t_sched
            ctx.values = vals
            ctx.fresh = fresh
            ctx.all_fresh = all_fresh
            if a.resumable:
                ctx.slice += 1
                ctx.more = False
            ctx.work = 0
            try:
                results = s.step(ctx)
                if results is None:  # nothing at all this time (as a None for each output)
                    results = ()
            except Exception as exc:  # a task bug must not take the executive down; it is logged and counted
                results = ()
                ctx.event(
                    "task_exception", f"{a.task} raised {type(exc).__name__}: {exc}; no outputs this time", EVENT_ERROR
                )
            if not all_fresh:
                flags |= ACT_STALE
            if a.resumable:
                s.pending = ctx.more
                if ctx.more:
                    flags |= ACT_MORE
                ctx.deadline_missed = False
            injected = 0
            if s.inject_ns and k in s.inject_ns:
                injected = s.inject_ns[k]
                _burn_cpu(injected)
                flags |= ACT_INJECTED
                c.injected_faults += 1
            encoded = []
            for (enc, can_id, fl, ci), lb, vals_out in zip(s.out_codecs, s.loopback, results, strict=False):
                if vals_out is not None:
                    try:
                        data = enc(vals_out, ctr := rolling[ci])
                    except (ValueError, TypeError, IndexError) as exc:  # NaN, wrong arity: not sent, said
                        ctx.event("encode_error", f"{a.task}: output {can_id:#x} not sent: {exc}", EVENT_ERROR)
                        continue
                    rolling[ci] = (ctr + 1) & 0xF
                    encoded.append((can_id, fl, data))
                    if lb >= 0:
                        loop_in(lb, data, t_cpu if t_cpu > ready_ns else ready_ns)
            c1 = cpu()
            w1 = perf()
            wall = w1 - w0
            cpu_ns = c1 - c0
            n_act += 1
            t_act = t_cpu
            # The onboard computer's time for this activation: the cost model in lockstep (plus an
            # injected overrun, which the host also really burned), this host's wall time in realtime.
            target_ns = cost(a, wall, cpu_ns, ctx.work) + (injected if clock is None else 0)
            t_cpu += target_ns
            if encoded:
                tq = clock() if clock is not None else (t_cpu if t_cpu > ready_ns else ready_ns)
                for can_id, fl, data in encoded:
                    out.append((tq, can_id, fl, data))
            if not all_fresh:
                c.stale_inputs += 1
            if (cpu_ns if use_cpu else wall) > a.budget_ns:
                flags |= ACT_OVERRUN
                c.budget_overruns += 1
                self.task_overruns[a.task] += 1
            if target_ns > a.budget_ns:
                flags |= ACT_TARGET_OVERRUN
                c.target_budget_overruns += 1
                self.task_target_overruns[a.task] += 1
            target_frame_ns += target_ns
            # Timed apart from the bookkeeping above (cost model, output queue, counters): that is the
            # executive's work, and the logging cost reported is the record's alone.
            lt0 = perf()
            buf += tpack(
                TIMING_LEN, REC_TIMING, k, s.task_index, t_sched, t_act, wall, cpu_ns, target_ns, a.budget_ns, flags
            )
            log_ns += perf() - lt0
            if ctx.events:
                for level, name, text in ctx.events:
                    self.event(level, name, text, t_ns=t_act, task=a.task)
                ctx.events.clear()
            if flags & ACT_INJECTED:
                self.event(
                    EVENT_INFO,
                    "injected_overrun",
                    f"injected overrun: {a.task} burned {s.inject_ns[k] / 1000:g} µs extra in frame {k}",
                    t_ns=t_act,
                    task=a.task,
                )
        frame_wall = perf() - frame_wall0
        frame_cpu = cpu() - frame_cpu0
        fflags = FRM_CATCH_UP if catch_up else 0
        if barrier_miss:
            fflags |= FRM_BARRIER_MISS
        if self.safe_mode:
            fflags |= FRM_SAFE_MODE
        frame_exec = frame_cpu if use_cpu else frame_wall
        if frame_exec > c.peak_frame_exec_ns:
            c.peak_frame_exec_ns = frame_exec
        if frame_exec > period:
            fflags |= FRM_OVERRUN
            c.frame_overruns += 1
            c.consecutive_frame_overruns += 1
            if c.consecutive_frame_overruns > c.max_consecutive_frame_overruns:
                c.max_consecutive_frame_overruns = c.consecutive_frame_overruns
        else:
            c.consecutive_frame_overruns = 0
        if target_frame_ns > c.target_peak_frame_exec_ns:
            c.target_peak_frame_exec_ns = target_frame_ns
        # What goes on the bus is the onboard computer's view: in lockstep a function of the scenario
        # and seed only, so that the same run gives the same bits (this host's timings are only logged).
        bus_status = 0x04 if self.safe_mode else 0
        if target_frame_ns > period:
            fflags |= FRM_TARGET_OVERRUN
            bus_status |= 0x01
            c.target_frame_overruns += 1
            c.target_consecutive_frame_overruns += 1
            if c.target_consecutive_frame_overruns > c.target_max_consecutive_frame_overruns:
                c.target_max_consecutive_frame_overruns = c.target_consecutive_frame_overruns
        else:
            c.target_consecutive_frame_overruns = 0
        ctr = rolling[self._frame_done_ctr]
        rolling[self._frame_done_ctr] = (ctr + 1) & 0xF
        fd_key = self._frame_done_key
        t_done = clock() if clock is not None else (t_cpu if t_cpu > ready_ns else ready_ns)
        out.append(
            (t_done, fd_key[0], fd_key[1], self._frame_done.encode_c((k & 0xFFFFFFFF, bus_status, len(out)), ctr))
        )
        self.send(out)
        c.frames_sent += len(out)
        c.slots_processed += 1
        self.cpu_free_ns = t_cpu
        self.next_frame = k + 1
        lt0 = perf()
        buf += FRAME.pack(
            FRAME_LEN,
            REC_FRAME,
            k,
            t_sched,
            start_ns,
            ready_ns,
            frame_wall,
            frame_cpu,
            target_frame_ns,
            n_act,
            fflags,
            self.inputs.last_seq,
            self.inputs.frames_since_mark,
        )
        self.inputs.frames_since_mark = 0
        if t_sched >= self._next_counters_ns:
            self._next_counters_ns = t_sched + self.config.counters_every_ns
            buf += pack_json(REC_COUNTERS, t_sched, self.counters.as_dict())
        if t_sched >= self._next_flush_ns:
            self._next_flush_ns = t_sched + self.config.telemetry_flush_ns
            self.telemetry.flush()
        log_ns += perf() - lt0
        self.logging_ns += log_ns
        if self.safe_mode and self.config.safe_mode_exit_after:
            if lateness < period and not fflags & FRM_TARGET_OVERRUN:
                self._on_time_frames += 1
                if self._on_time_frames >= self.config.safe_mode_exit_after:
                    self.safe_mode = False
                    self.counters.safe_mode = 0
                    self.event(
                        EVENT_INFO,
                        "safe_mode_exit",
                        f"leaving safe mode after {self._on_time_frames} on-time frames",
                        t_ns=start_ns,
                    )
            else:
                self._on_time_frames = 0
        hook = self.post_frame
        if hook is not None:
            # After the frame's packet and records: whatever the hook does happens in the frame's slack.
            hook(k)

    # -- ground control (the MAVLink link; replay re-applies what it recorded) ------------------------
    def request_stop(self, why: str) -> None:
        """End the run at the next frame boundary (the time source returns ``why`` as its end reason)."""
        if self.stop_reason is None:
            self.stop_reason = why

    def budget_ns(self, task: str) -> int:
        return max(s.activity.budget_ns for s in self._slots_by_activity.values() if s.activity.task == task)

    def set_budget(self, task: str, budget_ns: int) -> None:
        """Change a task's budget (every activity of it); refused if a minor frame's budgets would exceed the
        schedule's max_utilisation_pct of the minor frame, as the table itself is at load time."""
        if budget_ns <= 0:
            raise ValueError(f"{task}: a budget must be positive")
        pct = self.max_utilisation_pct
        limit_ns = self.period_ns * pct / 100.0
        for k, frame in enumerate(self._cycle):
            # the schedule's own load-time rule: a resumable activity counts in every frame
            total = sum(budget_ns if s.activity.task == task else s.activity.budget_ns for s, _r in frame)
            if total > limit_ns:
                raise ValueError(
                    f"minor frame {k} would hold {total / 1000:g} µs of budgets, more than its "
                    f"{limit_ns / 1000:g} µs ({pct:g} % of the {self.period_ns / 1000:g} µs minor frame, "
                    "the schedule's max_utilisation_pct)"
                )
        for s in self._slots_by_activity.values():
            if s.activity.task == task:
                s.activity = replace(s.activity, budget_ns=budget_ns)

    def tunables(self) -> dict[str, Tunable]:
        """The schedule's budgets as ground parameters: BUD_<TASK>, µs per activation."""
        return {f"BUD_{task.upper()}"[:16]: self._budget_tunable(task) for task in self.task_names}

    def _budget_tunable(self, task: str) -> Tunable:
        def get() -> float:
            return self.budget_ns(task) / 1000

        def put(v: float) -> None:
            self.set_budget(task, round(v * 1000))

        return Tunable(
            get, put, 1.0, self.period_ns / 1000, f"{task}: execution-time budget of one activation, µs", integer=True
        )

    def finish(self, t_ns: int) -> None:
        self.telemetry.put(pack_json(REC_COUNTERS, t_ns, self.counters.as_dict()))
        self.telemetry.flush()


def frames_for(duration_ns: int, period_ns: int) -> int:
    """Minor frames a fault of ``duration_ns`` covers: at least one; a duration sent as float32 (0.05 s
    arrives as 0.0500000007 s) must not gain a frame, hence the microsecond of slack."""
    return max(1, -(-(duration_ns - 1000) // period_ns))


def _burn_cpu(ns: int) -> None:
    """Busy-wait until this thread has used ``ns`` more CPU: an injected overrun is real work."""
    end = time.thread_time_ns() + ns
    while time.thread_time_ns() < end:
        pass
