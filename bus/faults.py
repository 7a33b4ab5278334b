"""The fault-injection catalogue: what can be broken, who breaks it, and how a fault is written down.

A fault is a flat table, the same in a scenario (``[[inject]]``), on the command line
(``fswemu inject``) and in a ground command (MAVLink ``MAV_CMD_USER_1``)::

    kind = "drop"          # one of FAULT_KINDS
    at_s = 2.0             # simulation time it starts (absent at run time: at once)
    duration_s = 0.5       # how long it lasts (0: one occurrence)
    message = "AIR_RATES"  # bus and sensor faults: the catalogue message hit
    ...                    # the kind's own keys (KIND_KEYS)

Each kind is applied by the component that owns what breaks (``OWNER``): the hub for bus
faults, the plant for sensor, SYNC and plant faults, the flight software for overruns. The
flight software is never told that a fault was injected: it has to notice, which is the point.
Pure module (no I/O): validation and the table only.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

BUS_KINDS = ("drop", "corrupt", "delay", "babble", "bus_off")
SENSOR_KINDS = ("stale", "stuck", "bias", "noise", "nan")
TIMING_KINDS = ("overrun", "sync_lost", "sync_noise")
PLANT_KINDS = ("plant_crash", "plant_stall")
FAULT_KINDS = BUS_KINDS + SENSOR_KINDS + TIMING_KINDS + PLANT_KINDS

OWNER = {
    **dict.fromkeys(BUS_KINDS, "hub"),
    **dict.fromkeys(SENSOR_KINDS, "plant"),
    "overrun": "fsw",
    "sync_lost": "plant",
    "sync_noise": "plant",
    **dict.fromkeys(PLANT_KINDS, "plant"),
}

# Keys every fault may have, and each kind's own (with defaults; None: required).
COMMON_KEYS = ("kind", "at_s", "duration_s")
KIND_KEYS: dict[str, dict[str, Any]] = {
    "drop": {"message": None},
    "corrupt": {"message": None, "attempts": 1},
    "delay": {"message": None, "delay_ms": None},
    "babble": {"id": 0},
    "bus_off": {"node": None},
    "stale": {"message": None},
    "stuck": {"message": None, "signal": ""},
    "bias": {"message": None, "signal": "", "bias": None},
    "noise": {"message": None, "signal": "", "sigma": None},
    "nan": {"message": None, "signal": ""},
    "overrun": {"task": None, "extra_us": None, "frames": []},
    "sync_lost": {},
    "sync_noise": {"spread": 1000},
    "plant_crash": {},
    "plant_stall": {},
}
# The kind's magnitude: what param3 of the MAVLink fault command sets.
MAGNITUDE_KEY = {
    "corrupt": "attempts",
    "delay": "delay_ms",
    "bias": "bias",
    "noise": "sigma",
    "overrun": "extra_us",
    "sync_noise": "spread",
}
# Messages bus faults leave alone in lockstep: FRAME_DONE is the simulation's handshake, not flight
# traffic (a real flight computer sends none), and SYNC is the plant's to lose (sync_lost, sync_noise).
HANDSHAKE_MESSAGES = ("SYNC", "FRAME_DONE")


class FaultError(ValueError):
    """A fault description that cannot be applied; the text names the entry and the key."""


@dataclass(frozen=True)
class Fault:
    kind: str
    at_ns: int | None  # None: at once (run-time injection)
    duration_ns: int
    params: Mapping[str, Any] = field(default_factory=dict)

    @property
    def owner(self) -> str:
        return OWNER[self.kind]

    def active(self, t_ns: int) -> bool:
        """True while the fault is in force at ``t_ns`` (a zero duration: its first instant only)."""
        if self.at_ns is None:
            return False
        if self.duration_ns == 0:
            return t_ns == self.at_ns
        return self.at_ns <= t_ns < self.at_ns + self.duration_ns

    def at(self, t_ns: int) -> Fault:
        """The same fault anchored at ``t_ns`` (a run-time injection, when its owner takes it up)."""
        return Fault(self.kind, t_ns, self.duration_ns, self.params)

    def describe(self) -> str:
        extra = ", ".join(f"{k}={v}" for k, v in self.params.items() if v not in ("", [], None))
        when = "at once" if self.at_ns is None else f"at {self.at_ns / 1e9:g} s"
        span = f" for {self.duration_ns / 1e9:g} s" if self.duration_ns else ""
        return f"{self.kind} {when}{span}" + (f" ({extra})" if extra else "")

    def as_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"kind": self.kind, "duration_s": self.duration_ns / 1e9, **self.params}
        if self.at_ns is not None:
            d["at_s"] = self.at_ns / 1e9
        return d


# The longest simulated time a fault's times may name (about 116 days): simulation time is integer ns, and
# a value past any run (1e300 s) is a typo, not a plan.
MAX_FAULT_TIME_S = 1e7
# sync_noise: the largest tick error. SYNC's tick is a 32-bit field, so a larger offset only wraps; and the
# plant draws it as a 64-bit integer (1e300 would not fit).
MAX_SYNC_SPREAD = 2**31
# overrun: the most extra CPU per activation, 1 s. The executive burns it for real (lockstep too), and
# fswemu run takes 60 s without a packet for a hung run (tools/run.py NO_PROGRESS_TIMEOUT_S); the bound also
# stays below the stall warning ([monitor] stall_warn_s, 2 s), so an overrun reads as an overrun.
MAX_OVERRUN_EXTRA_US = 1e6
# time-like keys and their scale to seconds
_TIME_KEYS = {"at_s": 1.0, "duration_s": 1.0, "delay_ms": 1e-3, "extra_us": 1e-6}


def _number(where: str, key: str, v: Any, minimum: float | None = 0.0) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise FaultError(f"{where}: {key} = {v!r} must be a finite number")
    if minimum is not None and v < minimum:
        raise FaultError(f"{where}: {key} = {v!r} must be >= {minimum:g}")
    scale = _TIME_KEYS.get(key)
    if scale is not None and v * scale > MAX_FAULT_TIME_S:
        raise FaultError(f"{where}: {key} = {v!r} is longer than any run (at most {MAX_FAULT_TIME_S / scale:g})")
    return float(v)


def parse_fault(
    raw: Mapping[str, Any],
    where: str = "fault",
    *,
    messages: Sequence[str] | None = None,
    signals: Mapping[str, Sequence[str]] | None = None,
    nodes: Sequence[str] | None = None,
    tasks: Sequence[str] | None = None,
) -> Fault:
    """Validate one fault table. ``messages``/``signals``/``nodes``/``tasks``: what names may be used
    (checked when given). Errors are FaultError naming ``where`` and the key."""
    if not isinstance(raw, Mapping):
        raise FaultError(f"{where}: a fault is a table, got {type(raw).__name__}")
    kind = raw.get("kind")
    if kind not in FAULT_KINDS:
        raise FaultError(f"{where}: kind = {kind!r} is not a fault kind (known: {', '.join(FAULT_KINDS)})")
    own = KIND_KEYS[kind]
    unknown = sorted(set(raw) - set(COMMON_KEYS) - set(own))
    if unknown:
        allowed = ", ".join([*COMMON_KEYS, *own])
        names = ", ".join(repr(k) for k in unknown)
        raise FaultError(
            f"{where}: unknown key{'s' if len(unknown) > 1 else ''} {names} for kind {kind!r} (allowed: {allowed})"
        )
    at = raw.get("at_s")
    at_ns = None if at is None else round(_number(where, "at_s", at) * 1e9)
    dur_ns = round(_number(where, "duration_s", raw.get("duration_s", 0.0)) * 1e9)
    params: dict[str, Any] = {}
    for key, default in own.items():
        if key not in raw:
            if default is None and not (kind == "overrun" and key == "frames"):
                raise FaultError(f"{where}: kind {kind!r} needs {key}")
            params[key] = default
            continue
        v = raw[key]
        if key in ("message", "signal", "node", "task"):
            if not isinstance(v, str):
                raise FaultError(f"{where}: {key} = {v!r} must be a name")
        elif key == "frames":
            if not isinstance(v, list) or any(isinstance(f, bool) or not isinstance(f, int) or f < 0 for f in v):
                raise FaultError(f"{where}: frames = {v!r} must be a list of minor-frame indices")
        elif key in ("attempts", "id", "spread"):
            # finite first: int() of inf or nan raises, and the user gets a traceback instead of the key
            if (
                isinstance(v, bool)
                or not isinstance(v, int | float)
                or (isinstance(v, float) and not math.isfinite(v))
                or v != int(v)
                or v < 0
            ):
                raise FaultError(f"{where}: {key} = {v!r} must be a non-negative integer")
            v = int(v)
        elif key == "bias":
            v = _number(where, key, v, minimum=None)
        else:
            v = _number(where, key, v)
        params[key] = v
    if kind == "babble" and not 0 <= params["id"] <= 0x1FFFFFFF:
        raise FaultError(f"{where}: id = {params['id']:#x} is not a CAN identifier")
    if kind == "corrupt" and not 1 <= params["attempts"] <= 32:
        raise FaultError(f"{where}: attempts = {params['attempts']} must be 1..32 (failed attempts per frame)")
    if kind == "sync_noise" and not 1 <= params["spread"] <= MAX_SYNC_SPREAD:
        raise FaultError(f"{where}: spread = {raw.get('spread')!r} must be 1..{MAX_SYNC_SPREAD} ticks")
    if kind == "overrun" and params["extra_us"] > MAX_OVERRUN_EXTRA_US:
        raise FaultError(
            f"{where}: extra_us = {params['extra_us']:g} is more than {MAX_OVERRUN_EXTRA_US:g} µs "
            "(the extra CPU is really burnt: a longer one looks like a hung run to the runner's watchdog)"
        )
    msg = params.get("message")
    if msg is not None and messages is not None and msg not in messages:
        raise FaultError(f"{where}: message = {msg!r} is not in the catalogue")
    if kind in BUS_KINDS and msg in HANDSHAKE_MESSAGES:
        raise FaultError(
            f"{where}: message = {msg!r} is the lockstep handshake; use kind 'sync_lost' or 'sync_noise' for SYNC"
        )
    sig = params.get("signal")
    if sig and signals is not None and msg is not None and sig not in signals.get(msg, ()):
        known = ", ".join(signals.get(msg, ()))
        raise FaultError(f"{where}: signal = {sig!r} is not a signal of {msg} (signals: {known})")
    node = params.get("node")
    if node is not None and nodes is not None and node not in nodes:
        raise FaultError(f"{where}: node = {node!r} is not on the bus (nodes: {', '.join(nodes)})")
    task = params.get("task")
    if task is not None and tasks is not None and task not in tasks:
        raise FaultError(f"{where}: task = {task!r} is not in the schedule (scheduled: {', '.join(tasks)})")
    return Fault(kind, at_ns, dur_ns, params)


# -- the MAVLink fault command (MAV_CMD_USER_1) -------------------------------------------------
MAV_CMD_INJECT_FAULT = 31010  # MAV_CMD_USER_1


def fault_from_command(
    params: Sequence[float], message_names: Mapping[int, str], node_names: Mapping[int, str], task_names: Sequence[str]
) -> dict[str, Any]:
    """A fault table from COMMAND_LONG param1..7 of MAV_CMD_USER_1 (raises FaultError if it makes none).

    param1: index in FAULT_KINDS; param2: duration_s; param3: the kind's magnitude (MAGNITUDE_KEY);
    param4: CAN ID of the target message (bus and sensor faults), node id (bus_off), babble ID,
    or task index (overrun). Sensor faults from a command hit every signal of the message.
    """
    p = list(params) + [0.0] * (7 - len(params))
    if any(not math.isfinite(x) for x in p[:5]):
        raise FaultError("fault command: param1..5 must be finite")
    ki = int(p[0])
    if ki != p[0] or not 0 <= ki < len(FAULT_KINDS):
        raise FaultError(f"fault command: param1 = {p[0]:g} is not a fault kind index (0..{len(FAULT_KINDS) - 1})")
    kind = FAULT_KINDS[ki]
    out: dict[str, Any] = {"kind": kind, "duration_s": p[1]}
    own = KIND_KEYS[kind]
    if kind in MAGNITUDE_KEY:
        key = MAGNITUDE_KEY[kind]
        out[key] = int(p[2]) if key in ("attempts", "spread") else p[2]
    target = int(p[3])
    if "message" in own:
        if target not in message_names:
            raise FaultError(f"fault command: param4 = {p[3]:g} is not the CAN ID of a catalogue message")
        out["message"] = message_names[target]
    if kind == "babble":
        out["id"] = target
    if kind == "bus_off":
        if target not in node_names:
            raise FaultError(f"fault command: param4 = {p[3]:g} is not a node id on the bus")
        out["node"] = node_names[target]
    if kind == "overrun":
        if not 0 <= target < len(task_names):
            raise FaultError(f"fault command: param4 = {p[3]:g} is not a task index (0..{len(task_names) - 1})")
        out["task"] = task_names[target]
    return out
