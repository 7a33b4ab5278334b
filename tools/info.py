"""``fswemu info RUN.mcap``: what a log holds and how the run's timing went.

Works on finished and on crashed (unfinished) logs alike. The timing summary is recomputed from
/fsw/timing and /fsw/frame with the same code that writes summary.json, so the two agree.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from bus.telemetry import (
    ACT_DEADLINE_MISSED,
    ACT_INJECTED,
    ACT_MORE,
    ACT_OVERRUN,
    ACT_SAFE_SKIPPED,
    ACT_SLICE,
    ACT_STALE,
    ACT_TARGET_OVERRUN,
    FRM_BARRIER_MISS,
    FRM_CATCH_UP,
    FRM_OVERRUN,
    FRM_SAFE_MODE,
    FRM_SKIPPED,
    FRM_TARGET_OVERRUN,
)
from tools.runlog.reader import (
    CorruptLogError,
    LogHealth,
    NotMcapError,
    NotRunLogError,
    check_log,
    iter_messages,
    log_error_text,
    read_attachments,
    read_metadata,
    read_run_summary,
    require_run_log,
)
from tools.runstats import RunStats


def meta_value(text: str) -> Any:
    """Metadata values are strings as written, anything else as JSON (tools/logsink.py)."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def stats_from_log(path: Path) -> tuple[RunStats, dict[str, dict[str, str]]]:
    meta = read_metadata(path)
    st = RunStats()
    fsw = meta.get("fsw", {})
    if fsw:
        st.period_ns = int(meta_value(fsw.get("minor_period_ns", "0")) or 0)
        st.overrun_clock = str(meta_value(fsw.get("overrun_clock", "cpu")) or "cpu")
    topics = ["/fsw/timing", "/fsw/frame", "/fsw/counters", "/can/frames"]
    for topic, _t, data in iter_messages(path, topics, log_time_order=False):
        m = json.loads(data)
        if topic == "/fsw/timing":
            flags = (
                (ACT_OVERRUN if m["overrun"] else 0)
                | (ACT_STALE if m["stale_inputs"] else 0)
                | (ACT_INJECTED if m["injected"] else 0)
                | (ACT_SAFE_SKIPPED if m["safe_mode_skipped"] else 0)
                | (ACT_TARGET_OVERRUN if m["target_overrun"] else 0)
                | (ACT_SLICE if m.get("slice") else 0)
                | (ACT_MORE if m.get("more") else 0)
                | (ACT_DEADLINE_MISSED if m.get("deadline_missed") else 0)
            )
            st.add_activation(
                m["task"],
                round(m["exec_wall_us"] * 1000),
                round(m["exec_cpu_us"] * 1000),
                round(m["budget_us"] * 1000),
                flags,
                round(m["exec_target_us"] * 1000),
            )
        elif topic == "/fsw/frame":
            flags = (
                (FRM_OVERRUN if m["overrun"] else 0)
                | (FRM_SKIPPED if m["skipped"] else 0)
                | (FRM_SAFE_MODE if m["safe_mode"] else 0)
                | (FRM_CATCH_UP if m["catch_up"] else 0)
                | (FRM_BARRIER_MISS if m["barrier_miss"] else 0)
                | (FRM_TARGET_OVERRUN if m["target_overrun"] else 0)
            )
            st.add_frame(
                m["frame"],
                m["t_sched_ns"],
                m["t_start_ns"],
                m["t_ready_ns"],
                round(m["exec_wall_us"] * 1000),
                round(m["exec_cpu_us"] * 1000),
                flags,
                round(m["exec_target_us"] * 1000),
            )
        elif topic == "/fsw/counters":
            st.counters = {k: v for k, v in m.items() if k != "t_ns"}
        else:
            from bus.timing import frame_duration_ns

            dur = frame_duration_ns(m["dlc"], m["extended"], m["fd"], m["fd"])
            st.add_bus_frame(m["message"] or None, m["t_ns"], m["tq_ns"], dur)
    return st, meta


def robot_section(path: Path, topics: dict[str, int]) -> dict[str, Any] | None:
    """The robot figures of a run (tools/robot_report.py), recomputed from its truth and its scenario."""
    if not topics.get("/plant/robot/truth"):
        return None
    from tools.robot_report import run_report

    try:
        resolved = json.loads(read_attachments(path)["scenario.resolved.json"])
        return run_report(path, resolved)
    except (KeyError, ValueError) as exc:
        return {"error": f"robot figures not computed: {exc}"}


