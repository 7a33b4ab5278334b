"""``fswemu diff RUN_A.mcap RUN_B.mcap [--html REPORT.html]``: two runs side by side.

- configuration: every key of the two resolved scenarios (attachment scenario.resolved.json) that differs;
- parameters: every key of the tasks' recorded configuration (metadata fsw.task_config: the gains file and
  its G, the shaper's impulses, the guidance mission, ...) that differs;
- timing: per task, activations and execution time (mean / p99 / max, thread CPU) of each run, with the ratio;
  counters that differ;
- key signals: each plant model's truth (the signals of ``fswemu review``: aircraft beta, p, r, phi and the
  commands; launch vehicle altitude, speed, flight-path angle, theta, theta_r, attitude error; robot tip
  deflection and position) overlaid, with the largest difference; in the HTML as plots, embedded.
"""

from __future__ import annotations

import base64
import html
import io
import json
import sys
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from tools.review import SIGNALS
from tools.runlog.reader import (
    iter_topic_data,
    log_error_text,
    read_attachments,
    read_metadata,
    read_run_summary,
    refuse_overwrite,
    require_run_log,
)


class DiffError(ValueError):
    pass


def _flat(obj: Any, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    if isinstance(obj, dict):
        for k, v in obj.items():
            out.update(_flat(v, f"{prefix}{k}."))
    else:
        out[prefix[:-1]] = obj
    return out


def _meta_json(meta: dict[str, dict[str, str]], name: str, key: str) -> Any:
    raw = meta.get(name, {}).get(key)
    if raw is None:
        return None
    try:
        return json.loads(raw)
    except json.JSONDecodeError:
        return raw


def load(path: Path) -> dict[str, Any]:
    try:
        return _load(path)
    except DiffError:
        raise
    # a missing file, not MCAP, damaged (CorruptLogError), not a run log, or records not what fswemu writes
    except (FileNotFoundError, msgspec.DecodeError, KeyError, TypeError, IndexError, ValueError) as exc:
        raise DiffError(log_error_text(path, exc)) from None


def _load(path: Path) -> dict[str, Any]:
    summ = read_run_summary(path)
    require_run_log(path, summ)
    atts = read_attachments(path)
    meta = read_metadata(path)
    resolved = json.loads(atts["scenario.resolved.json"]) if "scenario.resolved.json" in atts else {}
    for k in ("scenario",):  # where the file was is not a difference
        resolved.get(k, {}).pop("dir", None)
        resolved.get(k, {}).pop("file", None)
    truth: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {}
    topics = [t for t in summ.topics if t.startswith("/plant/") and t.endswith("/truth")]
    raw: dict[str, list[bytes]] = {t: [] for t in topics}
    for t, _lt, data in iter_topic_data(path, topics):
        raw[t].append(data)
    for t, msgs in raw.items():
        model = t.split("/")[2]
        recs = msgspec.json.decode(b"[" + b",".join(msgs) + b"]") if msgs else []
        recs.sort(key=lambda m: m["t_ns"])
        ts = np.array([m["t_ns"] * 1e-9 for m in recs])
        truth[model] = {}
        for label, fn in SIGNALS.get(model, {}).items():
            try:
                truth[model][label] = (ts, np.array([fn(m) for m in recs], dtype=float))
            except (KeyError, TypeError, IndexError):
                continue
    summary = {k: _meta_json(meta, "summary", k) for k in ("tasks", "counters", "bus", "sim_time_s")}
    if summary["tasks"] is None:
        # no runner summary (a replay's log, a crashed run's): the same figures, counted from the log itself
        from tools.info import stats_from_log

        st, _ = stats_from_log(path)
        s = st.summary()
        for name, task_stats in st.tasks.items():
            s["tasks"][name]["overruns"] = task_stats.overruns
        summary = {"tasks": s["tasks"], "counters": dict(st.counters), "bus": s["bus"], "sim_time_s": s["sim_time_s"]}
    spans = [(float(ts[0]), float(ts[-1])) for sig in truth.values() for ts, _y in sig.values() if ts.size]
    return {
        "path": path,
        # the simulation time the run's truth covers (a crashed run's ends early), else its messages'
        "span_s": [min(a for a, _ in spans), max(b for _, b in spans)]
        if spans
        else [(summ.start_time or 0) * 1e-9, (summ.end_time or 0) * 1e-9],
        "resolved": resolved,
        "task_config": _meta_json(meta, "fsw", "task_config") or {},
        "summary": summary,
        "truth": truth,
        "complete": summ.complete,
    }


def _differences(a: dict[str, Any], b: dict[str, Any]) -> list[dict[str, Any]]:
    fa, fb = _flat(a), _flat(b)
    out = []
    for k in sorted(set(fa) | set(fb)):
        va, vb = fa.get(k, "(absent)"), fb.get(k, "(absent)")
        if va != vb:
            out.append({"key": k, "a": va, "b": vb})
    return out


def compare(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    timing = {}
    ta, tb = a["summary"]["tasks"] or {}, b["summary"]["tasks"] or {}
    for name in sorted(set(ta) | set(tb)):
        row: dict[str, Any] = {}
        for side, t in (("a", ta.get(name)), ("b", tb.get(name))):
            row[side] = (
                None
                if t is None
                else {
                    "activations": t["activations"],
                    "overruns": t["overruns"],
                    **{k: t["cpu_us"][k] for k in ("mean", "p99", "max")},
                }
            )
        if row["a"] and row["b"] and row["a"]["mean"]:
            row["mean_ratio_b_to_a"] = round(row["b"]["mean"] / row["a"]["mean"], 3)
        timing[name] = row
    ca, cb = a["summary"]["counters"] or {}, b["summary"]["counters"] or {}
    counters = {
        k: {"a": ca.get(k), "b": cb.get(k)}
        for k in sorted(set(ca) | set(cb))
        if ca.get(k) != cb.get(k) and k not in ("peak_frame_exec_ns",)
    }
    # The signals are compared where both runs have samples: say what that leaves out.
    (a0, a1), (b0, b1) = a["span_s"], b["span_s"]
    lo, hi = max(a0, b0), min(a1, b1)
    overlap = {
        "a_s": [round(a0, 6), round(a1, 6)],
        "b_s": [round(b0, 6), round(b1, 6)],
        "compared_s": [round(lo, 6), round(hi, 6)] if hi >= lo else None,
        # partial: one run covers simulation time the other does not (a crashed or shorter run)
        "partial": not (abs(a0 - b0) < 1e-6 and abs(a1 - b1) < 1e-6),
    }
    signals = {}
    for model in sorted(set(a["truth"]) & set(b["truth"])):
        for label in a["truth"][model]:
            if label not in b["truth"][model]:
                continue
            (t1, y1), (t2, y2) = a["truth"][model][label], b["truth"][model][label]
            if len(t1) < 2 or len(t2) < 2:
                continue
            lo, hi = max(t1[0], t2[0]), min(t1[-1], t2[-1])
            grid = t1[(t1 >= lo) & (t1 <= hi)]
            d = np.abs(np.interp(grid, t2, y2) - np.interp(grid, t1, y1)) if grid.size else np.zeros(0)
            i = int(np.argmax(d)) if d.size else 0
            signals[f"{model}.{label}"] = {
                "max_abs_difference": float(d.max()) if d.size else None,
                "at_t_s": float(grid[i]) if d.size else None,
                "identical": bool(d.size and float(d.max()) == 0.0),
            }
    return {
        "a": str(a["path"]),
        "b": str(b["path"]),
        "configuration": _differences(a["resolved"], b["resolved"]),
        "parameters": _differences(a["task_config"], b["task_config"]),
        "timing": timing,
        "counters": counters,
        "bus_load_pct": {
            "a": (a["summary"]["bus"] or {}).get("load_pct"),
            "b": (b["summary"]["bus"] or {}).get("load_pct"),
        },
        "span": overlap,
        "signals": signals,
    }


def _short(v: Any, n: int = 60) -> str:
    s = json.dumps(v) if not isinstance(v, str) else v
    return s if len(s) <= n else s[: n - 3] + "..."


def _overlap_text(sp: dict[str, Any]) -> str:
    if sp["compared_s"] is None:
        return "the runs share no simulation time: no signal is compared"
    return (
        f"signals are compared from {sp['compared_s'][0]:.3f} to {sp['compared_s'][1]:.3f} s only; "
        "'identical' says nothing about the rest of the longer run"
    )


def _text(rep: dict[str, Any]) -> str:
    lines = [f"A: {rep['a']}", f"B: {rep['b']}"]
    lines.append(f"configuration: {len(rep['configuration'])} difference(s)")
    for d in rep["configuration"]:
        lines.append(f"  {d['key']}: {_short(d['a'])} -> {_short(d['b'])}")
    lines.append(f"parameters (tasks' recorded configuration): {len(rep['parameters'])} difference(s)")
    for d in rep["parameters"][:40]:
        lines.append(f"  {d['key']}: {_short(d['a'])} -> {_short(d['b'])}")
    lines.append("timing (thread CPU µs, mean / p99 / max):")
    for name, r in rep["timing"].items():

        def f(x: dict[str, Any] | None) -> str:
            return "-" if x is None else f"{x['mean']} / {x['p99']} / {x['max']} ({x['activations']} act.)"

        lines.append(f"  {name:<14} A {f(r['a'])}   B {f(r['b'])}")
    if rep["counters"]:
        lines.append(
            "counters that differ: " + ", ".join(f"{k} {v['a']} -> {v['b']}" for k, v in rep["counters"].items())
        )
    lines.append(f"bus load %: A {rep['bus_load_pct']['a']}  B {rep['bus_load_pct']['b']}")
    sp = rep["span"]
    lines.append(
        f"time span (s): A {sp['a_s'][0]:.3f} to {sp['a_s'][1]:.3f}, B {sp['b_s'][0]:.3f} to {sp['b_s'][1]:.3f}"
    )
    if sp["partial"]:
        lines.append(f"  PARTIAL OVERLAP: {_overlap_text(sp)}")
    lines.append("key signals (largest |B - A|" + (", over the overlap only):" if sp["partial"] else "):"))
    for k, s in rep["signals"].items():
        tag = "identical" if s["identical"] else f"{s['max_abs_difference']:.6g} at t = {s['at_t_s']:.3f} s"
        lines.append(f"  {k:<32} {tag}")
    return "\n".join(lines)


def _html(rep: dict[str, Any], a: dict[str, Any], b: dict[str, Any]) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figs = []
    for model in sorted(set(a["truth"]) & set(b["truth"])):
        labels = [lb for lb in a["truth"][model] if lb in b["truth"][model]]
        if not labels:
            continue
        fig, axes = plt.subplots(len(labels), 1, figsize=(10, 2.3 * len(labels)), sharex=True, squeeze=False)
        for ax, lb in zip(axes[:, 0], labels, strict=True):
            for side, run, style in (("A", a, "-"), ("B", b, "--")):
                t, y = run["truth"][model][lb]
                ax.plot(t, y, style, lw=0.9, label=side)
            ax.set_ylabel(lb, fontsize=8)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, loc="upper right")
        axes[-1, 0].set_xlabel("t (s)")
        fig.suptitle(model)
        fig.tight_layout()
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=100)
        plt.close(fig)
        figs.append(base64.b64encode(buf.getvalue()).decode())

    def table(rows: list[dict[str, Any]]) -> str:
        body = "".join(
            f"<tr><td>{html.escape(r['key'])}</td><td>{html.escape(_short(r['a'], 200))}</td>"
            f"<td>{html.escape(_short(r['b'], 200))}</td></tr>"
            for r in rows
        )
        return f"<table><tr><th>key</th><th>A</th><th>B</th></tr>{body}</table>" if rows else "<p>none</p>"

    timing_rows = "".join(
        f"<tr><td>{html.escape(n)}</td><td>{html.escape(json.dumps(r['a']))}</td>"
        f"<td>{html.escape(json.dumps(r['b']))}</td></tr>"
        for n, r in rep["timing"].items()
    )
    imgs = "".join(f'<img src="data:image/png;base64,{p}" style="max-width:100%">' for p in figs)
    style = (
        "body{font-family:sans-serif;margin:2em}table{border-collapse:collapse}td,th{border:1px solid #ccc;"
        "padding:2px 6px;font-size:12px;text-align:left}"
    )
    return (
        f"<!doctype html><html><head><meta charset='utf-8'><title>fswemu diff</title><style>{style}</style>"
        f"</head><body><h1>fswemu diff</h1><p>A: {html.escape(rep['a'])}<br>B: {html.escape(rep['b'])}</p>"
        f"<h2>Configuration</h2>{table(rep['configuration'])}<h2>Parameters</h2>{table(rep['parameters'])}"
        f"<h2>Timing (thread CPU µs)</h2><table><tr><th>task</th><th>A</th><th>B</th></tr>{timing_rows}</table>"
        f"<h2>Time span</h2><p>A {rep['span']['a_s'][0]:.3f} to {rep['span']['a_s'][1]:.3f} s, "
        f"B {rep['span']['b_s'][0]:.3f} to {rep['span']['b_s'][1]:.3f} s"
        + (f"<br><b>PARTIAL OVERLAP</b>: {html.escape(_overlap_text(rep['span']))}" if rep["span"]["partial"] else "")
        + f"</p><h2>Key signals</h2>{imgs}<pre>{html.escape(json.dumps(rep['signals'], indent=1))}</pre></body></html>"
    )


def main_diff(run_a: str, run_b: str, html_out: str | None, as_json: bool) -> int:
    try:
        if html_out:
            refuse_overwrite(Path(html_out), [Path(run_a), Path(run_b)], DiffError)
        a, b = load(Path(run_a)), load(Path(run_b))
    except DiffError as exc:
        print(f"fswemu diff: {exc}", file=sys.stderr)
        return 2
    rep = compare(a, b)
    if html_out:
        try:
            Path(html_out).write_text(_html(rep, a, b))
        except OSError as exc:
            print(f"fswemu diff: {html_out}: {exc.strerror or exc}", file=sys.stderr)
            return 2
    print(json.dumps(rep, indent=2) if as_json else _text(rep))
    return 0
