"""The plant process: hosts the scenario's models, talks to the flight software only over the bus.

Lockstep (the plant is the time master), tick k:
  1. sample every sensor message due at tick k at t_k = k * tick, and send them with SYNC k as
     one packet (all queued at t_k);
  2. wait for FRAME_DONE k; every actuator frame that arrives is held with its delivery time;
  3. integrate to t_{k+1}, switching each model's inputs at the delivery instants.
Realtime: the same loop paced by absolute monotonic deadlines; actuator frames take effect at
the next step boundary after they arrive.

The truth state of each model is logged at every tick (and once more at the end).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bus.catalogue import Catalogue, MessageSpec, load_catalogue
from bus.faults import OWNER
from bus.node import BUS_CONNECT_TIMEOUT_S, BusConnectionError, BusNode
from bus.schema import ConfigError, Field, validate_section
from bus.telemetry import REC_EVENT, REC_FINAL, REC_HELLO, REC_ORBIT, TelemetryLink, pack_json, truth_packer
from bus.wire import (
    FLAG_BRS,
    FLAG_EXTENDED,
    FLAG_FD,
    FRAME_HEADER,
    FRAME_HEADER_SIZE,
    PACKET_HEADER_SIZE,
    PKT_CONTROL,
    PKT_FRAMES,
    PKT_NODE,
    PLANT_NODE_ID,
    unpack_json,
)
from sim_plant.faults import PLANT_CRASH_STATUS, FaultError, PlantFaults
from sim_plant.integrator import integrate, rk4_gain, rk4_max_step
from sim_plant.model import PlantModel

SECTION = {
    "models": Field("list", ["aircraft"], doc="models hosted by the plant process"),
    "max_step_ms": Field(
        "float",
        None,
        doc="longest RK4 sub-step (default: the smallest any hosted model asks for; aircraft 2.5, launch vehicle 40)",
        minimum=1e-6,
    ),
    "flush_ms": Field("float", 100.0, doc="simulation time between truth-log flushes", minimum=0.0),
}


def model_sections() -> dict[str, dict[str, Field]]:
    from sim_plant.aircraft.model import SECTION as AIRCRAFT
    from sim_plant.launch_vehicle.model import SECTION as LAUNCH_VEHICLE
    from sim_plant.robot.model import SECTION as ROBOT

    return {"aircraft": AIRCRAFT, "launch_vehicle": LAUNCH_VEHICLE, "robot": ROBOT}


# The aircraft's sensor messages and the quantities each carries (noise_std keys)
_AIRCRAFT_SENSED = {"AIR_RATES": ("p", "r"), "AIR_DATA": ("a_y", "beta_dot")}


def _is_zero(v: Any) -> bool:
    # a value that is no number is not judged here: the model refuses it by name when it is built
    return isinstance(v, int | float) and not isinstance(v, bool) and v == 0


def noise_free_sensor_messages(resolved: dict[str, Any]) -> dict[str, str]:
    """Sensor messages whose every value comes without noise, and why (the scenario key that says so).

    A noise-free sensor repeats its payload, bit for bit, whenever the vehicle is steady: to a frozen-
    payload monitor it looks stuck. The aircraft's and the robot's sensors are named here."""
    models = (resolved.get("plant") or {}).get("models") or []
    out: dict[str, str] = {}
    if "aircraft" in models:
        from sim_plant.aircraft.model import SECTION as AIRCRAFT

        cfg = validate_section(resolved.get("aircraft", {}), AIRCRAFT, "[aircraft]")
        for msg, quantities in _AIRCRAFT_SENSED.items():
            if not cfg["noise"]:
                out[msg] = "[aircraft] noise = false"
            elif all(_is_zero(cfg["noise_std"].get(q, 0.0)) for q in quantities):
                out[msg] = f"[aircraft] noise_std of {' and '.join(quantities)} = 0"
    if "robot" in models:
        from sim_plant.robot.model import SECTION as ROBOT
        from sim_plant.robot.model import RobotArm, plant_keys

        if not validate_section(plant_keys(resolved.get("robot", {})), ROBOT, "[robot]")["noise"]:
            out.update(dict.fromkeys(RobotArm.sensor_messages, "[robot] noise = false"))
    return out


def check_models(models: Any) -> list[str]:
    """[plant] models as the plant can host them: at least one, each a known model, each once (a second
    copy would send every sensor frame twice, and every second one would be refused as a repeat)."""
    known = sorted(model_sections())
    if not isinstance(models, list) or not models:
        raise ConfigError(
            f'[plant] models = {models!r}: give at least one model to host, e.g. models = ["aircraft"] '
            f"(known: {', '.join(known)})"
        )
    seen: set[str] = set()
    for name in models:
        if not isinstance(name, str) or name not in known:
            raise ConfigError(f"[plant] models: unknown model {name!r} (known: {', '.join(known)})")
        if name in seen:
            raise ConfigError(f"[plant] models = {models!r}: {name!r} is listed twice; a model is hosted once")
        seen.add(name)
    return list(models)


def build_model(name: str, section: dict[str, Any], base: Path, seed_seq: np.random.SeedSequence) -> PlantModel:
    if name == "aircraft":
        from sim_plant.aircraft.model import SECTION as AIRCRAFT
        from sim_plant.aircraft.model import LateralAircraft

        return LateralAircraft(validate_section(section, AIRCRAFT, "[aircraft]"), base, seed_seq)
    if name == "launch_vehicle":
        from sim_plant.launch_vehicle.model import SECTION as LAUNCH_VEHICLE
        from sim_plant.launch_vehicle.model import LaunchVehicle

        return LaunchVehicle(validate_section(section, LAUNCH_VEHICLE, "[launch_vehicle]"), base, seed_seq)
    if name == "robot":
        from sim_plant.robot.model import SECTION as ROBOT
        from sim_plant.robot.model import RobotArm, plant_keys

        return RobotArm(validate_section(plant_keys(section), ROBOT, "[robot]"), base, seed_seq)
    known = ", ".join(sorted(model_sections()))
    raise ConfigError(f"[plant] models: unknown model {name!r} (known: {known})")


def _flags(m: MessageSpec) -> int:
    return (FLAG_EXTENDED if m.is_extended else 0) | (FLAG_FD | FLAG_BRS if m.is_fd else 0)


@dataclass
class _Sensor:
    model: int
    spec: MessageSpec
    key: tuple[int, int]
    counter: int = 0


def _answer_hub(
    node: BusNode, msg: dict[str, Any], control: Callable[[dict[str, Any], int], dict[str, Any] | None], t_ns: int
) -> None:
    """A fault request the hub handed over (its number in ``req``): the plant's answer goes back to the hub,
    which passes it to whoever asked."""
    answer = control(msg, t_ns)
    if answer is not None and isinstance(msg.get("req"), int):
        node.control("inject_result", req=msg["req"], **{k: v for k, v in answer.items() if k != "op"})


class Plant:
    def __init__(self, resolved: dict[str, Any], catalogue: Catalogue) -> None:
        run = resolved["run"]
        cfg = validate_section(resolved.get("plant", {}), SECTION, "[plant]")
        base = Path(resolved["scenario"]["dir"])
        self.tick_ns: int = int(run["tick_ns"])
        self.n_ticks: int = int(run["n_ticks"])
        self.flush_ns = round(cfg["flush_ms"] * 1e6)
        self.catalogue = catalogue
        root = np.random.SeedSequence([int(run["seed"]), 0x504C414E])  # "PLAN": plant's own stream
        names = check_models(cfg["models"])
        streams = root.spawn(len(names))
        self.models: list[PlantModel] = [
            build_model(name, resolved.get(name, {}), base, streams[i]) for i, name in enumerate(names)
        ]
        self.states = [m.initial_state() for m in self.models]
        if cfg["max_step_ms"] is not None:
            self.max_step_ns = max(1, round(cfg["max_step_ms"] * 1e6))
        else:
            self.max_step_ns = min(
                (int(getattr(m, "max_step_ns", 2_500_000)) for m in self.models if not getattr(m, "latched_inputs", 0)),
                default=2_500_000,
            )
        self.sync = catalogue.message("SYNC")
        self.frame_done = catalogue.message("FRAME_DONE")
        self._sync_ctr = 0
        # Which sensor messages go out at which tick (the same rule the flight software's barrier uses).
        self.sensors: list[_Sensor] = []
        for mi, m in enumerate(self.models):
            for name in m.sensor_messages:
                spec = catalogue.message(name)
                if spec.period_ns and spec.period_ns % self.tick_ns and not spec.per_tick:
                    raise ConfigError(
                        f"{name}: period {spec.period_ns / 1e6:g} ms is not a whole number of ticks "
                        f"({self.tick_ns / 1e6:g} ms)"
                    )
                if spec.offset_ns % self.tick_ns:
                    raise ConfigError(
                        f"{name}: offset {spec.offset_ns / 1e6:g} ms is not a whole number of ticks "
                        f"({self.tick_ns / 1e6:g} ms)"
                    )
                self.sensors.append(_Sensor(mi, spec, (spec.frame_id, _flags(spec))))
        self.actuators: dict[int, tuple[MessageSpec, list[int]]] = {}
        for mi, m in enumerate(self.models):
            for name in m.actuator_messages:
                spec = catalogue.message(name)
                key = spec.frame_id | (1 << 31 if spec.is_extended else 0)
                self.actuators.setdefault(key, (spec, []))[1].append(mi)
        self.frame_done_key = self.frame_done.frame_id | (1 << 31 if self.frame_done.is_extended else 0)
        self.logging_ns = 0
        self.bad_frames = 0
        self.ticks_run = self.n_ticks  # fewer when a model finishes early (SYNC carries 'last')
        self.tick_now = 0  # the tick the loop is at: where a run that stops on an error ends in time
        self._held: dict[int, tuple[float, ...]] = {}  # actuator values in force, per message
        self._tel = TelemetryLink(None)
        self._pending: list[tuple[int, int, tuple[float, ...]]] = []
        self._next_flush = self.flush_ns
        self._truth = [truth_packer(i, sum(n for _f, n in m.truth_fields)) for i, m in enumerate(self.models)]
        # Sensor messages due at each tick of the cycle, worked out once.
        cycle = 1
        for s in self.sensors:
            if s.spec.period_ns and not s.spec.per_tick:
                n = s.spec.period_ns // self.tick_ns
                cycle = cycle * n // math.gcd(cycle, n)
        self._due = [
            [s for s in self.sensors if s.spec.due(k * self.tick_ns)]
            for k in range(cycle)
        ]
        self._discrete = [type(m).discrete_update is not PlantModel.discrete_update for m in self.models]
        # Faults: the scenario's sensor, SYNC and plant faults (the others belong to the hub and the fsw).
        self.faults = PlantFaults(
            catalogue,
            int(run["seed"]),
            self._fault_event,
            sends=[s.spec for s in self.sensors if s.spec.per_tick or s.spec.period_ns],  # period 0: never sent
            tick_ns=self.tick_ns,
            end_ns=self.n_ticks * self.tick_ns,
        )
        for n, raw in enumerate(resolved.get("inject", [])):
            try:
                self.faults.add(raw, f"[[inject]] #{n}", 0)
            except FaultError as exc:
                raise ConfigError(str(exc)) from None
        self._done_upto = -1  # highest tick the flight software has answered with FRAME_DONE
        self._no_wait = False  # this tick's SYNC was lost or garbled: the fsw will not answer it
        # Models whose inputs act only from the next tick (set points latched on SYNC) advance over the whole
        # tick in their own steps, however the other models' integration is split at frame deliveries.
        self._latched = [bool(getattr(m, "latched_inputs", False)) for m in self.models]
        self._check_step()

    # -- shared pieces ---------------------------------------------------------------------------
    def _fault_event(self, level: int, name: str, text: str, t_ns: int) -> None:
        self._tel.put(pack_json(REC_EVENT, t_ns, {"level": level, "name": name, "text": text, "task": "", "frame": -1}))

    def control(self, msg: dict[str, Any], t_ns: int) -> dict[str, Any] | None:
        """A run-time fault request forwarded by the hub: the plant arms its own kinds, from ``t_ns``.

        Returns the plant's answer to one of its own kinds ({"ok": True, "at_s": ...} or {"ok": False, "error":
        ...}; None: not the plant's), which the hub passes to the requester; a refusal is also a warning event,
        and nothing is armed."""
        if msg.get("op") != "inject" or not isinstance(msg.get("fault"), dict):
            return None
        try:
            f = self.faults.add(msg["fault"], "run-time fault", t_ns, request=True)
        except FaultError as exc:
            if OWNER.get(str(msg["fault"].get("kind"))) != "plant":
                return None  # another node's fault: its owner answers (the first answer is the one passed on)
            self._fault_event(3, "fault_refused", str(exc), t_ns)
            return {"op": "inject", "ok": False, "owner": "plant", "error": str(exc)}
        if f is None:
            return None
        self._fault_event(2, "fault_armed", f"run-time fault armed: {f.describe()}", t_ns)
        return {"op": "inject", "ok": True, "owner": "plant", "at_s": (f.at_ns or 0) / 1e9}

    def tick_complete(self, k: int) -> bool:
        """Nothing more to wait for in tick k: FRAME_DONE k (or a later one) is in, or SYNC k never went out."""
        return self._no_wait or self._done_upto >= k

    def _faulty_sensor_frames(self, k: int, t_ns: int, last: bool) -> list[tuple[int, int, int, bytes]]:
        out = []
        faults = self.faults
        for s in self._due[k % len(self._due)]:
            spec = s.spec
            clean = self.models[s.model].sensors(spec.name, t_ns, self.states[s.model])
            vals, ctr, resend = faults.sensor(spec, clean, t_ns, s.counter)
            data = resend if resend is not None else spec.encode_c(vals, ctr)
            faults.sent(spec.name, data, ctr)
            out.append((t_ns, s.key[0], s.key[1], data))
            if resend is None:
                s.counter = (s.counter + 1) & 0xF
        tick = faults.sync_tick(k, t_ns)
        self._no_wait = tick != k
        ctr = self._sync_ctr
        self._sync_ctr = (ctr + 1) & 0xF  # a lost SYNC was sent and lost: its counter value is used up
        if tick is None:
            return out
        sync = self.sync.encode_c((tick & 0xFFFFFFFF, len(out), 1 if last else 0), ctr)
        return [(t_ns, self.sync.frame_id, _flags(self.sync), sync), *out]

    def sensor_frames(self, k: int, t_ns: int, last: bool = False) -> list[tuple[int, int, int, bytes]]:
        if self.faults.any:
            return self._faulty_sensor_frames(k, t_ns, last)
        out = []
        models = self.models
        states = self.states
        for s in self._due[k % len(self._due)]:
            spec = s.spec
            vals = models[s.model].sensors(spec.name, t_ns, states[s.model])
            out.append((t_ns, s.key[0], s.key[1], spec.encode_c(vals, s.counter)))
            s.counter = (s.counter + 1) & 0xF
        sync = self.sync.encode_c((k & 0xFFFFFFFF, len(out), 1 if last else 0), self._sync_ctr)
        self._sync_ctr = (self._sync_ctr + 1) & 0xF
        return [(t_ns, self.sync.frame_id, _flags(self.sync), sync), *out]

    def log_truth(self, tel: TelemetryLink, t_ns: int) -> None:
        if not tel.enabled:
            return  # nobody to send it to (in-process Monte Carlo cases)
        t0 = time.perf_counter_ns()
        buf = tel.buffer
        for m, x, pack in zip(self.models, self.states, self._truth, strict=True):
            buf += pack(t_ns, m.truth(t_ns, x))
        self.logging_ns += time.perf_counter_ns() - t0

    def advance(self, t0_ns: int, t1_ns: int, changes: Sequence[tuple[int, int, tuple[float, ...]]]) -> None:
        """Integrate every model from t0 to t1; ``changes`` = (t_ns, key, values) applied at t_ns."""
        for i, m in enumerate(self.models):
            if self._discrete[i]:
                self.states[i] = m.discrete_update(t0_ns, self.states[i])
        t = t0_ns
        held = self._held
        for t_c, key, vals in changes:
            # A frame repeating the values in force changes nothing (the inputs are held between
            # frames): no need to split the integration step at its delivery time.
            spec, owners = self.actuators[key]
            latched = all(self._latched[mi] for mi in owners)
            if held.get(key) == vals and not latched:  # a latched model counts every set point it gets
                continue
            held[key] = vals
            if t_c > t and not latched:
                self._integrate(t, t_c)
                t = t_c
            for mi in owners:
                self.models[mi].actuate(spec.name, vals, t_c)
        self._integrate(t, t1_ns)
        for i, m in enumerate(self.models):
            if self._latched[i]:
                self.states[i] = m.advance(t0_ns, t1_ns, self.states[i])  # type: ignore[attr-defined]

    def _check_step(self) -> None:
        """Every RK4-integrated model's modes stay damped at the sub-step used: past it a stiff loop (a fast
        attitude controller) grows without bound and the flight ends in NaN, far from the key that caused it."""
        h_ns = min(self.max_step_ns, self.tick_ns)
        for m, latched in zip(self.models, self._latched, strict=True):
            if latched or getattr(m, "linear", None) is not None:
                continue  # own integrator, or exact (zero-order hold) discretisation
            # a span shorter than the model's euler_below_ns is one Euler step (integrator.integrate)
            euler_ns = min(int(getattr(m, "euler_below_ns", 0)), self.tick_ns)
            for lam, keys in m.fastest_modes():
                if lam.real >= 0.0:
                    continue  # not a damped mode: nothing a step could keep damped
                what = f"[{m.name}] {keys}: a mode at {abs(lam):.4g} rad/s (eigenvalue {lam.real:.4g}{lam.imag:+.4g}j)"
                if rk4_gain(lam * (h_ns * 1e-9)) >= 1.0:
                    raise ConfigError(
                        f"{what} is not damped by RK4 sub-steps of {h_ns / 1e6:g} ms (it needs at most "
                        f"{rk4_max_step(lam) * 1e3:.3g} ms): lower [plant] max_step_ms, or the value"
                    )
                if euler_ns and abs(1.0 + lam * (euler_ns * 1e-9)) >= 1.0:
                    raise ConfigError(
                        f"{what} is too fast for the Euler step the plant takes over spans under "
                        f"{euler_ns / 1e6:g} ms (it needs |1 + lambda h| < 1): lower the value"
                    )

    def _integrate(self, t0: int, t1: int) -> None:
        for i, m in enumerate(self.models):
            if self._latched[i]:
                continue
            lin = getattr(m, "linear", None)
            if lin is not None:
                self.states[i] = lin.step(self.states[i], m.u, t1 - t0)  # type: ignore[attr-defined]
            else:
                self.states[i] = integrate(
                    m.derivatives, t0, t1, self.states[i], self.max_step_ns, getattr(m, "euler_below_ns", 0)
                )

    def decode_actuators(
        self, pkt: bytes, on_done: int | None
    ) -> tuple[list[tuple[int, int, tuple[float, ...]]], bool]:
        """Actuator frames of a packet, and whether FRAME_DONE ``on_done`` was among them."""
        changes = []
        done = False
        count = pkt[2] | (pkt[3] << 8)
        off = PACKET_HEADER_SIZE
        n = len(pkt)
        for _ in range(count):
            if off + FRAME_HEADER_SIZE > n:
                self.bad_frames += 1
                break
            t_ns, _tq, _seq, can_id, flags, length, _snd, _r = FRAME_HEADER.unpack_from(pkt, off)
            off += FRAME_HEADER_SIZE
            data = pkt[off : off + length]
            off += length
            key = can_id | (1 << 31 if flags & FLAG_EXTENDED else 0)
            if key == self.frame_done_key and length == self.frame_done.length:
                tick = int(self.frame_done.decode(data)[0])
                if tick > self._done_upto:
                    self._done_upto = tick
                if on_done is not None and tick >= on_done & 0xFFFFFFFF:
                    done = True
                continue
            act = self.actuators.get(key)
            if act is None:
                continue
            if length != act[0].length:
                self.bad_frames += 1
                continue
            changes.append((t_ns, key, act[0].decode(data)))
        return changes, done

    # -- lockstep, one tick at a time (the socket loop and the in-process transport share these) ------
    def begin_tick(self, k: int) -> list[tuple[int, int, int, bytes]]:
        """Log the truth at t_k and return tick k's frames (SYNC first); SYNC says if this is the last tick."""
        t_k = k * self.tick_ns
        if self.faults.any:
            # a crash here comes before anything of tick k is sent or logged: it happens in tick k - 1
            self._plant_fault(t_k, max(0, t_k - self.tick_ns))
        last = k + 1 >= self.n_ticks or any(m.finished(t_k, x) for m, x in zip(self.models, self.states, strict=True))
        if last:
            self.ticks_run = k + 1
        frames = self.sensor_frames(k, t_k, last)
        # After the sensors: what truth shares with them (the pilot's input at t_k) is their work, done
        # once, and the logging cost measured here is the logging's alone.
        self.log_truth(self._tel, t_k)
        return frames

    def _plant_fault(self, t_ns: int, crash_ns: int | None = None) -> None:
        what = self.faults.begin_tick(t_ns, crash_ns)
        if what == "crash":
            self._tel.flush()  # what was recorded up to the crash stays recorded
            os._exit(PLANT_CRASH_STATUS)
        if what == "stall":
            self._tel.flush()
            time.sleep(self.faults.stall_s())

    def feed(self, pkt: bytes, k: int) -> bool:
        """A FRAMES packet during tick k: hold its actuator frames; True once tick k needs no more waiting."""
        changes, done = self.decode_actuators(pkt, k)
        self._pending.extend(changes)
        return done or self.tick_complete(k)

    def end_tick(self, k: int) -> None:
        """Integrate over tick k with the actuator frames delivered up to t_{k+1}."""
        t_k = k * self.tick_ns
        t_next = t_k + self.tick_ns
        pending = self._pending
        if pending:
            pending.sort(key=lambda c: c[0])
            now = [c for c in pending if c[0] <= t_next]
            self._pending = [c for c in pending if c[0] > t_next]
        else:
            now = []
        self.advance(t_k, t_next, now)
        if t_k >= self._next_flush:
            self._next_flush = t_k + self.flush_ns
            t0 = time.perf_counter_ns()
            self._tel.flush()
            self.logging_ns += time.perf_counter_ns() - t0
        if k + 1 == self.ticks_run:
            self.log_truth(self._tel, t_next)

    @property
    def t_end_ns(self) -> int:
        return self.ticks_run * self.tick_ns

    def start(self, tel: TelemetryLink) -> None:
        self._tel = tel
        self._pending = []
        self._next_flush = self.flush_ns
        self.ticks_run = self.n_ticks

    # -- loops -----------------------------------------------------------------------------------
    def run_lockstep(self, node: BusNode, tel: TelemetryLink) -> str | None:
        self.start(tel)
        recv = node.recv_packet
        send = node.send_frames
        k = 0
        while k < self.ticks_run:
            self.tick_now = k
            send(self.begin_tick(k))
            while not self.tick_complete(k):
                pkt = recv()
                if not pkt:
                    return "the bus hub closed the connection"
                if pkt[0] == PKT_FRAMES:
                    if self.feed(pkt, k):
                        break
                elif pkt[0] == PKT_NODE:
                    info = unpack_json(pkt)
                    if info.get("event") == "left" and info.get("name") == "fsw":
                        if info.get("why") == "left" and self._done_upto >= k - 1:
                            # An orderly leave with every earlier tick answered: the flight software ended
                            # the run at a frame boundary (a ground abort).
                            self.ticks_run = k
                            return None
                        return f"the flight software left the bus at tick {k} ({info.get('why', 'gone')})"
                elif pkt[0] == PKT_CONTROL:
                    _answer_hub(node, unpack_json(pkt), self.control, (k + 1) * self.tick_ns)
            self.end_tick(k)
            k += 1
        return None

    def run_realtime(self, node: BusNode, tel: TelemetryLink, epoch_ns: int) -> str | None:
        from bus import rtclock

        rtclock.set_timer_slack_ns(1)
        self.start(tel)
        tick = self.tick_ns
        sock = node.sock
        sock.setblocking(False)
        next_flush = self.flush_ns
        for k in range(self.n_ticks):
            self.tick_now = k
            rtclock.sleep_until(epoch_ns + k * tick, 20_000)
            last = k + 1 >= self.n_ticks or any(
                m.finished(k * tick, x) for m, x in zip(self.models, self.states, strict=True)
            )
            t_now = time.monotonic_ns() - epoch_ns
            while True:
                try:
                    pkt = sock.recv(65536)
                except BlockingIOError:
                    break
                if not pkt:
                    return "the bus hub closed the connection"
                if pkt[0] == PKT_FRAMES:
                    changes, _ = self.decode_actuators(pkt, None)
                    for _t, key, vals in changes:
                        spec, owners = self.actuators[key]
                        for mi in owners:
                            self.models[mi].actuate(spec.name, vals, k * tick)
                elif pkt[0] == PKT_NODE:
                    info = unpack_json(pkt)
                    if info.get("event") == "left" and info.get("name") == "fsw":
                        if info.get("why") != "left":
                            return f"the flight software left the bus at tick {k} ({info.get('why', 'gone')})"
                        # An orderly leave means the executive ran its last frame on its own clock: a
                        # plant that fell behind the wall clock ends here rather than fail the run.
                        self.ticks_run = k
                        break
                elif pkt[0] == PKT_CONTROL:
                    _answer_hub(node, unpack_json(pkt), self.control, k * tick)
            if self.ticks_run == k:
                break
            t_k = k * tick
            self.log_truth(tel, t_k)
            if self.faults.any:
                self._plant_fault(t_k)
            node.send_frames([(t_now, cid, fl, data) for _t, cid, fl, data in self.sensor_frames(k, t_k, last)])
            self.advance(t_k, t_k + tick, [])
            if t_k >= next_flush:
                next_flush = t_k + self.flush_ns
                tel.flush()
            if last:
                self.ticks_run = k + 1
                break
        self.log_truth(tel, self.ticks_run * tick)
        return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim_plant", description="fswemu plant process (started by fswemu run)")
    ap.add_argument("--config", required=True, help="resolved scenario JSON written by fswemu run")
    ap.add_argument("--channel", required=True, help="bus hub socket")
    ap.add_argument("--telemetry", default="", help="logger socket (empty: no logging)")
    args = ap.parse_args(argv)
    resolved = json.loads(Path(args.config).read_text())
    try:
        catalogue = load_catalogue(
            resolved["bus"]["dbc"],
            period_overrides_ms=resolved["bus"].get("periods_ms"),
            offsets_ms=resolved["bus"].get("offsets_ms"),
        )
        plant = Plant(resolved, catalogue)
    except (ConfigError, ValueError) as exc:
        print(f"fswemu plant: {exc}", file=sys.stderr)
        return 2
    tel = TelemetryLink(args.telemetry or None)
    tel.put(
        pack_json(
            REC_HELLO,
            0,
            {
                "source": "plant",
                "pid": os.getpid(),
                "models": [{"name": m.name, "fields": [list(f) for f in m.truth_fields]} for m in plant.models],
            },
        )
    )
    names = ", ".join(m.name for m in plant.models)
    tel.put(
        pack_json(
            REC_EVENT,
            0,
            {
                "level": 2,
                "name": "plant_start",
                "text": f"plant started: models {names}, tick {plant.tick_ns / 1e6:g} ms",
                "task": "",
                "frame": 0,
            },
        )
    )
    tel.flush()
    try:
        node = BusNode(args.channel, "plant", node_id=PLANT_NODE_ID, connect_timeout_s=BUS_CONNECT_TIMEOUT_S)
    except BusConnectionError as exc:
        print(f"fswemu plant: {exc}", file=sys.stderr)
        return 3
    try:
        start = node.wait_for_start()
    except BusConnectionError as exc:
        print(f"fswemu plant: {exc}", file=sys.stderr)
        return 3
    mode = resolved["run"]["mode"]
    t_start = time.perf_counter()
    realtime = mode == "realtime"
    try:
        err = plant.run_realtime(node, tel, int(start["epoch_ns"])) if realtime else plant.run_lockstep(node, tel)
    except KeyboardInterrupt:  # Ctrl-C reaches the whole process group: stop, but keep the records
        err = "interrupted"
    wall = time.perf_counter() - t_start
    if err:  # stopped at tick k (its SYNC sent, state at t_k): the log must not say it flew to the end
        plant.ticks_run = min(plant.ticks_run, plant.tick_now)
    t_end = plant.t_end_ns
    results = {m.name: m.results(t_end, x) for m, x in zip(plant.models, plant.states, strict=True)}
    if any(results.values()):
        tel.put(pack_json(REC_ORBIT, t_end, results))
    end_text = f"plant stopped: {err}" if err else "plant finished the run"
    tel.put(
        pack_json(
            REC_EVENT, t_end, {"level": 4 if err else 2, "name": "plant_end", "text": end_text, "task": "", "frame": -1}
        )
    )
    tel.put(
        pack_json(
            REC_FINAL,
            t_end,
            {
                "source": "plant",
                "logging_ns": plant.logging_ns,
                "wall_s": wall,
                "ticks": plant.ticks_run,
                "bad_frames": plant.bad_frames,
                "error": err,
            },
        )
    )
    tel.close()
    node.close()
    if err:
        print(f"fswemu plant: stopping: {err}", file=sys.stderr)
        return 3
    return 0


if __name__ == "__main__":
    sys.exit(main())