def info(path: Path, *, as_json: bool = False) -> int:
    if path.suffix == ".json":
        from tools.robot_report import print_table_summary

        if not path.exists():
            print(f"fswemu info: {path}: no such file", file=sys.stderr)
            return 2
        if path.is_file() and print_table_summary(path, as_json):
            return 0
        print(f"fswemu info: {path}: not a run.mcap (nor a robot-table summary.json)", file=sys.stderr)
        return 2
    try:
        summ = read_run_summary(path)
        require_run_log(path, summ)
        # Every chunk, attachment and metadata record, not only those the figures below read: damage anywhere
        # must not pass as a healthy log.
        health = check_log(path)
    # CorruptLogError: a finished log whose metadata record (read through the index) is damaged
    except (FileNotFoundError, NotMcapError, NotRunLogError, CorruptLogError) as exc:
        print(f"fswemu info: {log_error_text(path, exc)}", file=sys.stderr)
        return 2
    if health.damaged:
        print(f"fswemu info: {path}: damaged log: {_damage_text(health)}", file=sys.stderr)
    try:
        st, meta = stats_from_log(path)
    # a damaged chunk (CorruptLogError is a ValueError), or records that are not what fswemu writes
    except (KeyError, TypeError, IndexError, ValueError) as exc:
        if not health.damaged:  # (else the damage is said above, and this is what it costs)
            print(f"fswemu info: {log_error_text(path, exc)}", file=sys.stderr)
        _print_readable(path, summ, health, as_json)
        return 2
    timing = st.summary()
    run = meta.get("run", {})
    ended = meta.get("summary", {})  # the runner's summary.json, when it closed the log
    error = ended.get("error")
    out: dict[str, Any] = {
        "file": str(path),
        "complete": summ.complete,
        "readable": True,  # the figures below could be computed (false: only what the index says; see damaged)
        # how the run ended: "ok", "failed" (error says why), or null (a crashed log, a replay's log)
        "run_status": ended.get("status"),
        "run_error": None if error in (None, "null") else error,
        "run_warnings": summary_warnings(ended.get("warnings")),
        "scenario": run.get("scenario"),
        "mode": run.get("mode"),
        "seed": _int_or_none(run.get("seed")),  # an MCAP metadata value is a string; summary.json's is a number
        "git_revision": run.get("git_revision"),
        "duration_s": (summ.end_time - summ.start_time) / 1e9
        if summ.end_time is not None and summ.start_time is not None
        else 0.0,
        "messages": summ.message_count,
        "topics": dict(sorted(summ.topics.items())),
        "attachments": sorted(summ.attachment_names),
        "metadata": sorted(meta),
        "timing": {
            k: timing[k]
            for k in (
                "frames",
                "frames_skipped",
                "sim_time_s",
                "tasks",
                "frame_start_lateness_us",
                "input_latency_us",
                "frame_utilisation_pct",
                "target_frame_utilisation_pct",
            )
        },
        "bus": timing["bus"],
        "counters": st.counters,
        **_health_json(health),
    }
    robot = robot_section(path, summ.topics)
    if robot is not None:
        out["robot"] = robot
    status = 2 if health.damaged else 0  # the figures above leave out what the damage holds
    if as_json:
        print(json.dumps(out, indent=2))
        return status
    print(f"{path}: {'complete' if summ.complete else 'UNFINISHED (crashed run; fswemu salvage can rebuild it)'}")
    _print_damage(health)
    if out["run_status"] == "failed":
        print(f"  the run FAILED: {out['run_error']}")
    for w in out["run_warnings"]:
        print(f"  warning: {w}")
    print(f"  scenario {out['scenario']}  mode {out['mode']}  seed {out['seed']}  revision {out['git_revision']}")
    print(f"  {out['messages']} messages over {out['duration_s']:.3f} s of simulation time")
    print("  topics:")
    for t, n in out["topics"].items():
        print(f"    {t:<32} {n:>9}")
    print(f"  attachments: {', '.join(out['attachments']) or '-'}")
    print(f"  frames run {timing['frames']}, skipped {timing['frames_skipped']}, sim time {timing['sim_time_s']:.3f} s")
    lat = timing["frame_start_lateness_us"]
    print(f"  frame-start lateness µs: p50 {lat['p50']}  p99 {lat['p99']}  max {lat['max']}")
    print(
        f"  {'task':<14} {'activations':>11} {'budget µs':>10} {'mean µs':>9} {'p99 µs':>9} {'max µs':>9} "
        f"{'overruns':>8}"
    )
    for name, t in timing["tasks"].items():
        e = t["exec_us"]
        print(
            f"  {name:<14} {t['activations']:>11} {t['budget_us']:>10.1f} {e['mean'] or 0:>9.2f} "
            f"{e['p99'] or 0:>9.2f} {e['max'] or 0:>9.2f} {t['overruns']:>8}"
        )
    print(f"  bus: {timing['bus']['frames']} frames, load {timing['bus']['load_pct']:.2f} %")
    if st.counters:
        notable = {
            k: v
            for k, v in st.counters.items()
            if v and k not in ("frames_received", "frames_sent", "slots_processed", "peak_frame_exec_ns")
        }
        print(f"  counters: {', '.join(f'{k}={v}' for k, v in notable.items()) or 'no anomalies'}")
    if robot is not None:
        if "error" in robot:
            print(f"  robot: {robot['error']}")
        else:
            from tools.robot_report import table_text

            print(f"  robot (residual vibration from {robot['settle_s']} s after each segment's motion):")
            print("    " + table_text([robot]).replace("\n", "\n    "))
    return status


