"""The flight-software process: the executive and its tasks on the bus (started by fswemu run)."""

from __future__ import annotations

import argparse
import gc
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

from bus import rtclock
from bus.catalogue import load_catalogue
from bus.node import BUS_CONNECT_TIMEOUT_S, BusConnectionError, BusNode
from bus.schema import ConfigError
from bus.telemetry import REC_FINAL, REC_HELLO, TelemetryLink, pack_json
from bus.wire import FSW_NODE_ID, PLANT_NODE_ID, pack_frames
from flight_sw.apps.mavlink.task import MavlinkTask
from flight_sw.config import build_flight_software
from flight_sw.executive.executive import Executive, host_wall
from flight_sw.executive.task import EVENT_INFO, EVENT_WARNING
from flight_sw.executive.timesource import (
    EndReason,
    LockstepSource,
    RealtimeSource,
    TimeSource,
    expected_inputs,
)
from flight_sw.mavlink.link import MavlinkLink, url_problem


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m flight_sw", description="fswemu flight software (started by fswemu run)"
    )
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
        fsw = build_flight_software(resolved, catalogue)
    except (ConfigError, ValueError) as exc:
        print(f"fswemu fsw: {exc}", file=sys.stderr)
        return 2
    tel = TelemetryLink(args.telemetry or None)
    try:
        node = BusNode(args.channel, "fsw", node_id=FSW_NODE_ID, connect_timeout_s=BUS_CONNECT_TIMEOUT_S)
    except BusConnectionError as exc:
        print(f"fswemu fsw: {exc}", file=sys.stderr)
        return 3
    try:
        start = node.wait_for_start()
    except BusConnectionError as exc:
        print(f"fswemu fsw: {exc}", file=sys.stderr)
        return 3
    node_id = node.node_id
    send_packet = node.send_packet

    def send(frames: list[tuple[int, int, int, bytes]]) -> None:
        send_packet(pack_frames(node_id, frames))

    run = resolved["run"]
    source: TimeSource
    sim_clock = None
    notes = []
    if run["mode"] == "realtime":
        rt = RealtimeSource(node, int(run["n_ticks"]), int(start["epoch_ns"]), spin_ns=fsw.spin_ns)
        source = rt
        sim_clock = rt.sim_now
        if fsw.sched_fifo:
            why = rtclock.try_sched_fifo()
            if why is None:
                notes.append(("sched_fifo_granted", "the executive runs under SCHED_FIFO", EVENT_INFO))
            else:
                notes.append(("sched_fifo_refused", f"SCHED_FIFO refused ({why}); running SCHED_OTHER", EVENT_WARNING))
    else:
        expected = expected_inputs(
            catalogue, "PLANT", fsw.schedule.minor_period_ns, fsw.schedule.hyperperiod, fsw.consumed_messages
        )
        source = LockstepSource(node, int(run["n_ticks"]), expected)
    ex = Executive(
        fsw.schedule,
        fsw.tasks,
        catalogue,
        fsw.config,
        send,
        tel,
        injections=fsw.injections,
        sim_clock=sim_clock,
        cost_model=fsw.cost_model if sim_clock is None else host_wall,
    )
    link = _ground_link(ex, fsw.tasks.get("mavlink"), catalogue, node, tel, sim_clock, fsw.spin_ns, notes)
    tel.put(pack_json(REC_HELLO, 0, {**fsw.hello(ex.task_names, run["mode"]), "pid": os.getpid()}))
    ex.event(
        EVENT_INFO,
        "executive_start",
        f"executive started: {run['mode']}, {fsw.schedule.minor_frame_hz:g} Hz minor frame, "
        f"{len(ex.task_names)} tasks ({', '.join(ex.task_names)}), lateness policy {fsw.config.policy.kind}",
        t_ns=0,
    )
    for name, text, level in notes:
        ex.event(level, name, text, t_ns=0)
    tel.flush()
    # Everything built so far lives for the whole run: out of the collector's sight, so that a full
    # collection in flight (which would walk it all) costs microseconds, not a millisecond in some task.
    gc.collect()
    gc.freeze()
    t0 = time.perf_counter()
    try:
        end = source.run(ex)
    except KeyboardInterrupt:  # Ctrl-C reaches the whole process group: stop, but keep the records
        end = EndReason(False, "interrupted")
    wall = time.perf_counter() - t0
    t_end = ex.next_frame * ex.period_ns
    # with a cost model the CPU may decide a skip after the last tick: the end is not stamped before it
    ex.event(
        EVENT_INFO if end.ok else EVENT_WARNING,
        "executive_end",
        f"executive stopped: {end.text}",
        t_ns=max(t_end, ex.last_event_ns),
    )
    if link is not None:
        link.close(t_end)  # its last packets (the end's STATUSTEXT, a final HEARTBEAT) before the last flush
    ex.finish(t_end)
    link_final = {"mavlink": link.summary()} if link is not None else _link_failure(notes, fsw.tasks.get("mavlink"))
    tel.put(
        pack_json(
            REC_FINAL,
            t_end,
            {
                "source": "fsw",
                "frames": ex.next_frame,
                "wall_s": wall,
                "logging_ns": ex.logging_ns,
                "counters": ex.counters.as_dict(),
                "task_overruns": ex.task_overruns,
                "ok": end.ok,
                "end": end.text,
                "task_results": fsw.task_summaries(),
                **link_final,
                "stopped_by_ground": ex.stop_reason is not None,
            },
        )
    )
    tel.close()
    node.close()
    if not end.ok:
        print(f"fswemu fsw: stopping: {end.text}", file=sys.stderr)
        return 3
    return 0


def _link_failure(notes: list[tuple[str, str, int]], task: object) -> dict[str, object]:
    """A ground link that did not open, for the final record: fswemu run says it (summary.json warnings)."""
    why = next((text for name, text, _level in notes if name == "mavlink_unavailable"), None)
    if why is None or not isinstance(task, MavlinkTask):
        return {}
    return {"mavlink": {"url": task.cfg["url"], "error": why}}


def _ground_link(
    ex: Executive,
    task: object,
    catalogue: object,
    node: BusNode,
    tel: TelemetryLink,
    sim_clock: Callable[[], int] | None,
    spin_ns: int,
    notes: list[tuple[str, str, int]],
) -> MavlinkLink | None:
    """The MAVLink ground link, when the mavlink task is scheduled and [mavlink] enabled (docs/mavlink.md)."""
    if not isinstance(task, MavlinkTask) or not task.cfg["enabled"]:
        return None
    try:
        link = MavlinkLink(
            ex,
            task,
            catalogue,
            node=node,
            telemetry=tel,
            sim_clock=sim_clock,
            # realtime: the link's work ends this long before the next frame's wake-up (its spin, and a margin)
            guard_ns=spin_ns + 100_000,
            nodes_by_id={**node.nodes, FSW_NODE_ID: "fsw", PLANT_NODE_ID: "plant"},
        )
    except OSError as exc:
        # fswemu run refused a URL that could not open (link.check_ground_link); this is a port taken since,
        # and the flight software flies on without its ground link: an event here, a warning of the run
        why = f"no ground link on {task.cfg['url']}: {url_problem(task.cfg['url'], exc)}"
        notes.append(("mavlink_unavailable", why, EVENT_WARNING))
        return None
    notes.append(
        (
            "mavlink_link",
            f"ground link on {task.cfg['url']} (MAVLink 2, system {task.cfg['system_id']}, "
            f"{len(link.params)} parameters)",
            EVENT_INFO,
        )
    )
    return link
