"""``fswemu bus analyze``: worst-case response times of the CAN traffic a scenario puts on the bus.

The message set is the one a lockstep run actually queues (bus/analysis.py does the maths):

- SYNC and FRAME_DONE once per minor frame, whatever their catalogue period says;
- the sensor messages of the plant's models, each at its catalogue period (with the scenario's
  ``[bus] periods_ms`` overrides), queued exactly at the tick: no jitter;
- the outputs of the scheduled tasks. A task sends an output at most once per activation, so the
  period is the shortest spacing of its activations in the schedule, whatever the catalogue period
  says (a 1 kHz lateral_law sends ACCEL_CMD every 1 ms, not every 10); an output the task declares
  sent every n-th activation only (``Output(..., every=n)``, flight_sw/executive/task.py: ROBOT_DRIVE,
  every ``drive_every``-th activation of robot_joint) gets the smaller of the catalogue period and n
  activation spacings; a task at a lower rate than the catalogue period gives the task's period
  (housekeeping at 1 Hz). A resumable task may send when a job finishes in any later frame, so its
  outputs are sporadic: one minor frame apart at least, one per release on average (the load and the
  deadline use that).

When the flight software's frames (its outputs and FRAME_DONE) are queued. The lockstep executive
queues them at max(CPU time, inputs in) (flight_sw/executive/executive.py run_frame). The inputs
are in when the last plant frame of the tick has been delivered (the LockstepBarrier's ready
time). The CPU time is the frame's start (its tick plus the lateness earlier frames left) plus
the cost-model time of every activity up to and including the sender. Measured from the tick:

    latest   = max(max R over the plant's frames, lateness + CPU time up to the sender [+ injected overruns])
    earliest = max(C of the plant frames queued at every tick, CPU time up to the sender)

The earliest is an offset (a delay that is always there) and latest - earliest the jitter (Davis
2007's J). The plant's R depends on that jitter only if a flight-software frame outranks a plant
frame, so the two are iterated to a fixed point. R is measured from the tick. It therefore bounds
both the latency from queuing to delivery that the hub reports (summary.json
bus.messages.NAME.latency_us) and the age of the frame at delivery.

Conservative choices:
- every plant frame counts towards the ready time;
- a resumable activity is assumed to run in every frame;
- a cost model without a fixed time (a per-unit term, or measured) takes the activity's budget as
  its execution time; it is exceeded only when the run reports a target overrun.

The classic analysis treats the senders as free-running. In lockstep they are not: a tick's
flight-software frames always come after its plant frames. ``lockstep`` gives the exact timing of
the emulation, tick by tick, valid while every tick's traffic ends before the next tick
(``hub_order_ok``). When it does not, the hub serves the frames left waiting before the next
tick's, whatever their identifiers (it times packets in the order they arrive, bus/model.py).
Measured latencies can then exceed the classic bounds: SYNC, whose bound is a blocking frame
plus its own, waits for the whole leftover. Such messages, those queued on a tick that finds the bus
still busy when the ticks are played one after the other with the leftover carried over, get
``no_bound`` (the others' ticks start on an idle bus, as when every tick fits).

Without a scenario: every periodic catalogue message at its catalogue period, no jitter.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from fractions import Fraction
from itertools import pairwise
from typing import Any

from bus.analysis import BusAnalysis, ErrorModel, MessageResult, MessageTiming, analyse_bus, bus_load
from bus.catalogue import Catalogue, MessageSpec, load_catalogue
from bus.schema import ConfigError
from bus.timing import frame_duration_ns

BITRATE_RANGE = (10_000, 1_000_000)  # as the scenario's [bus] bitrate
DATA_BITRATE_RANGE = (10_000, 16_000_000)
MAX_ROUNDS_CYCLE = 200_000  # ticks; a longer cycle of the tick pattern is not worth timing tick by tick


@dataclass(frozen=True)
class _Stream:
    """One message as the scenario queues it, at period scale 1 (the scale is applied last)."""

    spec: MessageSpec
    sender: str  # PLANT or FSW
    period_ns: int  # shortest spacing of two queuings
    load_period_ns: int  # mean spacing
    copies: int = 1
    per_tick: bool = False
    # Flight software: (frame of the executive's cycle, CPU time from the frame's start to the queuing, ns).
    sends: tuple[tuple[int, int], ...] = ()
    sporadic: bool = False  # deadline: the mean period (a job's result may come in any later frame)


@dataclass(frozen=True)
class _Traffic:
    name: str | None
    mode: str
    tick_ns: int | None  # None: catalogue mode (no executive)
    streams: tuple[_Stream, ...]
    frame_cost_ns: tuple[int, ...]  # per frame of the executive's cycle: CPU time bound of its activities
    injected_ns: int  # every injected overrun, summed: the most they can delay a queuing
    bitrate: int
    data_bitrate: int
    notes: tuple[str, ...]


def scenario_catalogue(resolved: dict[str, Any]) -> Catalogue:
    """The catalogue as the scenario's processes load it (its DBC with the [bus] periods and offsets)."""
    try:
        from tools.scenario import scenario_catalogue as load  # type: ignore[attr-defined,unused-ignore]
    except ImportError:  # a tree without release offsets
        bus = resolved["bus"]
        return load_catalogue(bus["dbc"], period_overrides_ms=bus.get("periods_ms"))
    return load(resolved)  # type: ignore[no-any-return,unused-ignore]


