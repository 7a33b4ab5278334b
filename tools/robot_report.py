"""Robot SIL figures: tracking error and residual vibration of a run, and the laws x shapers table.

Definitions (docs/robot.md):
- tracking error: |tip_xy - p(t)|, p the commanded endpoint path *before* shaping (what the user asked for),
  RMS and max over the run from the first segment's start;
- residual vibration of a segment: the peak of |tip_xy - tip_xy_rigid| (the links' deflection at the tip) in
  the dwell after it, from ``settle_s`` after the commanded (unshaped) motion ends to the end of the dwell. The
  window is the same for every shaper, and starts after the longest shaped command has ended (ZVD and EI on two
  modes last 1.24 s, 1.56 s designed for frequencies 20 % low), so a shaped move is measured at rest too.
The run's figure is the mean of its segments' peaks; ``fswemu robot-table`` relates it to the unshaped run.

``fswemu robot-table SCENARIO --out DIR`` flies both laws with every shaper, and ZVD and EI with the modes
20 % off either way, in-process (the same frames as ``fswemu run``, tools/inproc.py), and writes
DIR/summary.json (``robot_table``), DIR/robot_table.txt and DIR/tip_path.png.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bus.schema import validate_section
from flight_sw.apps.robot.path import PeriodicPath
from flight_sw.apps.robot.shaping import Shaper
from flight_sw.apps.robot.task import SECTION as TASK_SECTION
from flight_sw.apps.robot.task import pairs, path_from_config, shaper_for, task_keys

DEFAULT_SETTLE_S = 1.8
CASES: tuple[tuple[str, str, float], ...] = tuple(
    [(law, shaper, 0.0) for law in ("pd", "fblin") for shaper in ("none", "zv", "zvd", "ei")]
    + [(law, shaper, err) for law in ("pd", "fblin") for shaper in ("zvd", "ei") for err in (-0.2, 0.2)]
)


@dataclass
class Trace:
    t_s: np.ndarray  # (n,)
    tip: np.ndarray  # (n, 2)
    rigid: np.ndarray  # (n, 2)


def robot_config(resolved: dict[str, Any]) -> dict[str, Any]:
    """The flight software's part of [robot], validated, with defaults."""
    return validate_section(task_keys(resolved.get("robot", {})), TASK_SECTION, "[robot]")


def robot_path(resolved: dict[str, Any]) -> PeriodicPath:
    return path_from_config(robot_config(resolved))


def robot_shaper(resolved: dict[str, Any]) -> Shaper:
    c = robot_config(resolved)
    return shaper_for(c["shaper"], pairs(c["modes"], "modes"), c["mode_error"], c["ei_v_tol"])


def shaped_command(path: PeriodicPath, shaper: Shaper, t: np.ndarray) -> np.ndarray:
    """The shaped endpoint command sum A_i p(t - t_i), exact (the task's filter interpolates between samples)."""
    out = np.zeros((len(t), 2))
    for a, ti in zip(shaper.amplitudes, shaper.times, strict=True):
        out += a * np.array([path.sample(float(x - ti))[0] for x in t])
    return out


def metrics(
    trace: Trace, path: PeriodicPath, settle_s: float = DEFAULT_SETTLE_S, shaper: Shaper | None = None
) -> dict[str, Any]:
    t = trace.t_s
    cmd = np.array([path.sample(float(ti))[0] for ti in t])
    err = np.hypot(*(trace.tip - cmd).T)
    err_shaped = np.hypot(*(trace.tip - shaped_command(path, shaper, t)).T) if shaper is not None else err
    moving = t >= path.start_s
    defl = np.hypot(*(trace.tip - trace.rigid).T)
    n_cycles = max(1, math.ceil((float(t[-1]) - path.start_s) / path.period_s) + 1)
    per_segment = []
    for w in path.segments(n_cycles):
        a, b = w.t_motion_end + settle_s, w.t_dwell_end
        if b > float(t[-1]) + 1e-9 or b <= a:
            continue
        sel = (t >= a) & (t <= b)
        if sel.any():
            per_segment.append(float(defl[sel].max()))
    return {
        "tracking_rms_m": float(np.sqrt(np.mean(err[moving] ** 2))) if moving.any() else None,
        "tracking_max_m": float(err[moving].max()) if moving.any() else None,
        "tracking_shaped_rms_m": float(np.sqrt(np.mean(err_shaped[moving] ** 2))) if moving.any() else None,
        "peak_deflection_m": float(defl.max()),
        "residual_vibration_m": float(np.mean(per_segment)) if per_segment else None,
        "residual_per_segment_m": per_segment,
        "segments_measured": len(per_segment),
        "settle_s": settle_s,
    }