def _health_json(health: LogHealth) -> dict[str, Any]:
    return {
        # true: a chunk, attachment or metadata record does not read back (the figures leave out what it holds)
        "damaged": health.damaged,
        "damaged_chunks": health.damaged_chunks,
        "damaged_records": health.damaged_records,
        # an unfinished log: bytes after the last record read (a crash's torn tail, or everything from the damage)
        "unread_bytes": health.unread_bytes,
        "read_stopped": health.read_stopped,
    }


def _damage_text(health: LogHealth) -> str:
    parts = []
    if health.damaged_chunks:
        c = health.damaged_chunks[0]
        parts.append(
            f"{len(health.damaged_chunks)} chunk(s) do not read back (first at offset {c['offset']}: {c['reason']})"
        )
    if health.damaged_records:
        r = health.damaged_records[0]
        parts.append(
            f"{len(health.damaged_records)} other record(s) do not (first: {r['kind']} at offset {r['offset']}: "
            f"{r['reason']})"
        )
    return "; ".join(parts) + "; fswemu salvage recovers everything else"


def _print_damage(health: LogHealth) -> None:
    for c in health.damaged_chunks:
        print(
            f"  DAMAGED chunk at offset {c['offset']} ({c['bytes']} bytes, {', '.join(c['topics']) or 'no index'}): "
            f"{c['reason']}"
        )
    for r in health.damaged_records:
        print(f"  DAMAGED {r['kind']} at offset {r['offset']} ({r['bytes']} bytes): {r['reason']}")
    if health.damaged and health.read_stopped is not None:
        print(
            f"  read up to the damage only ({health.unread_bytes} bytes after it unread): "
            "the figures below leave out the rest"
        )


def _print_readable(path: Path, summ: Any, health: LogHealth, as_json: bool) -> None:
    """What the index still says of a log whose records cannot all be read: its topics and message counts."""
    if as_json:  # --json is read by scripts: JSON or nothing on standard output
        out = {
            "file": str(path),
            "complete": summ.complete,
            "readable": False,  # the figures of a healthy log (timing, bus, counters) could not be computed
            "messages": summ.message_count,
            "topics": dict(sorted(summ.topics.items())),
            "attachments": sorted(summ.attachment_names),
            **_health_json(health),
        }
        print(json.dumps(out, indent=2))
        return
    print(f"{path}: {'complete' if summ.complete else 'UNFINISHED'} index, records not all readable; the index says:")
    _print_damage(health)
    print(f"  {summ.message_count} messages")
    for t, n in sorted(summ.topics.items()):
        print(f"    {t:<32} {n:>9}")
    print(f"  attachments: {', '.join(summ.attachment_names) or '-'}")


def summary_warnings(raw: str | None) -> list[str]:
    """summary.json's ``warnings`` as the log's metadata holds it (a JSON string; absent in older logs)."""
    try:
        v = json.loads(raw) if raw else []
    except ValueError:
        return [str(raw)]
    return [str(w) for w in v] if isinstance(v, list) else [str(v)]


def _int_or_none(v: Any) -> int | None:
    try:
        return int(v)
    except (TypeError, ValueError):
        return None