def _matches(catalogue: Catalogue, resolved: dict[str, Any]) -> bool:
    bus = resolved["bus"]
    for key, attr in (("periods_ms", "period_ns"), ("offsets_ms", "offset_ns")):
        for name, v in (bus.get(key) or {}).items():
            spec = catalogue.by_name.get(name)
            if spec is not None and getattr(spec, attr, 0) != round(float(v) * 1e6):
                return False
    return True


def _activity_cost_ns(activity: Any, cost_model: str, cpu_scale: float) -> int:
    """An upper bound on one activation's CPU time under the lockstep cost model."""
    if cost_model == "ideal":
        return 0
    fixed = round(cpu_scale * (getattr(activity, "cost_ns", None) or 0))
    if cost_model == "table" and not getattr(activity, "cost_per_unit_ns", 0):
        return fixed
    # The work done (or the host's CPU time) is not known before the run: the budget is the design bound.
    return max(int(activity.budget_ns), fixed)


def _gap_frames(frames: Sequence[int], n: int) -> int:
    """Shortest spacing of the frames (sorted, distinct) over a cycle of n that repeats."""
    if len(frames) == 1:
        return n
    return min(min(b - a for a, b in pairwise(frames)), frames[0] + n - frames[-1])


def _decimation(fsw: Any, message: str) -> int:
    """How many activations of its task apart ``message`` is sent at least (1: at every one).

    The built task's declared output says (``Output.every``, flight_sw/executive/task.py). A message that more
    than one output sends gets 1: the spacing of its sends is that of all its senders' activations together,
    which n apart for each of them does not bound."""
    every = [o.every for task in fsw.tasks.values() for o in task.outputs if o.message == message]
    return every[0] if len(every) == 1 else 1


