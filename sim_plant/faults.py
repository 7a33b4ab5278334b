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
    def __init__(self, catalogue: Catalogue, seed: int, on_event: EventFn) -> None:
        self.catalogue = catalogue
        self.seed = seed
        self.on_event = on_event
        self.armed: list[_Armed] = []
        self._stall_ns = 0  # the plant_stall that fired last: its own duration, not the longest one's
        self._last_frame: dict[str, tuple[bytes, int]] = {}  # per message: last data sent and its counter
        self._messages = [m.name for m in catalogue.messages]
        self._signals = {m.name: [s.name for s in m.signals if s.name != "counter"] for m in catalogue.messages}

    @property
    def any(self) -> bool:
        return bool(self.armed)

    def add(self, raw: dict[str, Any], where: str, now_ns: int) -> Fault | None:
        """Arm one fault if it is the plant's; run-time faults (no at_s) start at ``now_ns``."""
        fault = parse_fault(raw, where, messages=self._messages, signals=self._signals)
        if fault.owner != "plant":
            return None
        if fault.at_ns is None:
            fault = fault.at(now_ns)
        n = len(self.armed)
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, 0x46415554, n]))  # "FAUT"
        self.armed.append(_Armed(fault, rng))
        return fault

    def _tick_state(self, t_ns: int) -> None:
        for a in self.armed:
            f = a.fault
            if not a.started and a.covers(t_ns):
                a.started = True
                self.on_event(2, f"injected_{f.kind}", f"injected {f.describe()}", t_ns)
            elif a.started and not a.end_logged and (a.ended or (f.duration_ns and not a.covers(t_ns))):
                # a one-shot fault (or a stall) ended in the tick it hit: its end is logged at the next tick
                a.ended = a.end_logged = True
                self.on_event(2, "fault_end", f"fault over: {f.describe()}", t_ns)

    def begin_tick(self, t_ns: int) -> str:
        """Start of a tick: report faults that begin or end; returns 'crash', 'stall' or ''."""
        self._tick_state(t_ns)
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