def trace_from_log(mcap: Path) -> Trace:
    from tools.runlog.reader import iter_messages

    ts, tip, rigid = [], [], []
    for _topic, _t, data in iter_messages(mcap, ["/plant/robot/truth"]):
        m = json.loads(data)
        ts.append(m["t_ns"] * 1e-9)
        tip.append(m["tip_xy"])
        rigid.append(m["tip_xy_rigid"])
    if not ts:
        raise ValueError(f"{mcap}: no /plant/robot/truth messages")
    return Trace(np.array(ts), np.array(tip), np.array(rigid))


def run_report(mcap: Path, resolved: dict[str, Any], settle_s: float = DEFAULT_SETTLE_S) -> dict[str, Any]:
    """The robot section of a run's summary.json."""
    cfg = resolved.get("robot", {})
    out = {
        "law": cfg.get("law", TASK_SECTION["law"].default),
        "shaper": cfg.get("shaper", TASK_SECTION["shaper"].default),
        "mode_error": cfg.get("mode_error", 0.0),
    }
    return {**out, **metrics(trace_from_log(mcap), robot_path(resolved), settle_s, robot_shaper(resolved))}


# ---------------------------------------------------------------------------------------------------------
# The table: both laws, every shaper, the robustness cases


def _run_case(args: tuple[str, str, float, str, tuple[str, ...], float]) -> dict[str, Any]:
    law, shaper, err, scenario, sets, settle_s = args
    from tools.inproc import run_inprocess
    from tools.scenario import load_scenario, scenario_catalogue

    sc = load_scenario(scenario, [*sets, f"robot.law={law!r}", f"robot.shaper={shaper!r}", f"robot.mode_error={err!r}"])
    cat = scenario_catalogue(sc.resolved)
    rows: list[tuple[float, tuple[float, float], tuple[float, float]]] = []

    def on_tick(k: int, plant: Any) -> None:
        mi = next(i for i, m in enumerate(plant.models) if m.name == "robot")
        m, x = plant.models[mi], plant.states[mi]
        rows.append(((k + 1) * plant.tick_ns * 1e-9, m.robot.tip(x), m.robot.rigid_tip(x)))

    t0 = time.perf_counter()
    res = run_inprocess(sc.resolved, cat, on_tick=on_tick)
    wall = time.perf_counter() - t0
    trace = Trace(np.array([r[0] for r in rows]), np.array([r[1] for r in rows]), np.array([r[2] for r in rows]))
    m = metrics(trace, robot_path(sc.resolved), settle_s, robot_shaper(sc.resolved))
    step = max(1, len(rows) // 4000)
    return {
        "law": law,
        "shaper": shaper,
        "mode_error": err,
        **m,
        "feedforward_saturations": res.task_summaries.get("robot_joint", {}).get("feedforward_saturations"),
        "sim_s": res.t_end_ns * 1e-9,
        "wall_s": round(wall, 2),
        "_tip": trace.tip[::step].tolist(),
    }


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{v * 100:.1f} %"


def _mm(v: float | None, scale: float = 1e3, fmt: str = ".2f") -> str:
    return "-" if v is None else f"{v * scale:{fmt}}"


def table_text(rows: Sequence[dict[str, Any]]) -> str:
    lines = [
        "| law | shaper | frequency error | tracking RMS (mm) | tracking max (mm) | of shaped command RMS (mm) "
        "| residual vibration (um) | of unshaped | peak deflection (mm) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['law']} | {r['shaper']} | {r['mode_error'] * 100:+.0f} % | {_mm(r['tracking_rms_m'])} "
            f"| {_mm(r['tracking_max_m'])} | {_mm(r['tracking_shaped_rms_m'])} "
            f"| {_mm(r['residual_vibration_m'], 1e6, '.1f')} "
            f"| {_pct(r.get('residual_ratio'))} | {r['peak_deflection_m'] * 1e3:.2f} |"
        )
    return "\n".join(lines)


def _plot(path: PeriodicPath, rows: Sequence[dict[str, Any]], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    corners = [*path.corners, path.corners[0]]
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.2), sharex=True, sharey=True)
    for ax, law in zip(axes, ("pd", "fblin"), strict=True):
        ax.plot(*zip(*corners, strict=True), "k-", lw=2.5, alpha=0.25, label="commanded path")
        for r in rows:
            if r["law"] != law or r["mode_error"] != 0.0 or r["shaper"] not in ("none", "zvd"):
                continue
            tip = np.array(r["_tip"])
            ax.plot(tip[:, 0], tip[:, 1], lw=0.8, label=f"tip, shaper {r['shaper']}")
        ax.set_title(f"{law}: tip path against the command")
        ax.set_xlabel("x (m)")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[0].set_ylabel("y (m)")
    fig.tight_layout()
    fig.savefig(out, dpi=130)
    plt.close(fig)


