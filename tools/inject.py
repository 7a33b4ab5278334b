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
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from bus.catalogue import Catalogue, CatalogueError, load_catalogue
from bus.faults import FAULT_KINDS, HANDSHAKE_MESSAGES, KIND_KEYS, OWNER, Fault, FaultError, parse_fault
from bus.node import BusConnectionError, BusNode
from bus.schema import ConfigError
from bus.wire import PKT_CONTROL, unpack_json

FLOAT_KEYS = ("bias", "sigma", "delay_ms", "extra_us")
INT_KEYS = ("attempts", "spread")
NAME_KEYS = ("message", "signal", "node", "task")
MAX_TIMEOUT_S = 86400.0  # a day of waiting for the hub: longer is not a wait, it is a hang


def add_parser(sub: Any) -> None:
    kinds = ", ".join(f"{k} ({OWNER[k]})" for k in FAULT_KINDS)
    p = sub.add_parser(
        "inject",
        help="inject a fault into a running bus (drop, corrupt, delay, stale, nan, overrun, plant_crash, ...)",
        description=f"Inject a fault into a running run. Kinds (and who applies them): {kinds}. "
        "Without --at the fault starts at once (the owner's next tick or frame). Given a run's directory, the "
        "message names and CAN IDs are those of the catalogue the run flies: the DBC its log (run.mcap, "
        "catalogue.dbc) recorded as it started, whatever the DBC file says now (an edit since is noted, not taken).",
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
    p.add_argument("--id", type=_can_id_arg, dest="babble_id", help="babble: CAN ID of the babble (0)")
    p.add_argument(
        "--frames",
        type=_frame_list,
        help="overrun: the minor frames it hits, comma-separated indices (e.g. 300,301; instead of --at/--duration)",
    )
    p.add_argument(
        "--dbc",
        help="catalogue the message names come from, for a bus socket CHANNEL (default: the built-in one; "
        "a run's directory brings its own, from its log: there --dbc must agree with it, and stands in for the "
        "run's DBC file only for a run whose log holds none, an older one, if that file is gone)",
    )
    p.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the hub's answer")
    p.set_defaults(fn=cmd_inject)


def _can_id_arg(text: str) -> int:
    try:
        return int(text, 0)
    except ValueError:  # argparse would name the converter ("invalid <lambda> value"), not what is expected
        raise argparse.ArgumentTypeError(f"{text!r}: expected a CAN ID (decimal, or 0x hexadecimal)") from None


def _frame_list(text: str) -> list[int]:
    try:
        frames = [int(x, 0) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected comma-separated minor-frame indices") from None
    if not frames or any(n < 0 for n in frames):
        raise argparse.ArgumentTypeError(f"{text!r}: expected comma-separated minor-frame indices (>= 0)")
    return frames


def resolve_channel(arg: str) -> str:
    p = Path(arg)
    if p.is_dir():
        info = p / "run.json"
        try:
            return str(json.loads(info.read_text())["channel"])
        except (OSError, ValueError, KeyError) as exc:
            raise FaultError(f"{info}: no run.json with a channel ({exc})") from None
    return arg


def run_resolved(out: Path) -> dict[str, Any] | None:
    """The resolved scenario of the run in ``out`` (None: an older run directory, or not ours)."""
    try:
        resolved = json.loads((out / "scenario.resolved.json").read_text())
    except (OSError, ValueError):
        return None
    return resolved if isinstance(resolved, dict) else None


def flown_catalogue(out: Path, resolved: dict[str, Any]) -> Catalogue | None:
    """The catalogue the run in ``out`` flies: the DBC its log recorded as it started (catalogue.dbc), with the
    scenario's periods and offsets. None when its log holds none (an older run, a log not opened yet, no log):
    then the run's DBC file is all there is to go by."""
    from tools.flightfiles import recorded_catalogue
    from tools.runlog.reader import read_early_attachment

    log = out / "run.mcap"
    try:
        text = read_early_attachment(log, "catalogue.dbc")  # the start of the log only: it is still being written
    except (OSError, ValueError):  # no log, or not an MCAP
        return None
    if text is None:
        return None
    try:
        return recorded_catalogue(resolved, {"catalogue.dbc": text}, log)
    except CatalogueError as exc:
        raise FaultError(f"the catalogue the run flies: {exc}") from None


def changed_dbc_note(resolved: dict[str, Any], flown: Catalogue | None) -> str | None:
    """What to tell a user whose DBC file is no longer the one the run flies (edited since it started)."""
    named = resolved.get("bus", {}).get("dbc")
    if flown is None or not named:
        return None
    try:
        if Path(named).read_bytes() == flown.text:
            return None
    except OSError:
        return None  # gone: nothing on disk to mistake for the run's catalogue
    return (
        f"{named} has changed since the run started: the run flies, and inject takes, the catalogue it started "
        "with (its run.mcap's catalogue.dbc)"
    )


def run_catalogue(resolved: dict[str, Any], dbc: str | None = None, flown: Catalogue | None = None) -> Catalogue:
    """The catalogue the run flies: its own DBC, periods and offsets (its CAN IDs, not the built-in ones).

    ``flown``: the DBC the run's log recorded as it started (``flown_catalogue``), which is what the run flies
    whatever its file says now. Without one (an older run) the run's DBC file ([bus] dbc in
    scenario.resolved.json) stands for it. ``dbc`` (``--dbc``) is not needed either way; it stands in for the
    run's file when there is no ``flown`` and the file cannot be read any more (moved, deleted, another
    checkout), and otherwise must give the same CAN IDs: the run flies the IDs it started with."""
    from tools.scenario import scenario_catalogue

    named = resolved.get("bus", {}).get("dbc")
    where = f"this run flies {named} (its scenario.resolved.json, [bus] dbc)"
    own: Catalogue | None = flown
    if flown is not None:
        where = "this run flies (its run.mcap's catalogue.dbc, recorded as it started)"
    else:
        try:
            own = scenario_catalogue(resolved)
        except CatalogueError as exc:
            if dbc is None:
                raise FaultError(
                    f"the run's catalogue: {exc} (give the DBC the run flies with --dbc, as a stand-in for its own)"
                ) from None
    if dbc is None and own is not None:
        return own
    try:
        given: Catalogue = scenario_catalogue({**resolved, "bus": {**resolved["bus"], "dbc": dbc}})
    except CatalogueError as exc:
        raise FaultError(f"--dbc: {exc}") from None
    if own is None:
        return given
    ids = {m.name: (m.frame_id, m.is_extended) for m in own.messages}
    theirs = {m.name: (m.frame_id, m.is_extended) for m in given.messages}
    for name in sorted(ids.keys() | theirs.keys()):
        if ids.get(name) != theirs.get(name):
            raise FaultError(
                f"--dbc {dbc}: {name} is {_id_text(theirs.get(name))} there, {_id_text(ids.get(name))} in the "
                f"catalogue {where}: leave --dbc out, a run's directory brings its own catalogue"
            )
    return own


def _id_text(key: tuple[int, bool] | None) -> str:
    if key is None:
        return "missing"
    return f"0x{key[0]:08X} (29-bit)" if key[1] else f"0x{key[0]:03X}"


def check_against_run(raw: dict[str, Any], out: Path, where: str, catalogue: Catalogue | None = None) -> None:
    """What only the run knows, checked before the fault is sent (the owner would refuse it on its own, but
    only in its log): the schedule's tasks, the messages its plant sends, the run's end and ticks.
    ``catalogue``: the run's, if already loaded (``run_catalogue``)."""
    resolved = run_resolved(out)
    if resolved is None:
        return  # an older run directory, or not ours: the hub and the owner still check
    from bus.schema import validate_section
    from flight_sw.apps.registry import TASK_NAMES
    from flight_sw.config import BUS_NODES, EXECUTIVE_SECTION
    from flight_sw.executive.schedule import load_schedule

    cat = run_catalogue(resolved) if catalogue is None else catalogue
    ex = validate_section(resolved.get("executive", {}), EXECUTIVE_SECTION, "[executive]")
    tasks = load_schedule(Path(resolved["scenario"]["dir"]) / ex["schedule"], TASK_NAMES).tasks
    messages = [m.name for m in cat.messages]
    signals = {m.name: [x.name for x in m.signals if x.name != "counter"] for m in cat.messages}
    f = parse_fault(raw, where, messages=messages, signals=signals, nodes=BUS_NODES, tasks=list(tasks))
    end_s = float(resolved["run"]["duration_s"])
    if f.at_ns is not None and f.at_ns / 1e9 >= end_s:
        raise FaultError(f"{where}: --at {f.at_ns / 1e9:g} s is at or after the run's end ({end_s:g} s)")
    try:
        check_fault_in_run(f, resolved, cat, where)
    except ConfigError as exc:  # the plant's sections, as the run validated them: not expected to fail
        raise FaultError(str(exc)) from None


def check_fault_in_run(f: Fault, resolved: dict[str, Any], catalogue: Catalogue, where: str) -> None:
    """What only the run knows about a fault (FaultError naming ``where``): the messages its plant sends, its end,
    its plant's ticks, its bit rate. A fault that fails here would be accepted and logged as injected while
    nothing changes; the scenario's [[inject]] (checked by fswemu run, which knows the plant: the flight
    software's own configuration does not) and ``fswemu inject OUT_DIR`` share these checks."""
    from bus.hubfaults import check_babble
    from bus.model import BusModel

    run = resolved["run"]
    end_ns = round(float(run["duration_s"]) * 1e9)
    tick_ns = int(run["tick_ns"])
    if f.at_ns is not None and f.at_ns >= end_ns:
        raise FaultError(
            f"{where}: at_s = {f.at_ns / 1e9:g} is at or after the run's end ({end_ns / 1e9:g} s): it would never "
            "happen (a shorter --duration than the scenario's faults?)"
        )
    late = [n for n in f.params.get("frames") or () if n >= int(run["n_ticks"])]
    if late:
        raise FaultError(
            f"{where}: frames = {late[0]} is at or after the run's end ({int(run['n_ticks'])} minor frames, "
            f"{end_ns / 1e9:g} s)"
        )
    msg = f.params.get("message")
    spec = None
    if f.owner == "plant" and msg is not None:
        from sim_plant.process import Plant

        sensors = {x.spec.name: x.spec for x in Plant(resolved, catalogue).sensors}
        if msg == "SYNC":
            raise FaultError(f"{where}: message = 'SYNC' is the lockstep's time, not a sensor (sync_lost, sync_noise)")
        if msg not in sensors:
            raise FaultError(f"{where}: this run's plant does not send {msg} (it sends {', '.join(sorted(sensors))})")
        spec = sensors[str(msg)]
    if f.owner == "plant" and f.at_ns is not None and f.duration_ns > 0:
        # a plant fault acts at the plant's ticks (a sensor fault: at its message's sends); a window without one
        # would be accepted and do nothing, not even log
        first = -(-f.at_ns // tick_ns) * tick_ns
        if spec is not None and spec.period_ns and not spec.per_tick:
            first = spec.offset_ns + max(0, -(-(f.at_ns - spec.offset_ns) // spec.period_ns)) * spec.period_ns
        if first >= f.at_ns + f.duration_ns:
            every = spec.period_ns if spec is not None and spec.period_ns and not spec.per_tick else tick_ns
            sent = f"{msg} is sent" if every != tick_ns else "the plant ticks"
            raise FaultError(
                f"{where}: the window at_s = {f.at_ns / 1e9:g}, duration_s = {f.duration_ns / 1e9:g} holds no "
                f"instant the fault can act at ({sent} every {every / 1e6:g} ms; the next is {first / 1e9:g} s)"
            )
    if f.kind == "babble":
        bus = resolved["bus"]
        check_babble(BusModel(int(bus["bitrate"]), int(bus["data_bitrate"])), f, where)


def check_scenario_faults(faults: Sequence[Fault], resolved: dict[str, Any], catalogue: Catalogue) -> None:
    """A scenario's [[inject]] entries, in order, against what only the run knows (ConfigError naming the entry)."""
    for n, f in enumerate(faults):
        try:
            check_fault_in_run(f, resolved, catalogue, f"[[inject]] #{n}")
        except FaultError as exc:
            raise ConfigError(str(exc)) from None
        # the same fault twice acts twice (a bias doubled, a babble at double rate) where one was meant
        same = next((m for m in range(n) if faults[m] == f), None)
        if same is not None:
            raise ConfigError(f"[[inject]] #{n}: the same fault as [[inject]] #{same} ({f.describe()}): give it once")


class _NoAnswer(Exception):
    """The hub did not answer a control request (gone, or too slow): what was done is not known."""


def _ask(node: BusNode, op: str, timeout_s: float, **req: Any) -> dict[str, Any]:
    """One control request to the hub and its answer (frames and other nodes' traffic skipped)."""
    node.control(op, id=op, **{k: v for k, v in req.items() if k != "id"})
    deadline = time.monotonic() + timeout_s
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            raise _NoAnswer(f"no answer from the hub within {timeout_s:g} s")
        node.settimeout(left)
        try:
            pkt = node.recv_packet()
        except TimeoutError:
            continue
        if not pkt:
            raise _NoAnswer("the hub closed the bus")
        if pkt[0] == PKT_CONTROL:
            reply = unpack_json(pkt)
            if reply.get("id") == op:
                return dict(reply)


def _check_frames_ahead(fault: Fault, bus_ns: Any, tick_ns: int, kind: str) -> None:
    """An overrun's --frames must lie ahead of the run: a frame already started is never hit."""
    if not isinstance(bus_ns, int) or isinstance(bus_ns, bool) or bus_ns <= 0:
        return  # the run has not started: every frame is ahead
    past = [n for n in fault.params.get("frames") or () if n * tick_ns <= bus_ns]
    if past:
        now = bus_ns // tick_ns
        raise FaultError(
            f"fswemu inject {kind}: frames = {past[0]} is past: the run is at minor frame {now} "
            f"({bus_ns / 1e9:g} s); give frames after it"
        )


def fault_table(a: argparse.Namespace) -> dict[str, Any]:
    raw: dict[str, Any] = {"kind": a.kind, "duration_s": a.duration_s}
    if a.at_s is not None:
        raw["at_s"] = a.at_s
    own = KIND_KEYS[a.kind]
    for key in (*NAME_KEYS, *FLOAT_KEYS, *INT_KEYS, "frames"):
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
        resolved = run_resolved(Path(a.channel)) if Path(a.channel).is_dir() else None
        note = None
        if resolved is not None:
            flown = flown_catalogue(Path(a.channel), resolved)
            note = changed_dbc_note(resolved, flown)
            cat = run_catalogue(resolved, a.dbc, flown)  # the run's CAN IDs: a DBC of its own may have moved them
        else:
            try:
                cat = load_catalogue(a.dbc)
            except CatalogueError as exc:
                raise FaultError(f"--dbc: {exc}") from None
        messages = [m.name for m in cat.messages]
        signals = {m.name: [s.name for s in m.signals if s.name != "counter"] for m in cat.messages}
        try:
            fault = parse_fault(raw, f"fswemu inject {a.kind}", messages=messages, signals=signals)
        except FaultError as exc:
            # a message added to the file since the run started is not one the run sends: say why it is unknown
            raise FaultError(f"{exc} ({note})" if note else str(exc)) from None
        if not a.timeout > 0:
            raise FaultError(f"--timeout {a.timeout:g}: must be more than 0 s (the request goes out in any case)")
        if not a.timeout <= MAX_TIMEOUT_S:  # a socket's timeout is a C timeval: inf or 1e300 does not fit
            raise FaultError(f"--timeout {a.timeout:g}: must be at most {MAX_TIMEOUT_S:g} s")
        channel = resolve_channel(a.channel)
        if Path(a.channel).is_dir():
            try:
                check_against_run(
                    raw, Path(a.channel), f"fswemu inject {a.kind}", cat if resolved is not None else None
                )
            except FaultError as exc:
                raise FaultError(f"{exc} ({note})" if note else str(exc)) from None
            if (Path(a.channel) / "summary.json").exists():
                raise FaultError(f"{a.channel}: that run has ended (its summary.json is written): nothing to inject")
    except (FaultError, ValueError) as exc:
        text = str(exc)  # a fault's own checks already say "fswemu inject KIND: ..."
        print(text if text.startswith("fswemu inject") else f"fswemu inject: {text}", file=sys.stderr)
        return 2
    req: dict[str, Any] = {"fault": raw, "id": "inject"}
    if resolved is not None or a.dbc is not None:
        # the hub keeps bus faults off the lockstep handshake: the run's catalogue's IDs for it (a bare socket
        # and the built-in catalogue say nothing, so as not to undo the IDs the hub was started with)
        req["handshake_ids"] = [cat.message(m).frame_id for m in HANDSHAKE_MESSAGES if m in cat.by_name]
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
        if resolved is not None and fault.params.get("frames"):
            # the executive takes frames it has already run and never hits them: the bus's time says which
            stats = _ask(node, "stats", a.timeout)
            _check_frames_ahead(fault, stats.get("last_end_ns"), int(resolved["run"]["tick_ns"]), a.kind)
        reply = _ask(node, "inject", a.timeout, **req)
    except _NoAnswer as exc:
        print(f"fswemu inject: {exc}", file=sys.stderr)
        return 1
    except FaultError as exc:
        print(f"fswemu inject: {exc}", file=sys.stderr)
        return 2
    finally:
        node.close()
    if not reply.get("ok"):
        # nothing was armed, and why is the request's (past --at, no such node, no run on the bus): as for a
        # request refused before it was sent; 1 stays for an answer that never came (the outcome unknown)
        print(f"fswemu inject: refused: {reply.get('error')}", file=sys.stderr)
        return 2
    owner = reply.get("owner", fault.owner)
    when = f" from {reply['at_s']:g} s" if "at_s" in reply else ""
    if note:
        print(f"fswemu inject: note: {note}", file=sys.stderr)
    if reply.get("unconfirmed"):
        # the owner did not answer within the hub's wait: handed over, not known to be armed
        print(f"fswemu inject: {fault.describe()} handed to the {owner} (it did not confirm it{when})")
        return 0
    armed = "armed by" if owner != "hub" else "handed to"
    print(f"fswemu inject: {fault.describe()} {armed} the {owner}{when}")
    return 0
