"""End-to-end: the real processes (hub, plant, flight software) started by ``fswemu run`` as a user would."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import time
from pathlib import Path

import pytest
from conftest import LATERAL, REPO, alive, fswemu, load_json, start_fswemu, stop, wait_for

from tools.runlog.reader import iter_messages, read_metadata, read_summary

TOPICS = [
    "/can/frames", "/can/SYNC", "/can/AIR_RATES", "/can/AIR_DATA", "/can/PILOT_INPUT", "/can/ACCEL_CMD",
    "/can/ATT_REF", "/can/FRAME_DONE", "/can/FSW_HK_FRAMES", "/fsw/timing", "/fsw/frame", "/fsw/events",
    "/plant/aircraft/truth",
]


def test_lockstep_20s_three_processes_and_every_topic(lateral_run: Path) -> None:
    run = load_json(lateral_run / "run.json")
    summary = load_json(lateral_run / "summary.json")
    pids = run["pids"]
    assert set(pids) >= {"hub", "plant", "fsw"}
    assert len({pids["hub"], pids["plant"], pids["fsw"]}) == 3
    assert os.getpid() not in pids.values()
    assert summary["pids"] == {k: pids[k] for k in summary["pids"]}
    assert summary["status"] == "ok"
    assert summary["sim_time_s"] == 20.0
    assert summary["frames"] == 2000
    counts = read_summary(lateral_run / "run.mcap").topics
    for t in TOPICS:
        assert counts.get(t, 0) > 0, f"{t} is empty"
    assert counts["/fsw/frame"] == summary["frames"]
    assert counts["/can/SYNC"] == 2000
    assert counts["/plant/aircraft/truth"] == 2001  # every tick, and the final state at t = 20 s
    for key in ("frame_overruns", "skipped_slots", "malformed_frames"):
        assert summary["counters"][key] == 0
    lat = summary["tasks"]["lateral_law"]
    assert lat["activations"] == 2000 and lat["budget_us"] == 1000.0 and lat["overruns"] == 0
    assert set(lat["exec_us"]) == {"min", "mean", "p99", "max"}
    assert set(summary["frame_start_lateness_us"]) == {"p50", "p99", "max"}
    assert summary["bus"]["frames"] == counts["/can/frames"]
    assert 5.0 < summary["bus"]["load_pct"] < 15.0


def test_truth_and_metadata_are_complete(lateral_run: Path) -> None:
    mcap = lateral_run / "run.mcap"
    first = json.loads(next(d for _t, _l, d in iter_messages(mcap, ["/plant/aircraft/truth"])))
    assert set(first) >= {"t_ns", "beta", "p", "r", "phi", "u_pilot", "u"}
    assert len(first["u_pilot"]) == 2 and len(first["u"]) == 2
    meta = read_metadata(mcap)
    assert meta["run"]["scenario"] == "lateral" and meta["run"]["seed"] == "1"
    assert "numpy" in json.loads(meta["run"]["versions"])
    assert meta["run"]["git_revision"]
    flown = json.loads(meta["fsw"]["task_config"])["lateral_law"]
    assert flown["G"][0][0] == pytest.approx(-0.3096, abs=1e-4)  # the designed rho_g/rho_e = 0 gains
    summ = read_summary(mcap)
    assert {"scenario.toml", "schedule.toml", "catalogue.dbc", "lateral_law.gains.json"} <= set(summ.attachment_names)
    events = [json.loads(d) for _t, _l, d in iter_messages(mcap, ["/fsw/events"])]
    assert events[0]["name"] == "executive_start" and events[0]["level"] == 2
    assert set(events[0]["timestamp"]) == {"sec", "nsec"}


def test_info_reports_the_same_timing_as_summary(lateral_run: Path) -> None:
    r = fswemu("info", str(lateral_run / "run.mcap"), "--json")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    summary = load_json(lateral_run / "summary.json")
    assert info["complete"] is True
    assert info["timing"]["frames"] == summary["frames"]
    assert info["timing"]["tasks"]["lateral_law"]["activations"] == 2000
    assert info["timing"]["tasks"]["lateral_law"]["exec_us"] == summary["tasks"]["lateral_law"]["exec_us"]
    assert info["bus"]["load_pct"] == summary["bus"]["load_pct"]
    text = fswemu("info", str(lateral_run / "run.mcap"))
    assert text.returncode == 0 and "lateral_law" in text.stdout


def _frames(mcap: Path) -> list[tuple[int, int, str, str, int, int]]:
    """Every frame on the wire as logged: delivery time, id, payload, sender, queue time, sequence number."""
    return [(m["t_ns"], m["id"], m["data"], m["sender"], m["tq_ns"], m["seq"]) for m in
            (json.loads(d) for _t, _l, d in iter_messages(mcap, ["/can/frames"], log_time_order=False))]


def test_same_seed_gives_identical_bus_traffic(tmp_path: Path, lateral_run: Path) -> None:
    again = tmp_path / "again"
    r = fswemu("run", str(LATERAL), "--out", str(again), "--duration", "20", "-q")
    assert r.returncode == 0, r.stderr
    a, b = _frames(lateral_run / "run.mcap"), _frames(again / "run.mcap")
    assert len(a) == len(b) == 14060
    assert a == b
    other = tmp_path / "other"
    r = fswemu("run", str(LATERAL), "--out", str(other), "--duration", "20", "--seed", "2", "-q")
    assert r.returncode == 0, r.stderr
    assert _frames(other / "run.mcap") != a  # sensor noise is seeded: the check above can fail


def test_three_injected_overruns_are_counted_as_three(tmp_path: Path) -> None:
    out = tmp_path / "inj"
    inject = 'inject=[{kind="overrun", task="lateral_law", frames=[100, 700, 1500], extra_us=3000}]'
    r = fswemu("run", str(LATERAL), "--out", str(out), "--duration", "20", "-q", "--set", inject)
    assert r.returncode == 0, r.stderr
    s = load_json(out / "summary.json")
    assert s["tasks"]["lateral_law"]["overruns"] == 3
    assert s["counters"]["budget_overruns"] == 3
    assert s["counters"]["injected_faults"] == 3
    timing = [json.loads(d) for _t, _l, d in iter_messages(out / "run.mcap", ["/fsw/timing"])]
    over = sorted(m["frame"] for m in timing if m["overrun"])
    assert over == [100, 700, 1500]
    assert all(m["exec_cpu_us"] >= 3000 for m in timing if m["overrun"])
    events = [json.loads(d) for _t, _l, d in iter_messages(out / "run.mcap", ["/fsw/events"])]
    assert sum(e["name"] == "injected_overrun" for e in events) == 3


def test_sigkill_of_the_flight_software_stops_everything_and_keeps_the_log(tmp_path: Path) -> None:
    out = tmp_path / "kill"
    proc = start_fswemu("run", str(LATERAL), "--out", str(out), "--duration", "3600", "-q")
    try:
        run = wait_for(lambda: (out / "run.json").exists() and load_json(out / "run.json"), 20, "run.json")
        pids = run["pids"]
        wait_for(lambda: (out / "run.mcap").stat().st_size > 200_000, 30, "the run to make progress")
        os.kill(pids["fsw"], signal.SIGKILL)
        t0 = time.monotonic()
        wait_for(lambda: not alive(pids["plant"]) and not alive(pids["hub"]), 2.0, "plant and hub to stop")
        assert time.monotonic() - t0 <= 2.0
        _out, err = proc.communicate(timeout=20)
    finally:
        stop(proc)
    assert proc.returncode == 1
    assert "flight software" in err and "killed by signal 9" in err and "SIGKILL" in err
    summ = read_summary(out / "run.mcap")
    assert summ.complete  # the runner closed the log properly
    assert summ.topics["/fsw/frame"] > 100
    s = load_json(out / "summary.json")
    assert s["status"] == "failed" and "SIGKILL" in s["error"]
    r = fswemu("info", str(out / "run.mcap"))
    assert r.returncode == 0
    assert f"the run FAILED: {s['error']}" in r.stdout
    # the log ends where the run did, not at the configured 3600 s (the plant's end is stamped when it stopped)
    info = json.loads(fswemu("info", str(out / "run.mcap"), "--json").stdout)
    assert info["run_status"] == "failed" and info["duration_s"] < 3000
    ends = [(t, json.loads(d)) for _topic, t, d in iter_messages(out / "run.mcap", ["/plant/events"])]
    assert [e["name"] for _t, e in ends][-1] == "plant_end" and 0 < ends[-1][0] < 3000 * 10**9
    # a replay compares what the flight software did before it died: the tick the plant had already sent
    # when it was killed was never answered, and is not a divergence
    r = fswemu("replay", str(out / "run.mcap"), "--json", timeout=300)
    rep = json.loads(r.stdout)
    assert r.returncode == 0 and rep["bit_exact"] and rep["run_failed"], rep["first_divergence"]
    assert rep["frames_compared"] == rep["recorded_frames"] > 300


def test_the_termination_signal_is_not_swallowed_by_a_guard_for_ordinary_errors() -> None:
    from tools.run import _Terminated

    with pytest.raises(_Terminated):
        try:
            raise _Terminated("SIGTERM")  # as the handler does, wherever the runner is
        except Exception:  # e.g. the logger's guard around decoding a ground station's packet
            pass


def test_sigterm_of_the_runner_closes_the_log_and_writes_the_summary(tmp_path: Path) -> None:
    # `timeout`, a CI job cancelled: the runner alone gets SIGTERM, and must end the run as on Ctrl-C
    out = tmp_path / "term"
    proc = start_fswemu("run", str(LATERAL), "--out", str(out), "--duration", "3600", "-q")
    try:
        run = wait_for(lambda: (out / "run.json").exists() and load_json(out / "run.json"), 20, "run.json")
        wait_for(lambda: (out / "run.mcap").stat().st_size > 200_000, 30, "the run to make progress")
        os.kill(proc.pid, signal.SIGTERM)
        _out, err = proc.communicate(timeout=30)
    finally:
        stop(proc)
    assert proc.returncode == 128 + signal.SIGTERM and "terminated by SIGTERM" in err
    s = load_json(out / "summary.json")
    assert s["status"] == "failed" and s["error"] == "terminated by SIGTERM" and 0 < s["sim_time_s"] < 3600
    assert read_summary(out / "run.mcap").complete
    assert not any(alive(p) for p in run["pids"].values() if p)


def test_signals_while_the_run_closes_its_log_do_not_cut_it_short(tmp_path: Path) -> None:
    # an impatient Ctrl-C after the first signal raised in the middle of closing the log: no summary.json, a log
    # without its footer
    out = tmp_path / "again"
    proc = start_fswemu("run", str(LATERAL), "--out", str(out), "--duration", "3600", "-q")
    try:
        wait_for(lambda: (out / "run.json").exists() and load_json(out / "run.json"), 20, "run.json")
        wait_for(lambda: (out / "run.mcap").stat().st_size > 200_000, 30, "the run to make progress")
        os.kill(proc.pid, signal.SIGTERM)
        deadline = time.monotonic() + 30
        # Ctrl-C, again and again, while it closes (the first may even be taken before the SIGTERM: both stop it)
        while proc.poll() is None and time.monotonic() < deadline:
            with contextlib.suppress(ProcessLookupError):
                os.kill(proc.pid, signal.SIGINT)
            time.sleep(0.01)
        _out, err = proc.communicate(timeout=30)
    finally:
        stop(proc)
    stopped_by = {128 + signal.SIGTERM: "terminated by SIGTERM", 128 + signal.SIGINT: "interrupted (Ctrl-C)"}
    assert proc.returncode in stopped_by and "Traceback" not in err, err
    assert load_json(out / "summary.json")["error"] == stopped_by[proc.returncode]
    assert read_summary(out / "run.mcap").complete


@pytest.mark.parametrize(
    ("args", "expect"),
    [
        (["--set", "lateral_law.gain=1"], "[lateral_law]"),
        (["--set", "lateral_law.max_age_ms=abc"], "max_age_ms"),
        (["--set", "aircraft.noise=maybe"], "noise"),
        (["--set", "nosuchsection.x=1"], "unknown section"),
        (["--set", "executive.lateness_policy=sometimes"], "lateness_policy"),
        (["--set", "lateral_law"], "KEY=VALUE"),
        (["--duration", "0"], "duration_s"),
        (["--set", "bus.offsets_ms.AIR_RATES=50"], "[bus] offsets_ms.AIR_RATES = 50: offset 50 ms must be"),
        (["--set", "bus.periods_ms.NOPE=10"], "[bus] periods_ms: no message NOPE in catalogue.dbc"),
        (["--set", "aircraft.noise_std.p=abc"], "[aircraft] noise_std.p = 'abc' must be a finite number"),
        (["--set", "aircraft.bias.p=nan"], "[aircraft] bias.p = nan must be a finite number"),
        (["--set", "aircraft.x0=[nan, 0, 0, 0]"], "[aircraft] x0[0] = nan must be a finite number"),
        (["--set", "aircraft.noise_std.p=-1"], "[aircraft] noise_std.p = -1 must be at least 0"),
        (["--channel", "/nonexistent/bus.sock"], "--channel /nonexistent/bus.sock: no bus there"),
        (["--set", "bus.data_bitrate=500000"], "[bus] data_bitrate = 500000 is below bitrate = 1000000"),
        (["--channel", str(REPO / "pyproject.toml")], "pyproject.toml: not a bus socket"),
    ],
)
def test_bad_input_gives_a_short_error_and_no_traceback(tmp_path: Path, args: list[str], expect: str) -> None:
    r = fswemu("run", str(LATERAL), "--out", str(tmp_path / "x"), "-q", *args)
    assert r.returncode == 2
    assert expect in r.stderr
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) <= 3
    assert not (tmp_path / "x" / "run.mcap").exists()  # nothing starts on bad input


def test_an_out_directory_that_cannot_be_made_is_named_before_anything_starts(tmp_path: Path) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    r = fswemu("run", str(LATERAL), "--out", str(blocker / "x"), "-q")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert f"--out {blocker / 'x'}: cannot create the directory (Not a directory)" in r.stderr


def test_bad_files_are_named(tmp_path: Path) -> None:
    sched = tmp_path / "sched.toml"
    sched.write_text('minor_frame_hz = 100\n[[activity]]\ntask = "lateral_law"\nrate_hz = 30\nbudget_us = 100\n')
    scen = tmp_path / "s.toml"
    scen.write_text(LATERAL.read_text().replace('schedule = "../schedules/lateral.toml"', f'schedule = "{sched}"')
                    .replace('"../gains/', f'"{LATERAL.parent.parent}/gains/'))
    r = fswemu("run", str(scen), "--out", str(tmp_path / "o"), "-q")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "sched.toml" in r.stderr and "activity[0]" in r.stderr and "rate_hz = 30" in r.stderr
    scen.write_text(LATERAL.read_text() + "\n[aircrafts]\nnoise = false\n")
    r = fswemu("run", str(scen), "--out", str(tmp_path / "o"), "-q")
    assert r.returncode == 2 and "[aircrafts]" in r.stderr and "did you mean 'aircraft'" in r.stderr
    assert "s.toml" in r.stderr
    r = fswemu("run", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "o"), "-q")
    assert r.returncode == 2 and "missing.toml" in r.stderr and "not found" in r.stderr


def test_realtime_mode_runs_at_wall_speed(tmp_path: Path) -> None:
    out = tmp_path / "rt"
    t0 = time.monotonic()
    r = fswemu("run", str(LATERAL), "--out", str(out), "--mode", "realtime", "--duration", "2", "-q")
    wall = time.monotonic() - t0
    assert r.returncode == 0, r.stderr
    s = load_json(out / "summary.json")
    assert s["mode"] == "realtime" and s["status"] == "ok"
    assert s["frames"] + s["counters"]["skipped_slots"] == 200
    assert 2.0 <= wall < 15.0
    assert s["frame_start_lateness_us"]["p50"] is not None
    assert s["frame_start_lateness_us"]["p50"] < 10_000  # well inside one minor frame
    frames = [json.loads(d) for _t, _l, d in iter_messages(out / "run.mcap", ["/fsw/frame"])]
    assert all(f["last_seq"] >= 0 for f in frames)
    assert frames[-1]["last_seq"] > frames[0]["last_seq"]  # realtime frames record what they consumed


def test_progress_on_a_terminal_only(tmp_path: Path) -> None:
    import pty
    import select
    import sys

    pid, fd = pty.fork()
    if pid == 0:
        os.chdir(Path(__file__).resolve().parent.parent)
        os.execv(sys.executable, [sys.executable, "-m", "tools.cli", "run", str(LATERAL), "--out",
                                  str(tmp_path / "tty"), "--duration", "60"])
    seen = b""
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        r, _, _ = select.select([fd], [], [], 0.5)
        if not r:
            continue
        try:
            chunk = os.read(fd, 65536)
        except OSError:
            break
        if not chunk:
            break
        seen += chunk
    _, status = os.waitpid(pid, 0)
    os.close(fd)
    assert os.waitstatus_to_exitcode(status) == 0
    assert b"x real time" in seen and b"/ 60.00 s" in seen
    # the line ends on the run's own figures, not on the last update (up to 0.5 s old)
    s = load_json(tmp_path / "tty" / "summary.json")
    last = seen.replace(b"\r\n", b"\n").split(b"\r")[-1].decode()
    assert f"sim    60.00 s done, {s['realtime_factor']:.1f}x real time: {s['frames']} minor frames" in last
    assert f"log {tmp_path / 'tty' / 'run.mcap'}" in last
    # Not a terminal (stderr is a pipe), no -q: no progress line at all.
    r = fswemu("run", str(LATERAL), "--out", str(tmp_path / "pipe"), "--duration", "5")
    assert r.returncode == 0 and "real time" not in r.stderr and r.stderr.strip() == ""


@pytest.mark.parametrize(
    "command",
    [
        ["mc", str(REPO / "scenarios" / "launch_mc.toml"), "--runs", "1", "--out", "{bad}"],
        ["robot-table", str(REPO / "scenarios" / "robot.toml"), "--out", "{bad}"],
        ["export", "{run}", "--topic", "/fsw/frame", "{bad}/frames.csv"],
        ["review", "{run}", "--html", "{bad}/review.html"],
    ],
)
def test_an_output_path_that_cannot_be_written_is_one_line_naming_it(
    tmp_path: Path, lateral_run: Path, command: list[str]
) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    bad = blocker / "x"
    r = fswemu(*[a.format(bad=bad, run=lateral_run / "run.mcap") for a in command])
    assert r.returncode == 2 and "Traceback" not in r.stderr
    last = r.stderr.strip().splitlines()[-1]
    assert last.startswith(f"fswemu {command[0]}: {bad}") and last.endswith(": Not a directory")


def test_a_reader_that_stops_early_ends_the_command_quietly(lateral_run: Path) -> None:
    import subprocess
    import sys

    # `fswemu budget RUN | head -1`: the pipe closes before the report is written
    proc = subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "budget", str(lateral_run / "run.mcap")],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()
    err = proc.stderr.read()
    assert proc.wait(timeout=60) == 141  # 128 + SIGPIPE
    assert "Traceback" not in err and "BrokenPipe" not in err


def test_a_dead_process_is_described_by_its_last_words_not_the_build_note(tmp_path: Path) -> None:
    from typing import Any, cast

    from tools.run import ACCEL_NOTE_PREFIX, Child

    log = tmp_path / "plant.log"
    log.write_text(f"{ACCEL_NOTE_PREFIX} (sim_plant/x.py changed since the build); `make` rebuilds them\n")
    child = Child("plant", cast(Any, None), log)
    assert child.stderr_tail() == ""  # nothing said: the runner says "exited with status N", no made-up reason
    log.write_text(log.read_text() + "plant: injected plant_crash at 1.0 s\n")
    assert child.stderr_tail() == "plant: injected plant_crash at 1.0 s"