PARTIAL_JSONL = "robot_table.partial.jsonl"  # the rows flown so far, one JSON object a line, in finishing order


def _foreign_summary(path: Path) -> str | None:
    """What another command's summary.json in --out is (an mc campaign's, a budget's...); None: none, or a table's."""
    if not path.exists():
        return None
    try:
        d = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        return "a summary.json that is not a robot table's"
    if isinstance(d, dict) and "robot_table" in d:
        return None  # an earlier table: this one replaces it
    return "another command's output"


# The keys each row of the table sets itself (_run_case): a --set of one would be overridden, not applied.
TABLE_KEYS = ("robot.law", "robot.shaper", "robot.mode_error")


def _longest_shaped_command(resolved: dict[str, Any]) -> tuple[float, str]:
    """How long after the path the longest shaped command of the table's rows ends, and which row it is."""
    c = robot_config(resolved)
    modes = pairs(c["modes"], "modes")
    return max(
        (shaper_for(shaper, modes, err, c["ei_v_tol"]).duration, f"{shaper} {err * 100:+.0f} %")
        for _law, shaper, err in CASES
    )


def _preflight(resolved: dict[str, Any]) -> None:
    from flight_sw.config import build_flight_software
    from sim_plant.process import Plant
    from tools.scenario import scenario_catalogue

    cat = scenario_catalogue(resolved)
    build_flight_software(resolved, cat)
    Plant(resolved, cat)