def _scenario_traffic(resolved: dict[str, Any], catalogue: Catalogue) -> _Traffic:
    from flight_sw.config import build_flight_software
    from sim_plant.process import Plant

    if not _matches(catalogue, resolved):
        # The processes load the catalogue with the scenario's periods and offsets; so must the analysis.
        catalogue = scenario_catalogue(resolved)
    bus = resolved["bus"]
    tick = int(resolved["run"]["tick_ns"])
    plant = Plant(resolved, catalogue)  # validates the models and their periods against the tick
    fsw = build_flight_software(resolved, catalogue)
    notes: list[str] = []
    streams: list[_Stream] = [_Stream(catalogue.message("SYNC"), "PLANT", tick, tick, per_tick=True)]
    copies: dict[str, int] = {}
    for sensor in plant.sensors:
        copies[sensor.spec.name] = copies.get(sensor.spec.name, 0) + 1
    for name, n in copies.items():
        spec = catalogue.message(name)
        if spec.per_tick:
            streams.append(_Stream(spec, "PLANT", tick, tick, n, per_tick=True))
        elif spec.period_ns:
            streams.append(_Stream(spec, "PLANT", spec.period_ns, spec.period_ns, n))
        # else: event-driven, which the plant's tick loop never sends

    sched = fsw.schedule
    cost_model = str(getattr(fsw, "cost_model_name", "ideal"))
    cpu_scale = float(getattr(fsw, "cpu_scale", 1.0))
    cost = {a.entry: _activity_cost_ns(a, cost_model, cpu_scale) for a in sched.activities}
    n_frames = len(sched.cycle)
    sends: dict[str, list[tuple[int, int]]] = {}
    per_frame: dict[str, dict[int, int]] = {}
    sporadic: set[str] = set()
    rate: dict[str, Fraction] = {}  # mean sends per ns
    frame_cost: list[int] = []
    for k, released in enumerate(sched.cycle):
        ids = {a.entry for a in released}
        t_cpu = 0
        for a in sched.activities:  # table order, as run_frame runs them
            if a.entry not in ids and not a.resumable:
                continue
            t_cpu += cost[a.entry]
            for o in fsw.tasks[a.task].outputs:
                sends.setdefault(o.message, []).append((k, t_cpu))
                counts = per_frame.setdefault(o.message, {})
                counts[k] = counts.get(k, 0) + 1
        frame_cost.append(t_cpu)
    for a in sched.activities:
        releases = sum(1 for frame in sched.cycle if any(x.entry == a.entry for x in frame))
        for o in fsw.tasks[a.task].outputs:
            rate[o.message] = rate.get(o.message, Fraction(0)) + Fraction(releases, n_frames * tick)
            if a.resumable:
                sporadic.add(o.message)
    for name, at in sends.items():
        spec = catalogue.message(name)
        gap = _gap_frames(sorted(per_frame[name]), n_frames) * tick
        mean = round(1 / rate[name]) if rate[name] else gap
        period, load_period = gap, max(mean, gap)
        every = _decimation(fsw, name)
        if name not in sporadic and every > 1 and spec.period_ns > gap:
            # Sent every n-th activation only: the catalogue period where the task's setting honours it, the
            # spacing of n activations where it is set to send more often. A task faster than the catalogue
            # period without such a setting sends at every activation: the catalogue period is no bound then.
            period = min(spec.period_ns, every * gap)
            load_period = max(period, min(spec.period_ns, every * mean))
        n = max(per_frame[name].values())
        streams.append(_Stream(spec, "FSW", period, load_period, n, sends=tuple(at), sporadic=name in sporadic))
    done = catalogue.message("FRAME_DONE")
    streams.append(
        _Stream(done, "FSW", tick, tick, per_tick=True, sends=tuple((k, c) for k, c in enumerate(frame_cost)))
    )
    # An overrun injected after the run's last frame never happens in it, so it delays nothing.
    n_ticks = int(resolved["run"].get("n_ticks") or 0)
    injected = sum(
        inj.extra_ns * sum(1 for f in inj.frames if not n_ticks or f < n_ticks) for inj in fsw.injections
    )
    if cost_model != "ideal":
        unknown = cost_model != "table" or any(getattr(a, "cost_per_unit_ns", 0) for a in sched.activities)
        notes.append(
            f"cost model '{cost_model}' (cpu_scale {cpu_scale:g}): flight-software frames are queued at their "
            "activity's CPU time" + (", activities without a fixed cost at their budget" if unknown else "")
        )
    if injected:
        notes.append(f"injected overruns ({injected / 1e3:g} µs in all) added to the flight software's jitter")
    if sporadic:
        notes.append(
            f"{', '.join(sorted(sporadic))}: sent by a resumable task, sporadic (one minor frame apart at least; "
            "deadline the release period)"
        )
    mode = str(resolved["run"]["mode"])
    if mode != "lockstep":
        notes.append(
            f"mode {mode}: frames are queued at the host's times; the jitter model here is lockstep's (no bound)"
        )
    return _Traffic(
        name=str(resolved["scenario"]["name"]),
        mode=mode,
        tick_ns=tick,
        streams=tuple(streams),
        frame_cost_ns=tuple(frame_cost),
        injected_ns=injected,
        bitrate=int(bus["bitrate"]),
        data_bitrate=int(bus["data_bitrate"]),
        notes=tuple(notes),
    )


def _catalogue_traffic(catalogue: Catalogue) -> _Traffic:
    streams = tuple(
        _Stream(m, m.senders[0] if m.senders else "", m.period_ns, m.period_ns, per_tick=m.per_tick)
        for m in catalogue.messages
        if m.period_ns > 0
    )
    return _Traffic(
        name=None,
        mode="catalogue",
        tick_ns=None,
        streams=streams,
        frame_cost_ns=(),
        injected_ns=0,
        bitrate=1_000_000,
        data_bitrate=2_000_000,
        notes=(f"no scenario: every periodic message of {catalogue.path.name} at its catalogue period, no jitter",),
    )


def _lateness(frame_cost: Sequence[int], tick: int) -> list[int] | None:
    """Per frame of the cycle, the most the frame can start late (the CPU still busy); None: unbounded.

    L[k+1] = max(0, L[k] + cost[k] - tick) repeated over the cycle until a pass starts where the
    previous one did: a CPU loaded beyond the minor frames never settles.
    """
    n = len(frame_cost)
    if n == 0 or sum(frame_cost) == 0:
        return [0] * n
    if sum(frame_cost) > n * tick:
        return None
    worst = [0] * n
    start = 0
    for _ in range(1000):
        lat = start
        for k, c in enumerate(frame_cost):
            worst[k] = max(worst[k], lat)
            lat = max(0, lat + c - tick)
        if lat == start:
            return worst
        start = lat
    return None


@dataclass(frozen=True)
class _Outcome:
    analysis: BusAnalysis
    timings: tuple[MessageTiming, ...]
    ready_ns: int  # the flight software's inputs are in at most this long after the tick
    tick_ns: int | None
    lateness: list[int] | None  # None: the CPU's cost exceeds the minor frames
    ready_bounded: bool = True  # False: a plant frame has no response-time bound, so neither has ready_ns


def _frame_ns(spec: MessageSpec, fd: bool, bitrate: int, data_bitrate: int) -> int:
    fd = fd or spec.is_fd  # the nodes set BRS on every FD frame (sim_plant/process.py _flags)
    return frame_duration_ns(spec.length, spec.is_extended, fd, fd, bitrate, data_bitrate)


