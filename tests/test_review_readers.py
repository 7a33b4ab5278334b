"""The anomaly-review readers (review, export, diff, info) on real runs, damaged logs and foreign MCAP files.

Every command that reads a run log must refuse what is not one (or not whole) in one line naming the file,
exit 2, no traceback; never write over its own input; and report what the log says, not a rounded-off
version of it (event times, the run's own warnings, the counters, the time span two runs share).
"""

from __future__ import annotations

import io
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import LATERAL, fswemu
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from tools import review as rv

DROP = 'inject=[{kind="drop",at_s=1,duration_s=0.2,message="AIR_RATES"}]'


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A drop-fault run (3 s), a run whose plant crashes at 1.5 s, and one on a bus too slow for its traffic."""
    d = tmp_path_factory.mktemp("readers")
    out: dict[str, Path] = {}
    for name, args in (
        ("drop", ["--duration", "3", "--set", DROP]),
        ("crash", ["--duration", "3", "--set", 'inject=[{kind="plant_crash",at_s=1.5}]']),
        ("slow", ["--duration", "1", "--set", "bus.bitrate=50000"]),
    ):
        r = fswemu("run", str(LATERAL), "--out", str(d / name), "-q", *args, timeout=120)
        # a crashed plant fails the run (exit 1); the log is closed all the same
        assert r.returncode == (1 if name == "crash" else 0), r.stderr
        out[name] = d / name / "run.mcap"
    return out


def _one_line_refusal(r: Any, *names: str) -> None:
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert all(n in last for n in names), last


def _foreign(path: Path, *, run_metadata: bool, data: bytes = b'{"x": 1}') -> Path:
    """A valid MCAP from the stock writer with fswemu's topic names but not its content."""
    with path.open("wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start()
        sid = w.register_schema("s", "jsonschema", b"{}")
        for t in ("/fsw/timing", "/fsw/frame", "/fsw/counters", "/fsw/events", "/plant/aircraft/truth", "/can/frames"):
            ch = w.register_channel(t, "json", sid)
            for i in range(3):
                w.add_message(ch, i * 1000, data, i * 1000)
        if run_metadata:
            w.add_metadata("run", {"scenario": "lateral"})
        w.finish()
    return path


def _flip_chunks(src: Path, dst: Path) -> None:
    """Copy ``src`` with one byte flipped in the compressed records of a chunk holding /fsw/frame and of one
    holding the aircraft truth (each command reads only the chunks of the topics it analyses)."""
    data = src.read_bytes()
    summary = make_reader(io.BytesIO(data)).get_summary()
    assert summary is not None
    damaged = bytearray(data)
    for back, topic in ((100, "/fsw/frame"), (200, "/plant/aircraft/truth")):  # one chunk may hold both
        cid = next(cid for cid, ch in summary.channels.items() if ch.topic == topic)
        ordered = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
        chunk = [c for c in ordered if cid in c.message_index_offsets][1]
        damaged[chunk.chunk_start_offset + chunk.chunk_length - back] ^= 0xFF
    dst.write_bytes(bytes(damaged))


COMMANDS = [
    ("info",),
    ("review",),
    ("export", "--topic", "/fsw/frame", "OUT"),
    ("diff", "OTHER"),
]


def _cmd(cmd: tuple[str, ...], log: Path, other: Path, tmp: Path) -> list[str]:
    args = [cmd[0], str(log)]
    args += [str(tmp / "out.csv") if a == "OUT" else str(other) if a == "OTHER" else a for a in cmd[1:]]
    return args


# ---------------------------------------------------------------------------- R6: damaged and foreign logs


@pytest.mark.parametrize("cmd", COMMANDS, ids=[c[0] for c in COMMANDS])
def test_a_damaged_chunk_is_refused_in_one_line(cmd: tuple[str, ...], runs: dict[str, Path], tmp_path: Path) -> None:
    flip = tmp_path / "flip.mcap"
    _flip_chunks(runs["drop"], flip)
    r = fswemu(*_cmd(cmd, flip, runs["drop"], tmp_path))
    _one_line_refusal(r, str(flip), "damaged log")
    assert not (tmp_path / "out.csv").exists()  # export wrote no table missing a chunk's rows
    if cmd[0] == "info":  # what the index still says is shown
        assert "/fsw/frame" in r.stdout


@pytest.mark.parametrize("cmd", COMMANDS, ids=[c[0] for c in COMMANDS])
@pytest.mark.parametrize(
    ("kind", "expect"),
    [
        ("no_run_metadata", "not a fswemu run log (no 'run' metadata"),
        ("foreign_content", "not a fswemu run log"),
        ("not_json", "not"),
    ],
)
def test_a_foreign_mcap_is_refused_in_one_line(
    cmd: tuple[str, ...], kind: str, expect: str, runs: dict[str, Path], tmp_path: Path
) -> None:
    log = _foreign(
        tmp_path / f"{kind}.mcap",
        run_metadata=kind != "no_run_metadata",
        data=b"\x00\x01 binary" if kind == "not_json" else b'{"x": 1}',
    )
    if kind == "foreign_content" and cmd[0] == "export":
        pytest.skip("export tabulates any JSON object: {'x': 1} is a valid row")
    r = fswemu(*_cmd(cmd, log, runs["drop"], tmp_path))
    _one_line_refusal(r, str(log), expect)


def test_an_mcap_without_fswemu_topics_is_not_reported_as_a_clean_run(tmp_path: Path) -> None:
    log = tmp_path / "other.mcap"
    with log.open("wb") as f:
        w = Writer(f)
        w.start()
        ch = w.register_channel("/other", "json", w.register_schema("s", "jsonschema", b"{}"))
        w.add_message(ch, 0, b"{}", 0)
        w.finish()
    for cmd in ("info", "review"):
        r = fswemu(cmd, str(log))
        _one_line_refusal(r, str(log), "not a fswemu run log")
        assert "no anomalies" not in r.stdout


# ---------------------------------------------------------------------------- R10: never over the input


@pytest.mark.parametrize(
    "args",
    [
        ("export", "LOG", "--topic", "/fsw/frame", "LOG"),
        ("review", "LOG", "--html", "LOG"),
        ("diff", "OTHER", "LOG", "--html", "LOG"),
        ("diff", "LOG", "OTHER", "--html", "LINK"),
    ],
    ids=["export", "review", "diff", "diff-through-a-link"],
)
def test_an_output_that_is_an_input_is_refused_before_writing(
    args: tuple[str, ...], runs: dict[str, Path], tmp_path: Path
) -> None:
    log = tmp_path / "v.mcap"
    shutil.copy(runs["drop"], log)
    (tmp_path / "link.mcap").symlink_to(log)
    before = log.read_bytes()
    subst = {"LOG": str(log), "OTHER": str(runs["drop"]), "LINK": str(tmp_path / "link.mcap")}
    r = fswemu(*[subst.get(a, a) for a in args])
    _one_line_refusal(r, "refusing to overwrite")
    assert log.read_bytes() == before


# ---------------------------------------------------------------------------- R8, R9: event times, warnings


def test_limits_on_event_topics_are_timed_by_the_events_own_stamp(runs: dict[str, Path], tmp_path: Path) -> None:
    lim = tmp_path / "lim.toml"
    lim.write_text('[limits."/fsw/events:level"]\nmax = 2\n')
    r = fswemu("review", str(runs["drop"]), "--limits", str(lim), "--json")
    assert r.returncode == 1, r.stderr
    rep = json.loads(r.stdout)
    fv = rep["limits"][0]["first_violation"]
    first_warning = min(e["t_s"] for e in rep["timeline"] if e["kind"] == "barrier_miss" and not e.get("derived"))
    assert fv["t_s"] == pytest.approx(first_warning, abs=1e-9)
    assert 1.0 <= fv["t_s"] < 1.01  # the drop starts at 1 s; before the fix every event was at t = 0
    lim.write_text('[limits."/fsw/events:level"]\nmax = 2\nafter_s = 0.5\n')
    rep = json.loads(fswemu("review", str(runs["drop"]), "--limits", str(lim), "--json").stdout)
    assert rep["limits"][0].get("checked", True) and rep["limits"][0]["first_violation"]["t_s"] == fv["t_s"]


def test_the_runs_own_warnings_are_anomalies(runs: dict[str, Path]) -> None:
    info = json.loads(fswemu("info", str(runs["slow"]), "--json").stdout)
    assert any("bus load" in w for w in info["run_warnings"])
    r = fswemu("review", str(runs["slow"]), "--json")
    rep = json.loads(r.stdout)
    warned = [a for a in rep["anomalies"] if a["kind"] == "run_warning"]
    assert len(warned) == 1 and "bus load" in warned[0]["text"]
    assert warned[0] in rep["timeline"] and rep["anomaly_counts"]["run_warning"] == 1
    assert "no anomalies" not in fswemu("review", str(runs["slow"])).stdout


# ---------------------------------------------------------------------------- R13: counts from the counters


def _run(events: list[tuple[float, str]], counters: dict[str, int]) -> dict[str, Any]:
    """A loaded run (as rv.load returns) with only events and a final counters record."""
    recs: dict[str, list[dict[str, Any]]] = {
        t: [] for t in ("/fsw/events", "/plant/events", "/run/events", "/fsw/frame", "/fsw/timing", "/can/frames")
    }
    for t, kind in events:
        sec = int(t)
        recs["/fsw/events"].append(
            {"timestamp": {"sec": sec, "nsec": round((t - sec) * 1e9)}, "level": 3, "name": kind, "message": kind}
        )
    recs["/fsw/counters"] = [{"t_ns": 0}, {"t_ns": 3_000_000_000, **counters}]
    return {
        "path": Path("x.mcap"), "complete": True, "resolved": {}, "scenario": "lateral", "warnings": [],
        "end_s": 3.0, "log_ns": {t: [0] * len(v) for t, v in recs.items()}, "records": recs, "truth_topics": [],
        "topics": {t: len(v) for t, v in recs.items()}, "emulated": False, "bitrate": 1_000_000,
        "data_bitrate": 2_000_000,
    }


def test_rate_limited_events_are_counted_by_their_counter() -> None:
    # nan: the monitor logs 5 of its 10 invalid inputs (rate-limited); the counter has all 10
    rep, _ = rv.review(_run([(1.0 + i * 0.01, "input_invalid") for i in range(5)], {"invalid_inputs": 10}), None)
    assert rep["anomaly_counts"]["input_invalid"] == 10


def test_a_babble_frame_is_counted_once() -> None:
    # babble: 370 unknown-ID frames, each also a malformed frame; 8 events logged
    run = _run([(1.0 + i * 0.005, "unknown_id") for i in range(8)], {"malformed_frames": 370, "unknown_id_frames": 370})
    rep, _ = rv.review(run, None)
    assert rep["anomaly_counts"] == {"unknown_id": 370}
    # a frame malformed some other way is still counted, as malformed_frames
    run = _run([(1.0, "unknown_id")], {"malformed_frames": 372, "unknown_id_frames": 370})
    assert rv.review(run, None)[0]["anomaly_counts"] == {"malformed_frames": 2, "unknown_id": 370}


def test_a_duplicated_frame_is_not_counted_under_two_names() -> None:
    run = _run([(1.0, "duplicate_frame"), (1.1, "duplicate_frame")], {"duplicate_frames": 20})
    assert rv.review(run, None)[0]["anomaly_counts"] == {"duplicate_frame": 20}


# ---------------------------------------------------------------------------- R11: every model in the context


def test_the_first_anomaly_context_shows_every_models_signals(monkeypatch: pytest.MonkeyPatch) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    seen: list[tuple[str, int]] = []

    def record(fig: Any) -> str:
        seen.append((fig._suptitle.get_text() if fig._suptitle else "", len(fig.axes)))
        plt.close(fig)
        return ""

    monkeypatch.setattr(rv, "_png", record)
    t = np.linspace(0.0, 3.0, 31)
    # two models, 12 signals: more than the 10 the context plot used to stop at
    sig = {f"{m}.{n}": rv.Series(t, np.sin(t)) for m in ("aircraft", "launch_vehicle") for n in rv.SIGNALS[m]}
    run = _run([(1.0, "input_invalid")], {})
    rep, _ = rv.review(run, None)
    rv._plots(run, rep, sig)
    ctx = [(title, n) for title, n in seen if title.startswith("first anomaly in context")]
    assert sum(n for _t, n in ctx) == len(sig) == 12  # all of them, not the first 10
    assert len(ctx) == 2 and ctx[0][0].endswith("aircraft") and ctx[1][0].endswith("launch_vehicle")


# ---------------------------------------------------------------------------- R14: the span two runs share


def test_diff_flags_a_partial_overlap(runs: dict[str, Path], tmp_path: Path) -> None:
    r = fswemu("diff", str(runs["drop"]), str(runs["crash"]), "--json")
    assert r.returncode == 0, r.stderr
    span = json.loads(r.stdout)["span"]
    assert span["partial"] is True
    assert span["a_s"][1] == pytest.approx(3.0, abs=0.02) and span["b_s"][1] < 1.6
    assert span["compared_s"] == [span["b_s"][0], span["b_s"][1]]
    text = fswemu("diff", str(runs["drop"]), str(runs["crash"]), "--html", str(tmp_path / "d.html")).stdout
    assert "PARTIAL OVERLAP" in text and "over the overlap only" in text
    assert "PARTIAL OVERLAP" in (tmp_path / "d.html").read_text()
    same = json.loads(fswemu("diff", str(runs["drop"]), str(runs["drop"]), "--json").stdout)["span"]
    assert same["partial"] is False


def test_counts_do_not_fall_to_one_when_the_last_counters_snapshot_is_older_than_the_anomalies(
    runs: dict[str, Path],
) -> None:
    # A killed run's log ends without the final counters record: the last snapshot may predate the anomalies,
    # and must not overrule what the events and the timing records saw (it did: every count became 1).
    full = rv.load(runs["drop"])
    want = rv.review(full, None)[0]["anomaly_counts"]
    cut = rv.load(runs["drop"])
    snaps = cut["records"]["/fsw/counters"]
    assert len(snaps) > 1
    cut["records"]["/fsw/counters"] = [s for s in snaps if s["t_ns"] < 1e9]  # those before the drop at 1 s
    got = rv.review(cut, None)[0]["anomaly_counts"]
    assert want["barrier_miss"] > 1 and got["barrier_miss"] == want["barrier_miss"]


# ---------------------------------------------------------------------------- a failed run: why it ended, first


def test_a_failed_run_leads_the_review_with_its_failure(runs: dict[str, Path], tmp_path: Path) -> None:
    # the plant crashed at 1.5 s (exit 70): the review named the consequences (plant_lost, fsw_exit) but
    # not the run's failure, and passed it (exit 0)
    html_out = tmp_path / "crash.html"
    r = fswemu("review", str(runs["crash"]), "--html", str(html_out))
    assert r.returncode == 1, r.stdout + r.stderr
    lines = r.stdout.splitlines()
    assert lines[1].startswith("  RUN FAILED at 1.49") and "(plant): the plant (pid" in lines[1]
    assert "exited with status 70 at sim time 1.491 s" in lines[1]
    rep = json.loads(fswemu("review", str(runs["crash"]), "--json").stdout)
    f = rep["failure"]
    assert f["process"] == "plant" and "exited with status 70" in f["error"]
    plant_exit = next(e for e in rep["timeline"] if e["kind"] == "plant_exit")
    assert f["t_ns"] == plant_exit["t_ns"]  # the exit event's exact stamp, not the summary's rounded time
    (failed,) = [a for a in rep["anomalies"] if a["kind"] == "run_failed"]
    assert failed["level"] == "fatal" and failed["source"] == "plant" and failed in rep["timeline"]
    assert rep["passed"] is False
    page = html_out.read_text()
    assert "RUN FAILED" in page and page.index("RUN FAILED") < page.index("First anomaly")
    ok = json.loads(fswemu("review", str(runs["drop"]), "--json").stdout)
    assert ok["failure"] is None and not any(a["kind"] == "run_failed" for a in ok["timeline"])


def test_a_log_cut_before_its_summary_fails_by_its_exit_event_but_a_replays_does_not() -> None:
    run = _run([(1.0, "plant_lost")], {})
    run["records"]["/run/events"].append(
        {"timestamp": {"sec": 2, "nsec": 5}, "level": 4, "name": "fsw_exit", "message": "fsw (pid 7) was killed"}
    )
    run.update(status=None, error=None, has_summary=False)  # the runner never wrote its summary
    f = rv.review(run, None)[0]["failure"]
    assert f["process"] == "fsw" and f["t_ns"] == 2_000_000_005
    assert f["error"] == "fsw (pid 7) was killed (the log ends without the run's summary)"
    run["has_summary"] = True  # a replay's log: a summary without a status, the recorded run's exits copied
    assert rv.review(run, None)[0]["failure"] is None


def test_a_salvaged_log_is_reviewed_as_unfinished(runs: dict[str, Path], tmp_path: Path) -> None:
    # salvage writes a whole MCAP file, but the run's summary is not in it: the run did not end there
    data = runs["drop"].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    fixed = tmp_path / "salvaged.mcap"
    assert fswemu("salvage", str(cut), str(fixed)).returncode == 0
    r = fswemu("review", str(fixed))
    assert r.returncode == 0 and r.stdout.splitlines()[0].endswith("(UNFINISHED log)"), r.stdout + r.stderr
    assert json.loads(fswemu("review", str(fixed), "--json").stdout)["complete"] is False
    assert json.loads(fswemu("review", str(runs["drop"]), "--json").stdout)["complete"] is True
