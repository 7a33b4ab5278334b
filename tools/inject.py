"""``fswemu inject CHANNEL KIND ...``: put a fault into a running bus (docs/faults.md has the catalogue).

CHANNEL is the bus socket, or a run's output directory (its run.json names the socket). The request
goes to the hub, which arms bus faults itself and forwards the others to the plant and the flight
software; whoever owns the fault logs an ``injected_<kind>`` event at the simulation time it begins.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from bus.catalogue import load_catalogue
from bus.faults import FAULT_KINDS, KIND_KEYS, OWNER, FaultError, parse_fault
from bus.node import BusConnectionError, BusNode
from bus.wire import PKT_CONTROL, unpack_json

FLOAT_KEYS = ("bias", "sigma", "delay_ms", "extra_us")
INT_KEYS = ("attempts", "spread")
NAME_KEYS = ("message", "signal", "node", "task")


def add_parser(sub: Any) -> None:
    kinds = ", ".join(f"{k} ({OWNER[k]})" for k in FAULT_KINDS)
    p = sub.add_parser(
        "inject",
        help="inject a fault into a running bus (drop, corrupt, delay, stale, nan, overrun, plant_crash, ...)",
        description=f"Inject a fault into a running run. Kinds (and who applies them): {kinds}. "
        "Without --at the fault starts at once (the owner's next tick or frame).",
    )
    p.add_argument("channel", help="bus socket, or a run's --out directory (its run.json names the socket)")
    p.add_argument("kind", choices=FAULT_KINDS, help="fault kind")
    p.add_argument("--at", type=float, dest="at_s", help="simulation time it starts, s (default: now)")
    p.add_argument("--duration", type=float, dest="duration_s", default=0.0, help="how long, s (0: one occurrence)")
    p.add_argument("--message", help="target catalogue message (bus and sensor faults)")
    p.add_argument("--signal", help="target signal of the message (sensor faults; default: all)")
    p.add_argument("--node", help="bus_off: the node (fsw or plant)")
    p.add_argument("--task", help="overrun: the task")
    p.add_argument("--bias", type=float, help="bias: offset in the signal's units")
    p.add_argument("--sigma", type=float, help="noise: 1-sigma of the extra noise")
    p.add_argument("--delay-ms", type=float, dest="delay_ms", help="delay: how late the frames arrive")
    p.add_argument("--attempts", type=int, help="corrupt: failed attempts (CRC errors) per frame (default 1)")
    p.add_argument("--extra-us", type=float, dest="extra_us", help="overrun: extra CPU per activation")
    p.add_argument("--spread", type=int, help="sync_noise: largest tick error (default 1000)")
    p.add_argument("--id", type=lambda s: int(s, 0), dest="babble_id", help="babble: CAN ID of the babble (0)")
    p.add_argument("--dbc", help="catalogue the message names come from (default: the built-in one)")
    p.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the hub's answer")
    p.set_defaults(fn=cmd_inject)


def resolve_channel(arg: str) -> str:
    p = Path(arg)
    if p.is_dir():
        info = p / "run.json"
        try:
            return str(json.loads(info.read_text())["channel"])
        except (OSError, ValueError, KeyError) as exc:
            raise FaultError(f"{info}: no run.json with a channel ({exc})") from None
    return arg


def check_against_run(raw: dict[str, Any], out: Path, where: str) -> None:
    """What only the run knows, checked before the fault is sent (the owner would refuse it on its own, but
    only in its log): the schedule's tasks, the messages its plant sends, the run's end."""
    try:
        resolved = json.loads((out / "scenario.resolved.json").read_text())
    except (OSError, ValueError):
        return  # an older run directory, or not ours: the hub and the owner still check
    from bus.schema import validate_section
    from flight_sw.apps.registry import TASK_NAMES
    from flight_sw.config import BUS_NODES, EXECUTIVE_SECTION
    from flight_sw.executive.schedule import load_schedule
    from sim_plant.process import Plant
    from tools.scenario import scenario_catalogue

    cat = scenario_catalogue(resolved)
    ex = validate_section(resolved.get("executive", {}), EXECUTIVE_SECTION, "[executive]")
    tasks = load_schedule(Path(resolved["scenario"]["dir"]) / ex["schedule"], TASK_NAMES).tasks
    messages = [m.name for m in cat.messages]
    signals = {m.name: [x.name for x in m.signals if x.name != "counter"] for m in cat.messages}
    f = parse_fault(raw, where, messages=messages, signals=signals, nodes=BUS_NODES, tasks=list(tasks))
    msg = f.params.get("message")
    if f.owner == "plant" and msg is not None:
        sent = {sensor.spec.name for sensor in Plant(resolved, cat).sensors}
        if msg not in sent:
            raise FaultError(f"{where}: this run's plant does not send {msg} (it sends {', '.join(sorted(sent))})")
    end_s = float(resolved["run"]["duration_s"])
    if f.at_ns is not None and f.at_ns / 1e9 >= end_s:
        raise FaultError(f"{where}: --at {f.at_ns / 1e9:g} s is at or after the run's end ({end_s:g} s)")


def fault_table(a: argparse.Namespace) -> dict[str, Any]:
    raw: dict[str, Any] = {"kind": a.kind, "duration_s": a.duration_s}
    if a.at_s is not None:
        raw["at_s"] = a.at_s
    own = KIND_KEYS[a.kind]
    for key in (*NAME_KEYS, *FLOAT_KEYS, *INT_KEYS):
        v = getattr(a, key, None)
        if v is None:
            continue
        if key not in own:
            raise FaultError(f"--{key.replace('_', '-')} does not apply to kind {a.kind!r}")
        raw[key] = v
    if a.babble_id is not None:
        if a.kind != "babble":
            raise FaultError(f"--id does not apply to kind {a.kind!r}")
        raw["id"] = a.babble_id
    return raw


def cmd_inject(a: argparse.Namespace) -> int:
    try:
        raw = fault_table(a)
        cat = load_catalogue(a.dbc)
        messages = [m.name for m in cat.messages]
        signals = {m.name: [s.name for s in m.signals if s.name != "counter"] for m in cat.messages}
        fault = parse_fault(raw, f"fswemu inject {a.kind}", messages=messages, signals=signals)
        if not a.timeout > 0:
            raise FaultError(f"--timeout {a.timeout:g}: must be more than 0 s (the request goes out in any case)")
        channel = resolve_channel(a.channel)
        if Path(a.channel).is_dir():
            check_against_run(raw, Path(a.channel), f"fswemu inject {a.kind}")
            if (Path(a.channel) / "summary.json").exists():
                raise FaultError(f"{a.channel}: that run has ended (its summary.json is written): nothing to inject")
    except (FaultError, ValueError) as exc:
        print(f"fswemu inject: {exc}", file=sys.stderr)
        return 2
    req: dict[str, Any] = {"fault": raw, "id": "inject"}
    msg = fault.params.get("message")
    if msg is not None:
        spec = cat.message(str(msg))
        req.update(can_id=spec.frame_id, extended=spec.is_extended)
    try:
        node = BusNode(channel, "fswemu-inject", role="monitor")
    except BusConnectionError as exc:
        print(f"fswemu inject: {exc}", file=sys.stderr)
        return 2
    try:
        node.control("inject", **req)
        deadline = time.monotonic() + a.timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                print(f"fswemu inject: no answer from the hub within {a.timeout:g} s", file=sys.stderr)
                return 1
            node.settimeout(left)
            try:
                pkt = node.recv_packet()
            except TimeoutError:
                continue
            if not pkt:
                print("fswemu inject: the hub closed the bus", file=sys.stderr)
                return 1
            if pkt[0] == PKT_CONTROL:
                reply = unpack_json(pkt)
                if reply.get("id") == "inject":
                    break
    finally:
        node.close()
    if not reply.get("ok"):
        print(f"fswemu inject: refused: {reply.get('error')}", file=sys.stderr)
        return 1
    owner = reply.get("owner", fault.owner)
    when = f" from {reply['at_s']:g} s" if "at_s" in reply else ""
    print(f"fswemu inject: {fault.describe()} handed to the {owner}{when}")
    return 0