def _timings(
    tr: _Traffic, scale: float, fd: bool, bitrate: int, data_bitrate: int, ready_ns: int, lateness: list[int] | None
) -> tuple[MessageTiming, ...]:
    # The plant frames of every tick are delivered before the flight software's inputs are in, at best
    # back to back from the tick: the part of its frames' queuing delay that is always there.
    ready_min = sum(
        s.copies * _frame_ns(s.spec, fd, bitrate, data_bitrate)
        for s in tr.streams
        if s.sender == "PLANT" and (s.per_tick or s.period_ns == tr.tick_ns)
    )
    out = []
    for s in tr.streams:
        latest = earliest = 0
        if s.sender == "FSW" and tr.tick_ns is not None:
            cpu = max((lateness[k] if lateness else 0) + t for k, t in s.sends) if s.sends else 0
            latest = max(ready_ns, cpu + tr.injected_ns)
            earliest = min(latest, max(ready_min, min((t for _k, t in s.sends), default=0)))
        spec = s.spec
        out.append(
            MessageTiming(
                name=spec.name,
                can_id=spec.frame_id,
                period_ns=max(1, round(s.period_ns * scale)),
                jitter_ns=latest - earliest,
                offset_ns=earliest,
                # 0: the (scaled) period; an explicit deadline is a requirement and does not scale.
                deadline_ns=spec.deadline_ns or (round(s.load_period_ns * scale) if s.sporadic else 0),
                length=spec.length,
                extended=spec.is_extended,
                fd=fd or spec.is_fd,
                brs=fd or spec.is_fd,
                copies=s.copies,
                load_period_ns=max(1, round(s.load_period_ns * scale)),
                sender=s.sender,
            )
        )
    return tuple(out)


def _run(
    tr: _Traffic,
    *,
    scale: float,
    fd: bool,
    bitrate: int,
    data_bitrate: int,
    errors: ErrorModel | None,
    stop_at_miss: bool = False,
) -> _Outcome:
    tick = None if tr.tick_ns is None else max(1, round(tr.tick_ns * scale))
    lateness = _lateness(tr.frame_cost_ns, tick) if tick is not None else []
    ready = 0
    bounded = True
    for _ in range(100):
        timings = _timings(tr, scale, fd, bitrate, data_bitrate, ready, lateness)
        res = analyse_bus(timings, bitrate=bitrate, data_bitrate=data_bitrate, errors=errors, stop_at_miss=stop_at_miss)
        if tick is None:
            break
        plant = [r.wcrt_ns for r in res.results if r.sender == "PLANT"]
        if any(r is None for r in plant):
            bounded = False
            break  # no bound on the plant's frames, so none on when the inputs are in
        new = max((r for r in plant if r is not None), default=0)
        if new <= ready:
            break
        ready = new
    return _Outcome(res, timings, ready, tick, lateness, bounded)


def _schedulable(o: _Outcome) -> bool:
    return o.analysis.schedulable and o.lateness is not None


@dataclass(frozen=True)
class _Rounds:
    """The lockstep timing, tick by tick."""

    end_ns: int  # latest end of a tick's traffic, after its tick
    response_ns: dict[str, int]  # per message: latest delivery after the tick
    latency_ns: dict[str, int]  # per message: latest delivery after its queuing (what the hub measures)
    fits: bool  # every tick's traffic over before the next tick: the premise of all of the above
    # When it does not fit: the messages queued in a tick that finds the bus still busy (None: every message)
    spilled: frozenset[str] | None = frozenset()

    def schedulable(self, timings: Sequence[MessageTiming]) -> bool:
        return self.fits and all(self.response_ns.get(t.name, 0) <= t.deadline for t in timings)


