"""``fswemu review RUN.mcap [--html REPORT.html] [--limits LIMITS.toml] [--json]``: anomaly review of a run.

What a reviewer looks at first, from the log alone:
- a **timeline** of events: every warning or worse the flight software, the plant and the run logged
  (stale data, augmentation off, guidance fallbacks, deadline misses, skipped slots, safe mode, injected
  faults, process exits, ...), plus what the timing records show: frame overruns, budget overruns (on the
  emulated computer when there was one), skipped frames, barrier misses, stale inputs, runs of them folded
  into one line with their count and span;
- **limit checks** on signals from a limits file (below): the first violation, its value, how many samples;
- **per-app plots**: launch (altitude, speed, flight-path angle, omega, alpha3, theta_r against theta),
  lateral (beta, p, r, phi and the commands), robot (tip path against the command, tip deflection), and the
  bus load over time (1 s bins, from the frames' worst-case durations);
- the **first anomaly in its context**: the signals of every model 2 s either side of it, marked.

LIMITS.toml::

    [limits."aircraft.beta"]           # MODEL.SIGNAL (the signals below) or "TOPIC:FIELD" (FIELD.0 for a vector)
    max_abs = 0.1
    [limits."robot.tip_deflection_mm"]
    max = 40
    [limits."launch_vehicle.attitude_error_deg"]
    max = 2.0

Keys: ``max``, ``min``, ``max_abs``, and ``after_s`` / ``before_s`` (the window it is checked in).
docs/review_limits.toml is an example. Exit 0 when every limit holds (or none given), 1 when one is violated
or the run failed (the report leads with why), 2 on bad input.
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
import re
import sys
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from tools.info import meta_value, summary_warnings
from tools.runlog.reader import (
    iter_topic_data,
    log_error_text,
    read_attachments,
    read_metadata,
    read_run_summary,
    refuse_overwrite,
    require_run_log,
)

LEVELS = {1: "debug", 2: "info", 3: "warning", 4: "error", 5: "fatal"}
# Information-level events a reviewer still wants on the timeline: mode changes and phase transitions.
MODE_EVENT = re.compile(r"mode|stage|engaged|resumed|fallback|^pa_|plane_set|injected|^param_set|^ground_")


def _v(key: str) -> Callable[[dict[str, Any]], float]:
    return lambda m: float(m[key])


def _i(key: str, i: int) -> Callable[[dict[str, Any]], float]:
    return lambda m: float(m[key][i])


# model -> signal -> function of one truth record
SIGNALS: dict[str, dict[str, Callable[[dict[str, Any]], float]]] = {
    "aircraft": {
        "beta": _v("beta"),
        "p": _v("p"),
        "r": _v("r"),
        "phi": _v("phi"),
        "a_roll_cmd": _i("u", 0),
        "a_yaw_cmd": _i("u", 1),
    },
    "launch_vehicle": {
        "altitude_km": _v("altitude_km"),
        "speed_mps": _v("speed_mps"),
        "flight_path_angle_deg": _v("flight_path_angle_deg"),
        "theta_deg": _v("theta_deg"),
        "theta_r_deg": _v("theta_r_deg"),
        "attitude_error_deg": lambda m: math.hypot(m["theta_deg"] - m["theta_r_deg"], m["psi_deg"] - m["psi_r_deg"]),
    },
    "robot": {
        "tip_deflection_mm": lambda m: (
            1e3 * math.hypot(m["tip_xy"][0] - m["tip_xy_rigid"][0], m["tip_xy"][1] - m["tip_xy_rigid"][1])
        ),
        "tip_x_m": _i("tip_xy", 0),
        "tip_y_m": _i("tip_xy", 1),
    },
}
# bus signals plotted with the apps: (topic, field, label)
BUS_SIGNALS = {
    "launch_vehicle": [("/can/GUID_CMD", "omega", "omega (rad/s)"), ("/can/ATT_REF", "alpha3", "alpha3 (rad)")],
}


class ReviewError(ValueError):
    pass


@dataclass
class Series:
    t: np.ndarray
    y: np.ndarray


def _json_array(msgs: list[bytes]) -> list[dict[str, Any]]:
    return msgspec.json.decode(b"[" + b",".join(msgs) + b"]") if msgs else []


# What reading a log whose records are not what fswemu writes raises (a foreign or edited file): a field
# missing (KeyError), of another type (TypeError, IndexError), or not JSON at all (DecodeError, ValueError).
_CONTENT_ERRORS = (FileNotFoundError, msgspec.DecodeError, KeyError, TypeError, IndexError, ValueError)


def load(path: Path) -> dict[str, Any]:
    try:
        return _load(path)
    except ReviewError:
        raise
    except _CONTENT_ERRORS as exc:
        raise ReviewError(log_error_text(path, exc)) from None


def _load(path: Path) -> dict[str, Any]:
    summ = read_run_summary(path)
    require_run_log(path, summ)
    atts = read_attachments(path)
    resolved = json.loads(atts["scenario.resolved.json"]) if "scenario.resolved.json" in atts else {}
    meta = read_metadata(path)
    cost_model = meta_value(meta.get("fsw", {}).get("cost_model", '"ideal"'))
    truth_topics = [t for t in summ.topics if t.startswith("/plant/") and t.endswith("/truth")]
    bus_topics = sorted({t for sig in BUS_SIGNALS.values() for t, _f, _l in sig} & set(summ.topics))
    wanted = [
        "/fsw/events",
        "/plant/events",
        "/run/events",
        "/fsw/frame",
        "/fsw/timing",
        "/fsw/counters",
        "/can/frames",
    ]
    raw: dict[str, list[bytes]] = {t: [] for t in [*wanted, *truth_topics, *bus_topics]}
    log_ns: dict[str, list[int]] = {t: [] for t in raw}
    for t, lt, data in iter_topic_data(path, raw):
        raw[t].append(data)
        log_ns[t].append(lt)
    return {
        "path": path,
        # a salvaged log is a whole MCAP file, but without the summary a run (or replay) writes as it ends
        "complete": summ.complete and "summary" in meta,
        "resolved": resolved,
        "scenario": resolved.get("scenario", {}).get("name") or meta["run"].get("scenario"),
        # the runner's own verdicts on the whole run (an overloaded bus, ...): summary.json's warnings
        "warnings": summary_warnings(meta.get("summary", {}).get("warnings")),
        "end_s": _end_s(meta, summ.end_time),
        "log_ns": log_ns,
        "bitrate": int(resolved.get("bus", {}).get("bitrate", 1_000_000)),
        "data_bitrate": int(resolved.get("bus", {}).get("data_bitrate", 2_000_000)),
        "records": {t: _json_array(v) for t, v in raw.items()},
        "truth_topics": truth_topics,
        "topics": dict(summ.topics),
        "emulated": cost_model in ("table", "measured"),
        # the runner's verdict: "ok", "failed" (a process died, the run was interrupted, ...) or None (no summary)
        "status": meta_value(meta.get("summary", {}).get("status", "null")),
        "error": meta_value(meta.get("summary", {}).get("error", "null")),
        "has_summary": "summary" in meta,
    }


def _end_s(meta: dict[str, dict[str, str]], end_ns: int | None) -> float:
    """The simulation time the run reached (its summary's), else the log's last message time."""
    try:
        return float(meta_value(meta.get("summary", {})["sim_time_s"]))
    except (KeyError, TypeError, ValueError):
        return (end_ns or 0) * 1e-9


# the runner's failure text (tools/run.py): "the plant (pid 15328) exited with status 70 at sim time 1.491 s"
_FAILED_PROCESS = re.compile(
    r"^(the flight software|the plant|the bus hub|[\w-]+) \(pid \d+\) .*? at sim time ([0-9.]+) s"
)
_PROCESS_OF_LABEL = {"the flight software": "fsw", "the plant": "plant", "the bus hub": "hub"}


def failure(run: dict[str, Any]) -> dict[str, Any] | None:
    """Why the run ended early, if it did: the process that failed, when (simulation time), the error text.

    The runner's summary says it (status "failed", error); a log cut before its summary still holds the
    runner's event of a process that died (``NAME_exit`` at error level), and that is the failure then. A
    replay's log has a summary of its own, without a status: the recorded run's exit events in it are
    copies, on the timeline, not the replay's failure."""
    exits = sorted(
        (
            m
            for m in run["records"]["/run/events"]
            if str(m.get("name", "")).endswith("_exit") and int(m.get("level", 0)) >= 4
        ),
        key=lambda m: _stamp_ns(m, 0),
    )
    if run.get("status") == "failed":
        text = str(run.get("error") or "the run failed (its summary gives no reason)")
    elif not run.get("has_summary", True) and exits:
        text = f"{exits[0]['message']} (the log ends without the run's summary)"
    else:
        return None
    hit = _FAILED_PROCESS.match(text)
    process = _PROCESS_OF_LABEL.get(hit.group(1), hit.group(1)) if hit else None
    if process is None and run.get("status") != "failed" and exits:
        process = str(exits[0]["name"])[: -len("_exit")]
    # the process's exit event is stamped exactly; the summary's text rounds to the millisecond
    own = next((m for m in exits if m["name"] == f"{process}_exit"), None)
    if own is not None:
        t_s = _stamp_ns(own, 0) * 1e-9
    elif hit:
        t_s = float(hit.group(2))
    else:
        t_s = run["end_s"]
    return {"process": process, "t_s": t_s, "t_ns": round(t_s * 1e9), "error": text}


def _signals(run: dict[str, Any]) -> dict[str, Series]:
    out: dict[str, Series] = {}
    for topic in run["truth_topics"]:
        model = topic.split("/")[2]
        recs = sorted(run["records"][topic], key=lambda m: m["t_ns"])
        if not recs:
            continue
        t = np.array([m["t_ns"] * 1e-9 for m in recs])
        for name, fn in SIGNALS.get(model, {}).items():
            try:
                out[f"{model}.{name}"] = Series(t, np.array([fn(m) for m in recs], dtype=float))
            except (KeyError, TypeError, IndexError):
                continue
    return out


def _field_series(run: dict[str, Any], topic: str, field: str) -> Series:
    recs = run["records"].get(topic)
    if recs is None:
        if topic not in run["topics"]:
            known = ", ".join(t for t, n in sorted(run["topics"].items()) if n)
            raise ReviewError(f"limits: {topic}:{field}: the log has no topic {topic!r} (topics: {known})")
        # a topic the review itself does not read (any /can/MESSAGE, say): read it for this limit
        read = list(iter_topic_data(run["path"], [topic]))
        recs = _json_array([data for _t, _lt, data in read])
        run["records"][topic] = recs
        run["log_ns"][topic] = [lt for _t, lt, _d in read]
    key, _, idx = field.partition(".")
    try:
        vals = [
            (_stamp_ns(m, lt), m[key][int(idx)] if idx else m[key])
            for m, lt in zip(recs, run["log_ns"][topic], strict=True)
        ]
    except (KeyError, IndexError, ValueError, TypeError):
        raise ReviewError(f"limits: {topic}:{field}: no such field in its messages") from None
    if vals and isinstance(vals[0][1], list):
        raise ReviewError(
            f"limits: {topic}:{field} is a vector of {len(vals[0][1])}: name an element ({field}.0, {field}.1, ...)"
        )
    try:
        y = np.array([float(b) if b is not None else math.nan for _, b in vals])
    except (TypeError, ValueError):
        raise ReviewError(f"limits: {topic}:{field}: not a number in its messages") from None
    order = np.argsort([a for a, _ in vals], kind="stable")
    return Series(np.array([a * 1e-9 for a, _ in vals])[order], y[order])


def _stamp_ns(m: dict[str, Any], log_ns: int) -> int:
    """When a record happened: its own stamp where it has one, else its MCAP log time (simulation ns).

    Event records (foxglove.Log) carry a ``timestamp``, not ``t_ns``; timing records carry neither.
    """
    if "t_ns" in m:
        return int(m["t_ns"])
    ts = m.get("timestamp")
    if isinstance(ts, dict) and "sec" in ts:
        return int(ts["sec"]) * 1_000_000_000 + int(ts.get("nsec", 0))
    return log_ns


def timeline(run: dict[str, Any]) -> list[dict[str, Any]]:
    """Warnings and worse from the event topics, and the timing records' anomalies folded into runs."""
    items: list[dict[str, Any]] = []
    for topic in ("/fsw/events", "/plant/events", "/run/events"):
        for m in run["records"][topic]:
            # injected faults and mode changes are logged as information, but they are what a review is about
            if m["level"] < 3 and not MODE_EVENT.search(m["name"]):
                continue
            ts = m["timestamp"]
            items.append(
                {
                    "t_s": ts["sec"] + ts["nsec"] * 1e-9,
                    "kind": m["name"],
                    "level": LEVELS.get(m["level"], str(m["level"])),
                    "source": m.get("file", topic.split("/")[1]),
                    "text": m["message"],
                    "count": 1,
                }
            )
    # A failed run: why it ended, at the instant it did (the review's report also leads with it)
    failed = failure(run)
    if failed is not None:
        items.append(
            {
                "t_s": failed["t_s"],
                "kind": "run_failed",
                "level": "fatal",
                "source": failed["process"] or "run",
                "text": f"the run failed: {failed['error']}",
                "count": 1,
            }
        )
    # The runner's warnings judge the whole run (no one instant): on the timeline at the end of the log.
    for w in run["warnings"]:
        items.append(
            {
                "t_s": run["end_s"],
                "kind": "run_warning",
                "level": "warning",
                "source": "run",
                "text": f"the run's summary warns: {w}",
                "count": 1,
            }
        )
    # On an emulated onboard computer its times are the verdict; otherwise this host's (as fswemu budget).
    emulated = run["emulated"]
    flag = "target_overrun" if emulated else "overrun"

    def fold(kind: str, source: str, times: list[float], text: str) -> None:
        if not times:
            return
        times.sort()
        start = prev = times[0]
        n = 1
        for t in [*times[1:], math.inf]:
            if t - prev <= 1.0:  # one line per burst (gaps under a second)
                prev, n = t, n + 1
                continue
            items.append(
                {
                    "t_s": start,
                    "kind": kind,
                    "level": "warning",
                    "derived": True,  # from the timing records: the same anomaly may be logged as events too
                    "source": source,
                    "text": f"{text}: {n} between {start:.3f} and {prev:.3f} s"
                    if n > 1
                    else f"{text} at {start:.3f} s",
                    "count": n,
                }
            )
            start = prev = t
            n = 1

    frames = run["records"]["/fsw/frame"]
    # A slip is a frame that started late by a tenth of a minor frame or more: in realtime every frame
    # starts a few µs late (the OS wake-up), which is jitter, not a slip.
    period_us = (frames[1]["t_sched_ns"] - frames[0]["t_sched_ns"]) / 1000 if len(frames) > 1 else 0.0
    slip_us = max(period_us / 10, 1e-9)
    fold("frame_overrun", "executive", [f["t_sched_ns"] * 1e-9 for f in frames if f[flag]], "minor frame overran")
    fold("frame_skipped", "executive", [f["t_sched_ns"] * 1e-9 for f in frames if f["skipped"]], "minor frame skipped")
    fold("barrier_miss", "executive", [f["t_sched_ns"] * 1e-9 for f in frames if f["barrier_miss"]], "input missing")
    fold(
        "frame_late",
        "executive",
        [f["t_sched_ns"] * 1e-9 for f in frames if f["lateness_us"] >= slip_us and not f["skipped"]],
        "minor frame started late (a slip: by a tenth of a minor frame or more)",
    )
    # malformed, lost and duplicated frames are counted, not logged one by one: the counters' first rise
    last: dict[str, int] = {}
    for c in run["records"]["/fsw/counters"]:
        for key in ("malformed_frames", "lost_frames", "duplicate_frames"):
            v = int(c.get(key, 0))
            if key == "malformed_frames":
                # unknown-ID and bad-length frames are in malformed_frames too and have events of their own
                # (unknown_id, bad_length): a frame is one anomaly, so only the other malformations count here
                v -= int(c.get("unknown_id_frames", 0)) + int(c.get("bad_length_frames", 0))
            if v > last.get(key, 0):
                items.append(
                    {
                        "t_s": c["t_ns"] * 1e-9,
                        "kind": key,
                        "level": "warning",
                        "derived": True,
                        "source": "executive",
                        "text": f"{key.replace('_', ' ')}: {v - last.get(key, 0)} more (total {v})",
                        "count": v - last.get(key, 0),
                    }
                )
                last[key] = v
    by_task: dict[str, list[float]] = {}
    stale: dict[str, list[float]] = {}
    for a in run["records"]["/fsw/timing"]:
        if a[flag]:
            by_task.setdefault(a["task"], []).append(a["t_start_ns"] * 1e-9)
        if a["stale_inputs"]:
            stale.setdefault(a["task"], []).append(a["t_start_ns"] * 1e-9)
    for task, ts in by_task.items():
        fold("budget_overrun", task, ts, f"{task} over its budget" + (" (emulated)" if emulated else ""))
    for task, ts in stale.items():
        fold("stale_inputs", task, ts, f"{task} ran with stale inputs")
    for it in items:
        it["t_ns"] = round(it["t_s"] * 1e9)
    items.sort(key=lambda x: (x["t_ns"], x["kind"]))
    return items


def load_limits(path: Path | None, signals: dict[str, Series], run: dict[str, Any]) -> list[dict[str, Any]]:
    if path is None:
        return []
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ReviewError(f"{path}: limits file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ReviewError(f"{path}: not valid TOML: {exc}") from None
    if set(raw) - {"limits"}:
        raise ReviewError(f'{path}: unknown table(s) {sorted(set(raw) - {"limits"})}; expected [limits."NAME"]')
    out = []
    for name, tab in raw.get("limits", {}).items():
        if not isinstance(tab, dict) or not tab or set(tab) - {"max", "min", "max_abs", "after_s", "before_s"}:
            raise ReviewError(f'{path}: [limits."{name}"]: give max, min, max_abs (and after_s, before_s)')
        for k, v in tab.items():
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ReviewError(f'{path}: [limits."{name}"] {k} = {v!r} must be a number')
        if ":" in name:
            topic, field = name.split(":", 1)
            s = _field_series(run, topic, field)
        elif name in signals:
            s = signals[name]
        elif name.split(".")[0] in SIGNALS and name.split(".")[0] not in {k.split(".")[0] for k in signals}:
            # one limits file for every scenario: a model this run does not fly is not checked, and says so
            out.append(_unchecked(name, tab, f"the run has no {name.split('.')[0]} model"))
            continue
        else:
            known = ", ".join(sorted(signals))
            raise ReviewError(f'{path}: [limits."{name}"]: no such signal in this run (signals: {known})')
        # the window a limit holds in: from after_s, up to (not including) before_s
        sel = (s.t >= float(tab.get("after_s", -math.inf))) & (s.t < float(tab.get("before_s", math.inf)))
        t, y = s.t[sel], s.y[sel]
        if not len(y):
            window = f"after_s = {tab.get('after_s', '-')} s, before_s = {tab.get('before_s', '-')} s"
            out.append(_unchecked(name, tab, f"no sample in its window ({window})"))
            continue
        bad = np.zeros(len(y), dtype=bool)
        if "max" in tab:
            bad |= y > tab["max"]
        if "min" in tab:
            bad |= y < tab["min"]
        if "max_abs" in tab:
            bad |= np.abs(y) > tab["max_abs"]
        first = int(np.argmax(bad)) if bad.any() else None
        out.append(
            {
                "signal": name,
                "limit": {k: v for k, v in tab.items()},
                "passed": first is None,
                "violations": int(bad.sum()),
                "samples": len(y),
                "first_violation": None if first is None else {"t_s": float(t[first]), "value": float(y[first])},
                "extreme": float(np.max(np.abs(y))) if len(y) else None,
            }
        )
    return out


def _unchecked(name: str, tab: dict[str, Any], why: str) -> dict[str, Any]:
    return {
        "signal": name,
        "limit": dict(tab),
        "passed": True,
        "checked": False,
        "why_not": why,
        "violations": 0,
        "samples": 0,
        "first_violation": None,
        "extreme": None,
    }


def bus_load(run: dict[str, Any]) -> Series:
    from bus.timing import frame_duration_ns

    frames = run["records"]["/can/frames"]
    if not frames:
        return Series(np.zeros(0), np.zeros(0))
    t = np.array([f["t_ns"] for f in frames], dtype=np.int64)
    dur = np.array(
        [
            frame_duration_ns(f["dlc"], f["extended"], f["fd"], f["fd"], run["bitrate"], run["data_bitrate"])
            for f in frames
        ],
        dtype=float,
    )
    sec = (t // 1_000_000_000).astype(np.int64)
    n = int(sec.max()) + 1
    busy = np.bincount(sec, weights=dur, minlength=n)
    return Series(np.arange(n) + 0.5, 100.0 * busy / 1e9)


# The executive counter that counts each anomaly kind the flight software monitors (flight_sw/executive/counters.py)
COUNTER_OF = {
    "unknown_id": "unknown_id_frames",
    "bad_length": "bad_length_frames",
    "duplicate_frame": "duplicate_frames",
    "lost_frames": "lost_frames",
    "barrier_miss": "barrier_misses",
    "stale_inputs": "stale_inputs",
    "input_invalid": "invalid_inputs",
    "input_out_of_range": "out_of_range_inputs",
    "input_step": "step_rejects",
    "input_frozen": "frozen_inputs",
    "bus_error": "bus_errors",
    "bus_off": "bus_off_events",
    "sync_implausible": "sync_rejected",
    "sync_timeout": "sync_timeouts",
    "plant_stalled": "master_stalls",
    "plant_lost": "master_lost",
    "deadline_missed": "deadline_misses",
    "frame_overrun": "frame_overruns",
    "budget_overrun": "budget_overruns",
}
# ... on an emulated onboard computer, whose times are the verdict (as the timeline's overruns)
TARGET_COUNTER_OF = {"frame_overrun": "target_frame_overruns", "budget_overrun": "target_budget_overruns"}
# Derived kinds that are the same anomaly as a logged kind of another name: counted once, under the logged name
COUNTED_AS = {"duplicate_frames": "duplicate_frame"}


def _final_counters(run: dict[str, Any]) -> dict[str, Any]:
    """The executive counters at the end of the log (the last /fsw/counters record)."""
    recs: list[dict[str, Any]] = run["records"]["/fsw/counters"]
    if not recs:
        return {}
    last: dict[str, Any] = max(recs, key=lambda c: int(c.get("t_ns", 0)))
    return last


def review(run: dict[str, Any], limits_path: Path | None) -> tuple[dict[str, Any], dict[str, Series]]:
    sig = _signals(run)
    events = timeline(run)
    limits = load_limits(limits_path, sig, run)
    # anomalies: warnings and worse, and injected faults; the timeline adds the mode changes around them
    anomalies = [e for e in events if e["level"] not in ("info", "debug") or e["kind"].startswith("injected")]
    for lim in limits:
        if not lim["passed"]:
            fv = lim["first_violation"]
            anomalies.append(
                {
                    "t_s": fv["t_s"],
                    "kind": "limit_violation",
                    "level": "warning",
                    "source": lim["signal"],
                    "text": f"{lim['signal']} = {fv['value']:.6g} outside {lim['limit']} ({lim['violations']} samples)",
                    "count": lim["violations"],
                    "t_ns": round(fv["t_s"] * 1e9),
                }
            )
    anomalies.sort(key=lambda x: x["t_ns"])
    # An anomaly both logged as events and derived from the timing records or counters (a barrier miss, lost
    # frames) is one anomaly: count it by whichever source saw more (events may be rate-limited), not twice.
    logged: dict[str, int] = {}
    derived: dict[str, int] = {}
    for a in anomalies:
        side = derived if a.get("derived") else logged
        kind = COUNTED_AS.get(a["kind"], a["kind"])
        side[kind] = side.get(kind, 0) + a["count"]
    kinds = {k: max(logged.get(k, 0), derived.get(k, 0)) for k in sorted(set(logged) | set(derived))}
    # Events are rate-limited and the timing records may be cut short; the executive's counter is the count.
    counters = _final_counters(run)
    for k in kinds:
        name = COUNTER_OF.get(k)
        if run["emulated"] and k in TARGET_COUNTER_OF:
            name = TARGET_COUNTER_OF[k]
        if name is not None and name in counters:
            # the counter counts what rate-limited events did not say; a last snapshot older than the anomalies
            # (a killed run) may count fewer than the events and records saw: the larger
            kinds[k] = max(kinds[k], int(counters[name]), 1)
    timeline_all = sorted([*events, *[a for a in anomalies if a["kind"] == "limit_violation"]], key=lambda x: x["t_ns"])
    failed = failure(run)
    rep = {
        "file": str(run["path"]),
        # a run that ended early: why, first (its anomaly, run_failed, is also on the timeline at its time)
        "failure": failed,
        "timeline": timeline_all,
        "complete": run["complete"],
        "scenario": run["scenario"],
        "anomalies": anomalies,
        "anomaly_counts": kinds,
        "first_anomaly": anomalies[0] if anomalies else None,
        "limits": limits,
        # a failed run does not pass a review, whatever its limits say (they held only as far as it flew)
        "passed": failed is None and all(lim["passed"] for lim in limits),
        "signals": sorted(sig),
    }
    return rep, sig


def _png(fig: Any) -> str:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png", dpi=95)
    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode()


def _plots(run: dict[str, Any], rep: dict[str, Any], sig: dict[str, Series]) -> list[tuple[str, str]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out: list[tuple[str, str]] = []
    marks = [a["t_s"] for a in rep["anomalies"]][:200]
    first = rep["first_anomaly"]["t_s"] if rep["first_anomaly"] else None

    def panel(title: str, names: list[tuple[str, Series]], window: tuple[float, float] | None = None) -> None:
        names = [(n, s) for n, s in names if s.t.size]
        if not names:
            return
        fig, axes = plt.subplots(len(names), 1, figsize=(10, 1.9 * len(names)), sharex=True, squeeze=False)
        for ax, (n, s) in zip(axes[:, 0], names, strict=True):
            ax.plot(s.t, s.y, lw=0.8)
            ax.set_ylabel(n, fontsize=7)
            ax.grid(alpha=0.3)
            for m in marks:
                if window is None or window[0] <= m <= window[1]:
                    ax.axvline(m, color="r", lw=0.5, alpha=0.4)
            if window is not None:
                ax.set_xlim(*window)
        axes[-1, 0].set_xlabel("t (s)")
        fig.suptitle(title, fontsize=10)
        out.append((title, _png(fig)))

    models = {k.split(".")[0] for k in sig}
    if first is not None:
        w = (first - 2.0, first + 2.0)
        # every model's signals, one figure per model (all.toml flies three: one stack would be unreadable)
        ctx: dict[str, list[tuple[str, Series]]] = {}
        for k, s in sig.items():
            sel = (s.t >= w[0]) & (s.t <= w[1])
            if sel.any():
                ctx.setdefault(k.split(".")[0], []).append((k, Series(s.t[sel], s.y[sel])))
        for model, names in ctx.items():
            panel(f"first anomaly in context: {rep['first_anomaly']['kind']} at {first:.3f} s: {model}", names, w)
    if "launch_vehicle" in models:
        names = [
            (k, sig[f"launch_vehicle.{k}"])
            for k in ("altitude_km", "speed_mps", "flight_path_angle_deg", "theta_deg", "theta_r_deg")
        ]
        for topic, field, label in BUS_SIGNALS["launch_vehicle"]:
            try:
                names.append((label, _field_series(run, topic, field)))
            except ReviewError:
                continue
        panel("launch vehicle", names)
    if "aircraft" in models:
        panel("lateral", [(k, sig[f"aircraft.{k}"]) for k in ("beta", "p", "r", "phi", "a_roll_cmd", "a_yaw_cmd")])
    if "robot" in models:
        panel("robot", [(k, sig[f"robot.{k}"]) for k in ("tip_deflection_mm", "tip_x_m", "tip_y_m")])
        try:
            from tools.robot_report import robot_path

            path = robot_path(run["resolved"])
            corners = [*path.corners, path.corners[0]]
            fig, ax = plt.subplots(figsize=(6, 4.5))
            ax.plot(*zip(*corners, strict=True), "k-", lw=2, alpha=0.3, label="command")
            ax.plot(sig["robot.tip_x_m"].y, sig["robot.tip_y_m"].y, lw=0.7, label="tip")
            ax.set_aspect("equal")
            ax.legend(fontsize=8)
            ax.set_title("robot: tip path against the command", fontsize=10)
            out.append(("robot tip path", _png(fig)))
        except (ValueError, KeyError):
            pass
    load = bus_load(run)
    if load.t.size:
        panel("bus load (% of the bit rate, 1 s bins)", [("load %", load)])
    return out


def _verdict_word(lim: dict[str, Any]) -> str:
    if lim.get("checked") is False:
        return html.escape(f"not checked: {lim['why_not']}")
    return "ok" if lim["passed"] else "VIOLATED"


def _html(rep: dict[str, Any], plots: list[tuple[str, str]]) -> str:
    rows = "".join(
        f"<tr class='{html.escape(a['level'])}'><td>{a['t_s']:.6f}</td><td>{html.escape(a['level'])}</td>"
        f"<td>{html.escape(a['source'])}</td><td>{html.escape(a['kind'])}</td><td>{html.escape(a['text'])}</td></tr>"
        for a in rep["timeline"][:2000]
    )
    lim = "".join(
        f"<tr><td>{html.escape(x['signal'])}</td><td>{html.escape(json.dumps(x['limit']))}</td>"
        f"<td>{_verdict_word(x)}</td><td>{html.escape(json.dumps(x['first_violation']))}</td></tr>"
        for x in rep["limits"]
    )
    first = rep["first_anomaly"]
    failed = rep["failure"]
    fail_html = ""
    if failed:
        who = f" ({html.escape(failed['process'])})" if failed["process"] else ""
        fail_html = (
            f"<p style='background:#fdd;padding:4px'><b>RUN FAILED</b> at {failed['t_s']:.6f} s{who}: "
            f"{html.escape(failed['error'])}</p>"
        )
    head = fail_html + (
        f"<p><b>First anomaly</b>: {first['t_s']:.6f} s, {html.escape(first['kind'])} ({html.escape(first['source'])})"
        f": {html.escape(first['text'])}</p>"
        if first
        else "<p>No anomalies.</p>"
    )
    imgs = "".join(
        f"<h3>{html.escape(t)}</h3><img src='data:image/png;base64,{p}' style='max-width:100%'>" for t, p in plots
    )
    style = (
        "body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}td,th{border:1px solid #ccc;"
        "padding:2px 6px;font-size:12px;text-align:left}tr.warning{background:#fff6d5}tr.error,tr.fatal"
        "{background:#fdd}"
    )
    return (
        f"<!doctype html><html><head><meta charset='utf-8'><title>fswemu review</title><style>{style}</style></head>"
        f"<body><h1>fswemu review: {html.escape(str(rep['scenario']))}</h1><p>{html.escape(rep['file'])}"
        f"{'' if rep['complete'] else ' (UNFINISHED log)'}</p>{head}<h2>Limits</h2>"
        + (
            f"<table><tr><th>signal</th><th>limit</th><th>verdict</th><th>first violation</th></tr>{lim}</table>"
            if rep["limits"]
            else "<p>no limits file given</p>"
        )
        + f"<h2>Timeline</h2><table><tr><th>t (s)</th><th>level</th><th>source</th><th>kind</th><th>what</th></tr>"
        f"{rows}</table><h2>Plots</h2>{imgs}</body></html>"
    )


def _text(rep: dict[str, Any]) -> str:
    lines = [f"{rep['file']}: {rep['scenario']}{'' if rep['complete'] else ' (UNFINISHED log)'}"]
    failed = rep["failure"]
    if failed:
        who = f" ({failed['process']})" if failed["process"] else ""
        lines.append(f"  RUN FAILED at {failed['t_s']:.6f} s{who}: {failed['error']}")
    if not rep["anomalies"]:
        lines.append("  no anomalies")
    else:
        counts = ", ".join(f"{k} {n}" for k, n in sorted(rep["anomaly_counts"].items(), key=lambda kv: -kv[1]))
        lines.append(f"  anomalies: {counts}")
        f = rep["first_anomaly"]
        lines.append(f"  first: {f['t_s']:.6f} s {f['kind']} ({f['source']}): {f['text']}")
        for a in rep["anomalies"][:12]:
            lines.append(f"    {a['t_s']:12.6f}  {a['level']:<7} {a['kind']:<22} {a['text']}")
        if len(rep["anomalies"]) > 12:
            lines.append(f"    ... {len(rep['anomalies']) - 12} more (--json, --html)")
    for lim in rep["limits"]:
        fv = lim["first_violation"]
        if lim.get("checked") is False:
            verdict = f"not checked: {lim['why_not']}"
        else:
            verdict = "ok" if lim["passed"] else f"VIOLATED first at {fv['t_s']:.3f} s ({fv['value']:.6g})"
        lines.append(f"  limit {lim['signal']} {lim['limit']}: {verdict}")
    return "\n".join(lines)


def main_review(mcap: str, html_out: str | None, limits: str | None, as_json: bool) -> int:
    try:
        if html_out:
            refuse_overwrite(Path(html_out), [Path(mcap), *([Path(limits)] if limits else [])], ReviewError)
        run = load(Path(mcap))
        try:
            rep, sig = review(run, Path(limits) if limits else None)
        except ReviewError:
            raise
        except _CONTENT_ERRORS as exc:  # records that are not what fswemu writes, found as they are analysed
            raise ReviewError(log_error_text(mcap, exc)) from None
    except ReviewError as exc:
        print(f"fswemu review: {exc}", file=sys.stderr)
        return 2
    if html_out:
        try:
            Path(html_out).write_text(_html(rep, _plots(run, rep, sig)))
        except OSError as exc:
            print(f"fswemu review: {html_out}: {exc.strerror or exc}", file=sys.stderr)
            return 2
    print(json.dumps(rep, indent=2) if as_json else _text(rep))
    return 0 if rep["passed"] else 1
