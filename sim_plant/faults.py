"""The plant's share of the fault catalogue: sensor, SYNC and plant faults (bus/faults.py has the table).

Sensor faults act on a message's values before they are encoded, the way a failing sensor would:
- stale: the sensor re-sends its last frame, rolling counter and all (its processor has hung);
- stuck: the values freeze at what they were when the fault began; the counter still advances;
- bias: a constant offset on the signal(s); noise: extra white noise of ``sigma`` on them;
- nan: the sensor computes NaN. A scaled-integer field cannot carry NaN, so the frame carries the
  field's not-available pattern, its raw full scale (J1939's convention), which no good sample uses.
SYNC faults: sync_lost leaves SYNC out of the tick's packet; sync_noise puts a wrong tick number in
it (a random non-zero offset within +-spread). Plant faults: plant_crash ends the process at once
(status 70, after the records so far are flushed); plant_stall stops it for ``duration_s`` of wall time.

Every random draw comes from a generator seeded by the run's seed and the fault's place in the list,
so a fault run is as reproducible as any other run.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bus.catalogue import Catalogue, MessageSpec
from bus.faults import Fault, FaultError, parse_fault

PLANT_CRASH_STATUS = 70
SENSOR = ("stale", "stuck", "bias", "noise", "nan")

EventFn = Callable[[int, str, str, int], None]  # level, name, text, t_ns


@dataclass
class _Armed:
    fault: Fault
    rng: np.random.Generator
    started: bool = False
    ended: bool = False
    end_logged: bool = False
    frozen: dict[str, tuple[float, ...]] = field(default_factory=dict)  # stuck: values at the start

    def covers(self, t_ns: int) -> bool:
        f = self.fault
        at = f.at_ns or 0
        if f.duration_ns == 0:
            return t_ns >= at and not self.ended
        return at <= t_ns < at + f.duration_ns


class PlantFaults:
    def __init__(
        self,
        catalogue: Catalogue,
        seed: int,
        on_event: EventFn,
        *,
        sends: Sequence[MessageSpec] | None = None,
        tick_ns: int = 0,
        end_ns: int | None = None,
    ) -> None:
        """``sends``: the sensor messages this plant sends; ``tick_ns``, ``end_ns``: its tick and the run's end.
        Given, a fault that could not act in this run (a message it never sends, a window without a tick or a
        send, a start past the end) is refused when it is added, rather than logged as injected while nothing
        changes; left out, every catalogue message is taken (unit tests of the fault effects)."""
        self.catalogue = catalogue
        self.seed = seed
        self.on_event = on_event
        self._sends = None if sends is None else {m.name: m for m in sends}
        self.tick_ns = tick_ns
        self.end_ns = end_ns
        self.armed: list[_Armed] = []
        self._stall_ns = 0  # the plant_stall that fired last: its own duration, not the longest one's
        self._last_frame: dict[str, tuple[bytes, int]] = {}  # per message: last data sent and its counter
        self._messages = [m.name for m in catalogue.messages]
        self._signals = {m.name: [s.name for s in m.signals if s.name != "counter"] for m in catalogue.messages}

    @property
    def any(self) -> bool:
        return bool(self.armed)

    def add(self, raw: dict[str, Any], where: str, now_ns: int, *, request: bool = False) -> Fault | None:
        """Arm one fault if it is the plant's; run-time faults (no at_s) start at ``now_ns``, the first instant
        the plant can still act at. FaultError (nothing armed) for one that could not act; ``request``: a
        run-time request, also refused when it would repeat a fault already armed."""
        fault = parse_fault(raw, where, messages=self._messages, signals=self._signals)
        if fault.owner != "plant":
            return None
        if fault.at_ns is None:
            fault = fault.at(now_ns)
        self._check_can_act(fault, where, now_ns)
        if request:
            self._check_not_repeated(fault, where)
        n = len(self.armed)
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0x46415554, n]))  # "FAUT"
        self.armed.append(_Armed(fault, rng))
        return fault

    def _check_can_act(self, f: Fault, where: str, now_ns: int) -> None:
        # the same rules, and words, as tools/inject.py check_fault_in_run: there for a run's directory and a
        # scenario, here for what reaches the plant any other way (a bare socket, a MAVLink command)
        msg = f.params.get("message")
        spec = None
        if msg is not None and self._sends is not None:
            if msg == "SYNC":
                raise FaultError(
                    f"{where}: message = 'SYNC' is the lockstep's time, not a sensor (sync_lost, sync_noise)"
                )
            spec = self._sends.get(str(msg))
            if spec is None:
                sent = ", ".join(sorted(self._sends)) or "none"
                raise FaultError(f"{where}: this run's plant does not send {msg} (it sends {sent})")
        at = f.at_ns or 0
        if self.end_ns is not None and at >= self.end_ns:
            raise FaultError(
                f"{where}: at_s = {at / 1e9:g} is at or after the run's end ({self.end_ns / 1e9:g} s): it would never "
                "happen"
            )
        if not self.tick_ns:
            return
        first, every = self._first_instant(f, spec, max(at, now_ns))
        sent = f"{msg} is sent" if every != self.tick_ns else "the plant ticks"
        if f.duration_ns > 0 and first >= at + f.duration_ns:
            raise FaultError(
                f"{where}: the window at_s = {at / 1e9:g}, duration_s = {f.duration_ns / 1e9:g} holds no "
                f"instant the fault can act at ({sent} every {every / 1e6:g} ms; the next is {first / 1e9:g} s)"
            )
        if self.end_ns is not None and first >= self.end_ns:
            raise FaultError(
                f"{where}: the fault could first act at {first / 1e9:g} s ({sent} every {every / 1e6:g} ms), at or "
                f"after the run's end ({self.end_ns / 1e9:g} s): it would never happen"
            )

    def _first_instant(self, f: Fault, spec: MessageSpec | None, start_ns: int) -> tuple[int, int]:
        """The first instant at or after ``start_ns`` the fault can act at (a tick; a sensor fault: a send of its
        message), and how often such instants come."""
        tick = self.tick_ns
        if spec is not None and spec.period_ns and not spec.per_tick:
            n = -(-(start_ns - spec.offset_ns) // spec.period_ns)
            return spec.offset_ns + n * spec.period_ns, spec.period_ns
        return -(-start_ns // tick) * tick, tick

    def _check_not_repeated(self, f: Fault, where: str) -> None:
        # a request sent twice (a retry after "no answer from the hub", a ground command resent) would log its
        # fault twice and, for a bias, noise or stall, act twice: the second is refused; stacking faults on
        # purpose is a different fault (a bias of the sum), or one with another window
        for a in self.armed:
            if a.ended or a.end_logged:
                continue
            if a.fault == f:
                raise FaultError(f"{where}: {f.describe()} is already armed: an identical fault is not armed twice")
            if f.kind == "plant_crash" and a.fault.kind == "plant_crash" and (a.fault.at_ns or 0) <= (f.at_ns or 0):
                raise FaultError(
                    f"{where}: {f.describe()} would never happen: the plant is to crash already, {a.fault.describe()}"
                )

    def _tick_state(self, t_ns: int, crash_ns: int | None = None) -> None:
        for a in self.armed:
            f = a.fault
            if not a.started and a.covers(t_ns):
                a.started = True
                text = f"injected {f.describe()}"
                t_ev = t_ns
                if f.kind == "plant_crash" and crash_ns is not None and crash_ns != t_ns:
                    # lockstep: the plant dies before tick t_ns's SYNC goes out, nothing of that tick is sent or
                    # logged; what the flight software sees lost is the tick before (plant_lost stamped there)
                    t_ev = crash_ns
                    text += f": the plant dies after its tick at {crash_ns / 1e9:g} s, before the next"
                self.on_event(2, f"injected_{f.kind}", text, t_ev)
            elif a.started and not a.end_logged and (a.ended or (f.duration_ns and not a.covers(t_ns))):
                # a one-shot fault (or a stall) ended in the tick it hit: its end is logged at the next tick
                a.ended = a.end_logged = True
                self.on_event(2, "fault_end", f"fault over: {f.describe()}", t_ns)

    def begin_tick(self, t_ns: int, crash_ns: int | None = None) -> str:
        """Start of a tick: report faults that begin or end; returns 'crash', 'stall' or ''. ``crash_ns``: the
        simulated time a crash at this tick happens at, when not ``t_ns`` (its event is stamped there)."""
        self._tick_state(t_ns, crash_ns)
        for a in self.armed:
            k = a.fault.kind
            if k in ("plant_crash", "plant_stall") and a.started and not a.ended:
                a.ended = True
                self._stall_ns = a.fault.duration_ns
                return "crash" if k == "plant_crash" else "stall"
        return ""

    def stall_s(self) -> float:
        """Wall seconds the stall begin_tick just reported lasts."""
        return self._stall_ns / 1e9

    def sync_tick(self, k: int, t_ns: int) -> int | None:
        """The tick number SYNC k carries (None: SYNC lost)."""
        for a in self.armed:
            f = a.fault
            if f.kind in ("sync_lost", "sync_noise") and a.covers(t_ns):
                if f.duration_ns == 0:
                    a.ended = True
                if f.kind == "sync_lost":
                    return None
                spread = int(f.params["spread"])
                off = 0
                while off == 0:
                    off = int(a.rng.integers(-spread, spread + 1))
                return k + off if k + off >= 0 else k - off  # reflected at 0: always a wrong tick
        return k

    def sensor(
        self, spec: MessageSpec, vals: Sequence[float], t_ns: int, counter: int
    ) -> tuple[Sequence[float], int, bytes | None]:
        """Apply the sensor faults on ``spec`` at ``t_ns``: (values, counter, or the exact frame to resend)."""
        name = spec.name
        out = list(vals)
        resend: bytes | None = None
        for a in self.armed:
            f = a.fault
            if f.kind not in SENSOR or f.params.get("message") != name or not a.covers(t_ns):
                continue
            if f.duration_ns == 0:
                a.ended = True
            sig = str(f.params.get("signal") or "")
            idx = self._indices(spec, sig)
            if f.kind == "stale":
                last = self._last_frame.get(name)
                if last is not None:
                    resend = last[0]
                    counter = last[1]
            elif f.kind == "stuck":
                held = a.frozen.setdefault(name, tuple(out))
                for i in idx:
                    out[i] = held[i]
            elif f.kind == "bias":
                for i in idx:
                    out[i] += float(f.params["bias"])
            elif f.kind == "noise":
                for i in idx:
                    out[i] += float(f.params["sigma"]) * float(a.rng.standard_normal())
            elif f.kind == "nan":
                for i in idx:
                    out[i] = math.nan
        # NaN has no scaled-integer code: the field's not-available pattern (raw full scale) stands for it.
        sigs = [s for s in spec.signals if s.name != "counter"]
        for i, v in enumerate(out):
            if isinstance(v, float) and math.isnan(v):
                s = sigs[i]
                out[i] = (s.raw_min if s.signed else s.raw_max) * s.scale + s.offset
        return out, counter, resend

    def sent(self, name: str, data: bytes, counter: int) -> None:
        self._last_frame[name] = (data, counter)

    @staticmethod
    def _indices(spec: MessageSpec, signal: str) -> list[int]:
        names = [s.name for s in spec.signals if s.name != "counter"]
        if not signal:
            return list(range(len(names)))
        return [names.index(signal)]


__all__ = ["PLANT_CRASH_STATUS", "FaultError", "PlantFaults"]