def main_robot_table(
    scenario: str, out_dir: str, sets: Sequence[str], workers: int, settle_s: float, as_json: bool
) -> int:
    from tools.scenario import load_scenario

    def refuse(text: str) -> int:
        print(f"fswemu robot-table: {text}", file=sys.stderr)
        return 2

    fixed = sorted({k for k in (a.partition("=")[0].strip() for a in sets) if k in TABLE_KEYS})
    if fixed:
        return refuse(
            f"--set {', '.join(fixed)}: the table flies every law, shaper and mode error itself, row by row "
            "(drop the --set; fswemu run flies one combination)"
        )
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        return refuse(f"--out {out_dir}: is a file, not a directory")
    if (out / "run.mcap").exists():
        return refuse(
            f"--out {out_dir}: holds a fswemu run (run.mcap): its summary.json would be overwritten; "
            "choose another directory"
        )
    other = _foreign_summary(out / "summary.json")
    if other:
        return refuse(
            f"--out {out_dir}: holds {other} (summary.json): it would be overwritten; choose another directory"
        )
    sc = load_scenario(scenario, list(sets))  # fail early, naming the file, on a bad scenario
    if "robot" not in sc.resolved.get("plant", {}).get("models", []):
        return refuse(f"{scenario}: the scenario has no robot plant model")
    dwell = robot_config(sc.resolved)["dwell_s"]
    if not math.isfinite(settle_s) or not 0.0 <= settle_s < dwell:
        return refuse(
            f"--settle {settle_s:g}: the residual window starts S after each motion and ends with the dwell: "
            f"0 <= S < dwell_s ({dwell:g} s)"
        )
    path = robot_path(sc.resolved)
    longest = _longest_shaped_command(sc.resolved)
    if settle_s < longest[0]:
        # Not refused (a short window is a legitimate look), but the shaped rows are then measured while their
        # command still moves, against an unshaped row at rest: their ratio would flatter no one and mean little.
        print(
            f"fswemu robot-table: note: --settle {settle_s:g} s is shorter than the longest shaped command "
            f"({longest[0]:.2f} s, {longest[1]}): those rows' residual vibration includes the end of their motion",
            file=sys.stderr,
        )
    _preflight(sc.resolved)  # the flight software and the plant as each row builds them: errors now, not per row
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(law, shaper, err, scenario, tuple(sets), settle_s) for law, shaper, err in CASES]
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    workers = max(1, min(workers, len(jobs)))
    print(
        f"robot table: {len(jobs)} runs of {sc.resolved['run']['duration_s']:g} s on {workers} worker(s)",
        file=sys.stderr,
    )
    it: Iterator[dict[str, Any]]
    pool: ProcessPoolExecutor | None = None
    partial = out / PARTIAL_JSONL
    try:
        if workers == 1:
            it = map(_run_case, jobs)
        else:
            pool = ProcessPoolExecutor(workers)
            it = pool.map(_run_case, jobs)
        # Each row on disk as it comes in: a table stopped after 15 of 16 runs (Ctrl-C, a row that raised)
        # keeps the 15 minutes of flying it did.
        with partial.open("w") as fh:
            for i, r in enumerate(it, 1):
                rows.append(r)
                fh.write(json.dumps({k: v for k, v in r.items() if not k.startswith("_")}) + "\n")
                fh.flush()
                print(
                    f"  [{i}/{len(jobs)}] {r['law']:5s} {r['shaper']:4s} {r['mode_error']:+.1f}: residual "
                    f"{_mm(r['residual_vibration_m'], 1e6, '.1f')} um, tracking RMS {_mm(r['tracking_rms_m'])} mm "
                    f"({r['wall_s']} s)",
                    file=sys.stderr,
                )
    except BaseException:
        print(
            f"fswemu robot-table: stopped after {len(rows)} of {len(jobs)} runs; their rows are in {partial}",
            file=sys.stderr,
        )
        raise
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    base = {r["law"]: r["residual_vibration_m"] for r in rows if r["shaper"] == "none"}
    for r in rows:
        b, v = base.get(r["law"]), r["residual_vibration_m"]
        r["residual_ratio"] = v / b if v is not None and b else None
    if any(r["residual_vibration_m"] is None for r in rows):
        print(
            f"robot table: no segment's dwell window ({settle_s:g} s after its motion to the end of the dwell) "
            "ended within the run: residual vibration not measured; run longer (a lap is "
            f"{path.start_s + path.period_s:.1f} s)",
            file=sys.stderr,
        )
    _plot(path, rows, out / "tip_path.png")
    clean = [{k: v for k, v in r.items() if not k.startswith("_")} for r in rows]
    text = table_text(clean)
    summary = {
        "scenario": str(Path(scenario).resolve()),
        "sets": list(sets),
        "settle_s": settle_s,
        "path_period_s": path.period_s,
        "segment_durations_s": list(path.durations),
        "wall_s": round(time.perf_counter() - t0, 1),
        "robot_table": clean,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "robot_table.txt").write_text(text + "\n")
    partial.unlink()  # its rows are in summary.json now
    if as_json:
        print(json.dumps(summary, indent=2))
    else:
        print(text)
        print(f"\nwrote {out / 'summary.json'}, {out / 'robot_table.txt'}, {out / 'tip_path.png'}")
    return 0


def print_table_summary(path: Path, as_json: bool = False) -> bool:
    """``fswemu info DIR/summary.json`` of a robot table: print it; False when the file is not one."""
    try:
        d = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return False
    if not isinstance(d, dict) or "robot_table" not in d:
        return False
    if as_json:
        print(json.dumps(d["robot_table"], indent=2))
        return True
    print(
        f"robot table of {d.get('scenario')} (settle {d.get('settle_s')} s, path period {d.get('path_period_s'):.2f} s)"
    )
    print(table_text(d["robot_table"]))
    return True


def cpu_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)))