def _rounds(tr: _Traffic, o: _Outcome, bitrate: int, data_bitrate: int, spill: bool = False) -> _Rounds | None:
    """Each tick's frames one after the other, as the hub times them, the bus idle at the tick.

    In lockstep the plant's frames of tick k are queued at t_k in one packet and the flight software's
    once the last of them is delivered, at its CPU time; the next packet is the next tick's. So while
    every tick's traffic ends before the next tick (``fits``), the bus is idle at each tick and this
    straight-line timing is exact (with the cost model's bounds; an output sent every n-th activation
    is counted at every one). It holds for the lockstep emulation, not for a CAN network of
    free-running nodes, which is what the response-time analysis bounds.
    """
    tick, lateness = o.tick_ns, o.lateness
    if tick is None or lateness is None or tr.tick_ns is None:
        return None
    n_exec = max(1, len(tr.frame_cost_ns))
    plant = [s for s in tr.streams if s.sender == "PLANT"]
    every = {s.spec.name: 1 if s.per_tick else max(1, s.period_ns // tr.tick_ns) for s in plant}
    # Release offsets (MessageSpec.due), in ticks; a tree without them has none.
    phase = {s.spec.name: getattr(s.spec, "offset_ns", 0) // tr.tick_ns for s in plant}
    cycle = math.lcm(n_exec, *every.values())
    if cycle > MAX_ROUNDS_CYCLE:
        return None
    by_name = {t.name: t for t in o.timings}
    frame = {n: t.frame_ns(bitrate, data_bitrate) for n, t in by_name.items()}
    plant.sort(key=lambda s: by_name[s.spec.name].rank)
    sends: list[list[tuple[int, int, str]]] = [[] for _ in range(n_exec)]
    for s in tr.streams:
        if s.sender == "FSW":
            for k, t_cpu in s.sends:
                sends[k].append((t_cpu + tr.injected_ns, by_name[s.spec.name].rank, s.spec.name))
    resp: dict[str, int] = {}
    lat: dict[str, int] = {}

    def play(k: int, busy: int, record: bool) -> tuple[int, list[str]]:
        """Tick k's traffic with the bus busy until ``busy`` after the tick: when it ends, and what it queued."""
        free = busy
        queued = []
        for s in plant:
            name = s.spec.name
            if s.per_tick or (k - phase[name]) % every[name] == 0:
                free += s.copies * frame[name]
                queued.append(name)
                if record:
                    resp[name] = max(resp.get(name, 0), free)
                    lat[name] = resp[name]
        ready = free
        late = lateness[k % n_exec] if lateness else 0
        # The hub puts a packet's frames on the wire by queuing time, then identifier (bus/model.py).
        for tq, _rank, name in sorted((max(late + t, ready), r, n) for t, r, n in sends[k % n_exec]):
            free = max(tq, free) + frame[name]
            queued.append(name)
            if record:
                resp[name] = max(resp.get(name, 0), free)
                lat[name] = max(lat.get(name, 0), free - tq)
        return free, queued

    end = max(play(k, 0, True)[0] for k in range(cycle))
    fits = end <= tick
    spilled: frozenset[str] | None = frozenset()
    if not fits and spill:
        spilled = _spilled(play, cycle, tick)
    return _Rounds(end, resp, lat, fits, spilled)


def _spilled(play: Callable[[int, int, bool], tuple[int, list[str]]], cycle: int, tick: int) -> frozenset[str] | None:
    """The messages queued in a tick that finds the bus still busy with earlier ticks' frames; None: every one
    (the leftover grows from cycle to cycle).

    The hub sends those leftover frames first, whatever their identifiers, which no response-time analysis of
    arbitrating nodes models. The traffic played is an upper bound (every resumable output in every frame, the
    cost model's bounds), and a tick ends no earlier for more or later frames, so a tick found idle here is.
    """
    names: set[str] = set()
    carry = 0
    for _ in range(4):  # a carry that settles does so in the first passes; one that does not keeps growing
        start = carry
        for k in range(cycle):
            end, queued = play(k, carry, False)
            if carry > 0:
                names.update(queued)
            carry = max(0, end - tick)
        if carry <= start:
            return frozenset(names)
    return None


def _bisect_scale(ok: Callable[[float], bool], scale: float, lo: float) -> float | None:
    """The smallest period scale for which ``ok`` holds (it holds for every larger one), by bisection."""
    hi = scale
    while not ok(hi):
        hi *= 2
        if hi > scale * 2**20:
            return None
    # The utilisation bound is a floor whatever the starting scale (a floor relative to hi, as there was, lies
    # above the answer when the search starts high: --period-scale 1e9); hi / 2**30 only when there is none.
    lo = min(lo, hi) if lo > 0 else hi / 2**30
    while hi - lo > 1e-4 * hi:
        mid = (lo + hi) / 2
        if ok(mid):
            hi = mid
        else:
            lo = mid
    return hi


def _utilisation_floor(tr: _Traffic, kw: dict[str, Any]) -> float:
    # Below this scale the lowest-priority level is loaded over 100 % (minimum spacings): never schedulable.
    timings = _timings(tr, 1.0, kw["fd"], kw["bitrate"], kw["data_bitrate"], 0, None)
    return bus_load([_as_rta(t) for t in timings], kw["bitrate"], kw["data_bitrate"])


def _breakdown(tr: _Traffic, scale: float, kw: dict[str, Any]) -> float | None:
    """The smallest period scale (every period and the minor frame times it) that is still schedulable.

    Bisection: for a fixed message set, schedulability only improves as every period grows.
    """
    return _bisect_scale(
        lambda s: _schedulable(_run(tr, scale=s, stop_at_miss=True, **kw)), scale, _utilisation_floor(tr, kw)
    )


def _lockstep_breakdown(tr: _Traffic, scale: float, kw: dict[str, Any]) -> float | None:
    def ok(s: float) -> bool:
        o = _run(tr, scale=s, stop_at_miss=True, **kw)
        rounds = _rounds(tr, o, kw["bitrate"], kw["data_bitrate"])
        return rounds is not None and rounds.schedulable(o.timings)

    return _bisect_scale(ok, scale, _utilisation_floor(tr, kw))


def _as_rta(t: MessageTiming) -> MessageTiming:
    # The response-time analysis counts the minimum spacing, not the mean.
    return MessageTiming(
        t.name, t.can_id, t.period_ns, length=t.length, extended=t.extended, fd=t.fd, brs=t.brs, copies=t.copies
    )


def _us(ns: int | None) -> float | None:
    return None if ns is None else round(ns / 1000, 3)


CPU_UNBOUNDED = "the onboard CPU's cost exceeds the minor frames: queuing time unbounded"


def _message_dict(
    r: MessageResult, t: MessageTiming, cpu_unbounded: bool, rounds: _Rounds | None, mode: str, o_tick_us: float = 0
) -> dict[str, Any]:
    unbounded = cpu_unbounded and r.sender == "FSW"
    exact = rounds is not None and rounds.fits  # the lockstep figures hold only then
    # Why wcrt_us bounds nothing the run measures (None: it does). In realtime the hub times packets in the
    # order they arrive, and a packet queued earlier in simulation time can arrive after one queued later.
    no_bound = None
    if r.wcrt_ns is None:
        no_bound = r.reason or "no finite response time"
    elif unbounded:
        no_bound = CPU_UNBOUNDED
    elif cpu_unbounded:
        # the plant's frames wait behind the flight software's, queued ever later and timed in arrival order
        no_bound = "the onboard CPU's cost exceeds the minor frames: the hub times the late software frames first"
    elif mode not in ("lockstep", "catalogue"):
        no_bound = f"mode {mode}: frames are queued at the host's times and timed in arrival order (no bound)"
    elif rounds is not None and not rounds.fits and (rounds.spilled is None or r.name in rounds.spilled):
        # The analysis assumes every pending frame arbitrates; the hub sends a packet still waiting at the next
        # tick before that tick's frames whatever their identifiers, so R may be exceeded (SYNC by the leftover).
        no_bound = (
            f"lockstep: a tick's traffic (up to {rounds.end_ns / 1e3:g} µs) does not fit in the {o_tick_us:g} µs "
            "minor frame and this message is queued while the hub still sends the previous tick's frames"
            + (" (the leftover grows)" if rounds.spilled is None else "")
        )
    return {
        "id": f"{r.can_id:#x}",
        "can_id": r.can_id,
        "extended": r.extended,
        "fd": t.fd,
        "sender": r.sender,
        "period_ms": r.period_ns / 1e6,
        "load_period_ms": r.load_period_ns / 1e6,
        "copies": t.copies,
        "c_us": _us(r.c_ns),
        "offset_us": _us(r.offset_ns),
        "jitter_us": _us(r.jitter_ns),
        "queuing_max_us": _us(r.offset_ns + r.jitter_ns),  # latest queuing after the nominal release
        "blocking_us": _us(r.blocking_ns),
        "interference_us": _us(r.interference_ns),
        "errors_us": _us(r.errors_ns),
        "wcrt_us": _us(r.wcrt_ns),
        "deadline_us": _us(r.deadline_ns),
        "slack_us": _us(r.slack_ns),
        "load_pct": round(100 * r.load, 4),
        "instances": r.instances,
        "busy_period_us": _us(r.busy_period_ns),
        "schedulable": r.schedulable and not unbounded,
        "reason": CPU_UNBOUNDED if unbounded else r.reason,
        "no_bound": no_bound,
        "lockstep_wcrt_us": _us(rounds.response_ns.get(r.name)) if rounds is not None and exact else None,
        "lockstep_latency_us": _us(rounds.latency_ns.get(r.name)) if rounds is not None and exact else None,
    }


def analyze_traffic(
    tr: _Traffic,
    *,
    fd: bool = False,
    bitrate: int | None = None,
    data_bitrate: int | None = None,
    period_scale: float = 1.0,
    errors: ErrorModel | None = None,
    breakdown: bool = False,
) -> dict[str, Any]:
    br = int(bitrate if bitrate is not None else tr.bitrate)
    dbr = int(data_bitrate if data_bitrate is not None else tr.data_bitrate)
    _check_options(br, dbr, period_scale)
    kw: dict[str, Any] = {"fd": fd, "bitrate": br, "data_bitrate": dbr, "errors": errors}
    o = _run(tr, scale=period_scale, **kw)
    rounds = _rounds(tr, o, br, dbr, spill=True)
    by_name = {t.name: t for t in o.timings}
    tick_us = (o.tick_ns or 0) / 1e3
    messages = {
        r.name: _message_dict(r, by_name[r.name], o.lateness is None, rounds, tr.mode, tick_us)
        for r in o.analysis.results
    }
    notes = list(tr.notes)
    if rounds is not None and not rounds.fits:
        notes.append(
            "a tick's traffic can still be on the wire at the next tick: the emulated bus (hub) then sends the "
            "frames left waiting before the next tick's whatever their IDs (bus/model.py), so measured "
            "latencies may exceed the response-time bounds"
        )
    elif o.tick_ns is not None and rounds is None:
        notes.append("lockstep timing not computed (the CPU's cost exceeds the minor frames, or the cycle is too long)")
    if errors is not None and rounds is not None:
        notes.append("the lockstep timing leaves errors out")
    lockstep = None
    if rounds is not None:
        lockstep = {
            "round_end_us": _us(rounds.end_ns),
            "fits": rounds.fits,
            "schedulable": rounds.schedulable(o.timings),
        }
    out: dict[str, Any] = {
        "scenario": tr.name,
        "mode": tr.mode,
        "bitrate": br,
        "data_bitrate": dbr,
        "fd": fd,
        "period_scale": period_scale,
        "tick_ms": None if o.tick_ns is None else o.tick_ns / 1e6,
        "error_model": None
        if errors is None
        else {"t_error_ms": errors.t_error_ns / 1e6, "rate_hz": 1e9 / errors.t_error_ns, "n_burst": errors.n_burst},
        "load_pct": round(100 * o.analysis.load, 4),
        "schedulable": all(m["schedulable"] for m in messages.values()),
        "worst_slack_us": min((m["slack_us"] for m in messages.values() if m["slack_us"] is not None), default=None),
        # null when there is no bound: a plant frame misses its deadline, so the inputs may never be in
        "ready_us": _us(o.ready_ns) if o.tick_ns is not None and o.ready_bounded else None,
        "ready_bounded": o.ready_bounded if o.tick_ns is not None else None,
        # The hub's packet order is the arbitration order while nothing is left waiting at the next tick.
        "hub_order_ok": None if rounds is None else rounds.fits,
        "lockstep": lockstep,
        "messages": messages,
        "notes": notes,
    }
    if breakdown:
        s = _breakdown(tr, period_scale, kw)
        out["breakdown"] = {
            "period_scale": None if s is None else round(s, 5),
            "rate_factor": None if s is None else round(1 / s, 4),
            "tick_ms": None if s is None or tr.tick_ns is None else round(tr.tick_ns * s / 1e6, 5),
        }
        if lockstep is not None:
            ls = _lockstep_breakdown(tr, period_scale, kw)
            lockstep["breakdown_period_scale"] = None if ls is None else round(ls, 5)
            lockstep["breakdown_tick_ms"] = (
                None if ls is None or tr.tick_ns is None else round(tr.tick_ns * ls / 1e6, 5)
            )
    return out


def _check_options(bitrate: int, data_bitrate: int, period_scale: float) -> None:
    lo, hi = BITRATE_RANGE
    if not lo <= bitrate <= hi:
        raise ConfigError(f"--bitrate {bitrate}: must be {lo}..{hi} bit/s (the nominal CAN rate)")
    lo, hi = DATA_BITRATE_RANGE
    if not lo <= data_bitrate <= hi:
        raise ConfigError(f"--data-bitrate {data_bitrate}: must be {lo}..{hi} bit/s")
    if not (math.isfinite(period_scale) and period_scale > 0):
        raise ConfigError(f"--period-scale {period_scale}: must be a positive number")


def analyze_scenario(resolved: dict[str, Any] | None, catalogue: Catalogue, **options: Any) -> dict[str, Any]:
    """The analysis as a dict (what ``--json`` prints); ``resolved`` None: the catalogue's periodic messages.

    ``catalogue``: as the processes load it (``scenario_catalogue(resolved)``; one loaded otherwise is
    reloaded so). Options: fd, bitrate, data_bitrate, period_scale (every period and the minor frame
    times it; explicit deadlines stay), errors (an ``ErrorModel``), breakdown (also search the
    smallest schedulable period scale, about a second; default False).
    """
    tr = _catalogue_traffic(catalogue) if resolved is None else _scenario_traffic(resolved, catalogue)
    return analyze_traffic(tr, **options)


def format_table(d: dict[str, Any]) -> str:
    head = (
        f"{'message':<15} {'ID':>6} {'from':<5} {'period ms':>9} {'C µs':>7} {'O µs':>7} {'J µs':>7} {'B µs':>6} "
        f"{'R µs':>9} {'D µs':>9} {'slack µs':>9} {'load %':>7} {'Q':>3} {'lockstep µs':>11}"
    )
    what = f"scenario {d['scenario']}" if d["scenario"] else "catalogue"
    fd = f", CAN FD with BRS at {d['data_bitrate'] / 1e6:g} Mbit/s" if d["fd"] else ""
    scale = f", periods x {d['period_scale']:g}" if d["period_scale"] != 1 else ""
    tick = f", minor frame {d['tick_ms']:g} ms" if d["tick_ms"] is not None else ""
    lines = [f"CAN response times, {what}: {d['bitrate'] / 1e6:g} Mbit/s{fd}{tick}{scale}"]
    if d["error_model"]:
        e = d["error_model"]
        lines.append(f"errors: a burst of {e['n_burst']}, then one every {e['t_error_ms']:g} ms")
    lines += [head, "-" * len(head)]

    def num(v: float | None, width: int) -> str:
        return f"{'-':>{width}}" if v is None else f"{v:>{width}.1f}"

    for name, m in d["messages"].items():
        flag = ""
        if not m["schedulable"]:
            flag = "  MISS" + (f" ({m['reason']})" if m["reason"] != "misses its deadline" else "")
        elif m.get("no_bound"):
            flag = "  no bound"
        lines.append(
            f"{name:<15} {m['id']:>6} {m['sender']:<5} {m['period_ms']:>9g} {m['c_us']:>7.1f} {m['offset_us']:>7.1f} "
            f"{m['jitter_us']:>7.1f} {m['blocking_us']:>6.1f} {num(m['wcrt_us'], 9)} {m['deadline_us']:>9.1f} "
            f"{num(m['slack_us'], 9)} {m['load_pct']:>7.3f} {m['instances']:>3} {num(m['lockstep_wcrt_us'], 11)}{flag}"
        )
    lines.append("")
    verdict = "every message meets its deadline" if d["schedulable"] else "SOME MESSAGES MISS THEIR DEADLINES"
    lines.append(f"bus load {d['load_pct']:.3f} %; classic analysis: {verdict}")
    if d.get("ready_us") is not None:
        lines.append(f"flight-software inputs in at most {d['ready_us']:g} µs after the tick")
    elif d.get("ready_bounded") is False:
        lines.append("flight-software inputs: NO BOUND (a plant frame misses its deadline, so they may never be in)")
    bd = d.get("breakdown")
    if bd:
        if bd["period_scale"] is None:
            lines.append("breakdown: not schedulable at any period scale")
        else:
            tick_txt = f" (minor frame {bd['tick_ms']:g} ms)" if bd["tick_ms"] is not None else ""
            lines.append(
                f"breakdown: schedulable down to the scenario's periods x {bd['period_scale']:g}{tick_txt}, "
                f"i.e. rates x {bd['rate_factor']:g}"
            )
    ls = d.get("lockstep")
    if ls:
        fits = "fits in" if ls["fits"] else "DOES NOT FIT in"
        down = f"; it would down to a {ls['breakdown_tick_ms']:g} ms one" if ls.get("breakdown_tick_ms") else ""
        lines.append(
            f"lockstep: the busiest tick's traffic ends {ls['round_end_us']:g} µs after the tick, {fits} the "
            f"{d['tick_ms'] * 1000:g} µs minor frame{down}"
        )
    # one line per reason: why these R bound nothing the run measures (the MISS reasons are on their rows)
    unbounded: dict[str, list[str]] = {}
    for name, m in d["messages"].items():
        if m.get("no_bound") and m["no_bound"] != m["reason"]:
            unbounded.setdefault(m["no_bound"], []).append(name)
    lines += [f"no bound: {', '.join(names)}: {why}" for why, names in unbounded.items()]
    lines += [f"note: {n}" for n in d["notes"]]
    return "\n".join(lines)


def main_bus_analyze(
    scenario: str | None,
    *,
    as_json: bool = False,
    sets: list[str] | None = None,
    fd: bool = False,
    bitrate: int | None = None,
    data_bitrate: int | None = None,
    period_scale: float = 1.0,
    error_rate: float | None = None,
    error_burst: int = 0,
) -> int:
    """``fswemu bus analyze``: 0 every message meets its deadline, 1 some does not, 2 bad input."""
    from tools.scenario import load_scenario

    try:
        errors = None
        if error_rate is not None:
            if not (math.isfinite(error_rate) and error_rate > 0):
                raise ConfigError(f"--error-rate {error_rate}: must be a positive number of errors per second")
            if error_burst < 0:
                raise ConfigError(f"--error-burst {error_burst}: must not be negative")
            errors = ErrorModel(max(1, round(1e9 / error_rate)), error_burst)
        elif error_burst:
            raise ConfigError("--error-burst needs --error-rate")
        resolved: dict[str, Any] | None = None
        if scenario is None:
            if sets:
                raise ConfigError("--set needs a scenario")
            catalogue = load_catalogue()
        else:
            resolved = load_scenario(scenario, sets or []).resolved
            catalogue = scenario_catalogue(resolved)
        d = analyze_scenario(
            resolved,
            catalogue,
            fd=fd,
            bitrate=bitrate,
            data_bitrate=data_bitrate,
            period_scale=period_scale,
            errors=errors,
            breakdown=True,
        )
    except ValueError as exc:  # ConfigError and CatalogueError are ValueErrors; each names its file and key
        print(f"fswemu bus analyze: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(d, indent=2) if as_json else format_table(d))
    return 0 if d["schedulable"] else 1
