"""fswemu replay: the flight software alone on a recorded run's frames, bit-exact, what-if, crash logs."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from conftest import LATERAL, REPO, fswemu, load_json

SCEN = REPO / "scenarios"


def _run(tmp: Path, scenario: Path, *args: str) -> Path:
    out = tmp / "run"
    r = fswemu("run", str(scenario), "--out", str(out), "-q", *args, timeout=300)
    assert r.returncode == 0, r.stderr
    return out / "run.mcap"


@pytest.fixture(scope="module")
def lateral_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _run(tmp_path_factory.mktemp("lat"), LATERAL)


def _replay(mcap: Path, *args: str) -> tuple[int, dict[str, Any]]:
    r = fswemu("replay", str(mcap), "--json", *args, timeout=300)
    assert r.returncode in (0, 1), r.stderr
    return r.returncode, json.loads(r.stdout)


def test_lateral_replay_is_bit_exact(lateral_log: Path) -> None:
    rc, rep = _replay(lateral_log)
    assert rc == 0 and rep["bit_exact"] is True
    assert rep["frames_compared"] == rep["recorded_frames"] > 6000
    assert rep["first_divergence"] is None and rep["differing_frames"] == {}


def test_what_if_other_gains_reports_the_first_lateral_law_output(lateral_log: Path) -> None:
    rc, rep = _replay(lateral_log, "--set", "lateral_law.design=0.05")
    assert rc == 1 and rep["bit_exact"] is False
    d = rep["first_divergence"]
    assert isinstance(d, dict)
    # the gains differ from the first activation: the first lateral_law output is the first divergence
    assert d["message"] == "ACCEL_CMD" and d["tick"] == 0 and d["signal"] in ("a_roll", "a_yaw")
    assert d["recorded"] != d["replayed"]
    assert set(rep["differing_frames"]) == {"ACCEL_CMD"}  # housekeeping and FRAME_DONE do not change


@pytest.mark.parametrize(
    ("scenario", "duration"),
    [("robot.toml", "3"), ("all.toml", "4"), ("launch.toml", "200")],
    ids=["robot", "all", "launch"],
)
def test_replay_of_each_scenario_is_bit_exact(tmp_path: Path, scenario: str, duration: str) -> None:
    mcap = _run(tmp_path, SCEN / scenario, "--duration", duration)
    rc, rep = _replay(mcap)
    assert rc == 0, rep["first_divergence"]
    assert rep["frames_compared"] > 100


def test_a_20_s_realtime_run_replays_bit_exact(tmp_path: Path) -> None:
    # Realtime: the frames each minor frame consumed (/fsw/frame last_seq) and each activation's measured
    # time (which moved the executive's clock) come from the log; the contents must be the same.
    mcap = _run(tmp_path, LATERAL, "--mode", "realtime", "--duration", "20")
    rc, rep = _replay(mcap)
    assert rc == 0, rep["first_divergence"]
    assert rep["mode"] == "realtime" and rep["compared"] == "bytes" and rep["frames_compared"] > 6000


def test_a_salvaged_crash_log_replays_up_to_its_end(lateral_log: Path, tmp_path: Path) -> None:
    cut = tmp_path / "crashed.mcap"
    data = lateral_log.read_bytes()
    cut.write_bytes(data[: len(data) * 6 // 10])  # the process died mid-run: no summary, no footer
    fixed = tmp_path / "salvaged.mcap"
    r = fswemu("salvage", str(cut), str(fixed))
    assert r.returncode == 0, r.stderr
    for log in (cut, fixed):
        rc, rep = _replay(log)
        assert rc == 0 and rep["log_complete"] is False, rep["first_divergence"]
        assert 0 < rep["frames_compared"] < 6000


def test_replay_errors(tmp_path: Path) -> None:
    r = fswemu("replay", str(tmp_path / "nope.mcap"))
    assert r.returncode == 2 and "no such file" in r.stderr
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap")
    r = fswemu("replay", str(junk))
    assert r.returncode == 2 and "not an MCAP" in r.stderr


def test_bad_what_if_key_is_refused(lateral_log: Path) -> None:
    r = fswemu("replay", str(lateral_log), "--set", "lateral_law.desing=0.05")
    assert r.returncode == 2 and "desing" in r.stderr
    # what the recording fixed: accepted and ignored, it reported "bit-exact" for a change it never made
    for key in ("scenario.duration_s=2", "scenario.mode=realtime", "plant.models=['robot']"):
        r = fswemu("replay", str(lateral_log), "--set", key)
        assert r.returncode == 2 and "is the recording's and cannot change" in r.stderr, key


def test_export_a_topic_as_csv_and_parquet(lateral_log: Path, tmp_path: Path) -> None:
    import csv

    import pyarrow.parquet as pq

    from tools.runlog.reader import read_summary

    n = read_summary(lateral_log).topics["/plant/aircraft/truth"]
    out = tmp_path / "truth.csv"
    r = fswemu("export", str(lateral_log), "--topic", "/plant/aircraft/truth", str(out))
    assert r.returncode == 0, r.stderr
    piped = fswemu("export", str(lateral_log), "--topic", "/plant/aircraft/truth", "-")  # to standard output
    assert piped.returncode == 0 and piped.stdout == out.read_text() and not (Path.cwd() / "-").exists()
    with out.open() as f:
        table = list(csv.DictReader(f))
    assert len(table) == n
    assert {"log_time_ns", "t_ns", "beta", "u_0", "u_1"} <= set(table[0])
    times = [int(row["log_time_ns"]) for row in table]
    assert times == sorted(times)
    pqf = tmp_path / "truth.parquet"
    r = fswemu("export", str(lateral_log), "--topic", "/plant/aircraft/truth", "--parquet", str(pqf))
    assert r.returncode == 0, r.stderr
    t = pq.read_table(pqf)
    assert t.num_rows == n and t.column("beta").to_pylist()[5] == pytest.approx(float(table[5]["beta"]))
    r = fswemu("export", str(lateral_log), "--topic", "/plant/nothing", str(tmp_path / "x.csv"))
    assert r.returncode == 2 and "topics with messages" in r.stderr
    # No flag: the suffix decides (a .parquet name used to get CSV text); --csv still wins
    by_name = tmp_path / "by_name.parquet"
    r = fswemu("export", str(lateral_log), "--topic", "/plant/aircraft/truth", str(by_name))
    assert r.returncode == 0 and "(parquet)" in r.stderr
    assert pq.read_table(by_name).num_rows == n
    forced = tmp_path / "forced.parquet"
    r = fswemu("export", str(lateral_log), "--topic", "/plant/aircraft/truth", "--csv", str(forced))
    assert r.returncode == 0 and forced.read_text().startswith("log_time_ns,")


def test_diff_two_runs_names_the_changed_key_and_the_signals(lateral_log: Path, tmp_path: Path) -> None:
    other = _run(tmp_path, LATERAL, "--set", "lateral_law.design=0.05")
    report = tmp_path / "diff.html"
    r = fswemu("diff", str(lateral_log), str(other), "--html", str(report), "--json", timeout=120)
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    assert [d["key"] for d in rep["configuration"]] == ["lateral_law.design"]
    assert "lateral_law.G" in {d["key"] for d in rep["parameters"]}
    assert not rep["signals"]["aircraft.phi"]["identical"]
    assert set(rep["timing"]) == {"lateral_law", "attitude_ref", "housekeeping", "mavlink"}
    text = report.read_text()
    assert text.count("data:image/png;base64,") >= 1 and "lateral_law.design" in text
    same = fswemu("diff", str(lateral_log), str(lateral_log), "--json")
    rep = json.loads(same.stdout)
    assert rep["configuration"] == [] and all(s["identical"] for s in rep["signals"].values())


def test_review_of_a_clean_run_and_its_limits(lateral_log: Path, tmp_path: Path) -> None:
    r = fswemu("review", str(lateral_log), "--json", timeout=120)
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    assert rep["anomalies"] == [] and rep["first_anomaly"] is None
    assert {"aircraft.beta", "aircraft.phi"} <= set(rep["signals"])
    lim = tmp_path / "limits.toml"
    lim.write_text('[limits."aircraft.beta"]\nmax_abs = 0.001\n[limits."/plant/aircraft/truth:u.0"]\nmax_abs = 100\n')
    r = fswemu("review", str(lateral_log), "--limits", str(lim), "--json", timeout=120)
    assert r.returncode == 1, r.stderr
    rep = json.loads(r.stdout)
    beta, u0 = rep["limits"]
    assert not beta["passed"] and beta["first_violation"]["t_s"] > 1.0  # the roll doublet starts at 1 s
    assert u0["passed"] and rep["first_anomaly"]["kind"] == "limit_violation"
    lim.write_text('[limits."aircraft.gamma"]\nmax = 1\n')
    r = fswemu("review", str(lateral_log), "--limits", str(lim))
    assert r.returncode == 2 and "no such signal" in r.stderr
    lim.write_text('[limits."/plant/aircraft/truth:u"]\nmax = 1\n')
    r = fswemu("review", str(lateral_log), "--limits", str(lim))
    assert r.returncode == 2 and "truth:u is a vector of 2: name an element (u.0, u.1, ...)" in r.stderr
    # any topic of the log; one limits file for every scenario (the example names robot and launch signals)
    lim.write_text('[limits."/can/ACCEL_CMD:a_roll"]\nmax_abs = 0.001\n[limits."aircraft.p"]\nmax = 9\nafter_s = 99\n'
                   '[limits."aircraft.r"]\nmax_abs = 0.001\nbefore_s = 0.5\n')
    rep = json.loads(fswemu("review", str(lateral_log), "--limits", str(lim), "--json").stdout)
    roll, late, early = rep["limits"]
    assert not roll["passed"] and roll["samples"] == 2000
    assert late["checked"] is False and late["why_not"] == "no sample in its window (after_s = 99 s, before_s = - s)"
    # before 0.5 s only the sensor noise moves the aircraft (the roll doublet starts at 1 s): the window keeps
    # out the doublets, which take it far from rest (beta past 0.001 rad, the first limit above)
    assert early["passed"] and early["samples"] == 50 and early["extreme"] < 0.001 < beta["extreme"]
    # the example limits hold on a nominal run (each scenario's own signals; the others are not checked)
    r = fswemu("review", str(lateral_log), "--limits", str(REPO / "docs" / "review_limits.toml"), "--json")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr
    skipped = {x["signal"]: x["why_not"] for x in json.loads(r.stdout)["limits"] if x.get("checked") is False}
    assert skipped == {
        "robot.tip_deflection_mm": "the run has no robot model",
        "launch_vehicle.attitude_error_deg": "the run has no launch_vehicle model",
    }


def test_an_anomaly_seen_as_events_and_in_the_timing_records_counts_once(tmp_path: Path) -> None:
    mcap = _run(
        tmp_path, LATERAL, "--duration", "3",
        "--set", 'inject=[{kind="drop", at_s=1.0, duration_s=0.2, message="AIR_RATES"}]',
    )
    rep = json.loads(fswemu("review", str(mcap), "--json", timeout=120).stdout)
    counters = load_json(mcap.parent / "summary.json")["counters"]
    assert rep["anomaly_counts"]["barrier_miss"] == counters["barrier_misses"] == 20
    assert rep["anomaly_counts"]["lost_frames"] == counters["lost_frames"]


def test_review_puts_an_injected_overrun_first_in_the_timeline(tmp_path: Path) -> None:
    mcap = _run(
        tmp_path, LATERAL, "--duration", "3",
        "--set", 'inject=[{kind="overrun", task="lateral_law", frames=[100], extra_us=3000}]',
    )
    report = tmp_path / "review.html"
    r = fswemu("review", str(mcap), "--html", str(report), "--json", timeout=120)
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    first = rep["first_anomaly"]
    # frame 100 of a 100 Hz schedule: t = 1 s; 3 ms of extra CPU against a 1 ms budget (the 10 ms frame holds it)
    assert first["kind"] == "budget_overrun" and first["source"] == "lateral_law"
    assert first["t_s"] == pytest.approx(1.0, abs=0.001)
    text = report.read_text()
    assert "first anomaly in context" in text and text.count("data:image/png;base64,") >= 3


def test_the_foxglove_layout_plots_topics_and_fields_a_run_has(tmp_path: Path) -> None:
    # The layout (docs/foxglove_layout.json) cannot be opened here; what can be checked is that every plotted
    # message path names a topic of an all.toml run and a property of that topic's JSON schema.
    import re

    from mcap.reader import make_reader

    layout = json.loads((REPO / "docs" / "foxglove_layout.json").read_text())
    mcap = _run(tmp_path, SCEN / "all.toml", "--duration", "1")
    with mcap.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    schemas = {ch.topic: json.loads(summary.schemas[ch.schema_id].data) for ch in summary.channels.values()}
    paths = [p["value"] for cfg in layout["configById"].values() for p in cfg.get("paths", [])]
    assert len(paths) >= 15
    for path in paths:
        m = re.fullmatch(r"(/[\w/]+)\.(\w+)(\[\d+\])?", path)
        assert m, path
        topic, field, index = m.groups()
        props = schemas[topic]["properties"]
        assert field in props, path
        assert (props[field]["type"] == "array") == bool(index), path
    assert schemas[layout["configById"]["RosOut!events"]["topicToRender"]]["title"] == "foxglove.Log"


def test_review_lists_every_injected_fault_at_its_sim_time(tmp_path: Path) -> None:
    frames = [100, 700, 1300]  # lateral.toml: 100 Hz, so t = 1, 7 and 13 s
    inject = f'inject=[{{kind="overrun", task="lateral_law", frames={frames}, extra_us=3000}}]'
    mcap = _run(tmp_path, LATERAL, "--set", inject)
    r = fswemu("review", str(mcap), "--json", timeout=120)
    rep = json.loads(r.stdout)
    injected = [(a["t_ns"], a["kind"]) for a in rep["anomalies"] if a["kind"] == "injected_overrun"]
    assert injected == [(k * 10_000_000, "injected_overrun") for k in frames]
    overruns = [a["t_ns"] for a in rep["anomalies"] if a["kind"] == "budget_overrun"]
    assert overruns == [k * 10_000_000 for k in frames]


def test_replay_catches_a_changed_flight_software_line_at_the_first_affected_frame(
    lateral_log: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The change: lateral_law saturates at 0.05 rad/s^2 instead of its configured 3. The first affected
    # frame is the first recorded ACCEL_CMD with |a| > 0.05: replay must name exactly that one.
    import flight_sw.apps.lateral.task as lateral_task
    from tools import replay as rp
    from tools.runlog.reader import iter_messages

    first = next(
        json.loads(d)["t_ns"]
        for _t, _lt, d in iter_messages(lateral_log, ["/can/ACCEL_CMD"])
        if max(abs(json.loads(d)["a_roll"]), abs(json.loads(d)["a_yaw"])) > 0.05
    )
    original = lateral_task.saturate
    monkeypatch.setattr(lateral_task, "saturate", lambda u, limits: original(u, (0.05, 0.05)))
    rec = rp.load_recorded(lateral_log)
    sent, _counters = rp.replay(rec)
    rep = rp.compare(rec, sent)
    d = rep["first_divergence"]
    assert not rep["bit_exact"] and d["message"] == "ACCEL_CMD"
    # /can/ACCEL_CMD is logged at delivery; the divergence is stamped with the frame's queue time
    recorded = next(f for f in rec.fsw if f.message == "ACCEL_CMD" and f.t_ns == first)
    assert d["t_ns"] == recorded.tq_ns and abs(d["replayed"]) == pytest.approx(0.05)


def test_replay_writes_a_run_mcap_that_replays_to_itself(lateral_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "whatif"
    r = fswemu("replay", str(lateral_log), "--set", "lateral_law.design=0.05", "--out", str(out))
    assert r.returncode == 1, r.stderr  # a what-if differs from the recording
    assert json.loads((out / "replay.json").read_text())["replay_log"] == str(out / "run.mcap")
    info = fswemu("info", str(out / "run.mcap"), "--json")
    topics = json.loads(info.stdout)["topics"]
    assert topics["/can/ACCEL_CMD"] == 2000 and topics["/fsw/timing"] > 0 and topics["/can/AIR_RATES"] == 2000
    # the what-if's own log is a recording of the what-if: replayed with the same change, bit-exact
    rc, rep = _replay(out / "run.mcap", "--set", "lateral_law.design=0.05")
    assert rc == 0, rep["first_divergence"]


def test_the_review_report_renders_in_headless_chromium(tmp_path: Path) -> None:
    import re
    import shutil
    import subprocess

    browser = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    if browser is None:
        pytest.skip("no Chromium on this machine (Debian: apt-get install chromium)")
    mcap = _run(tmp_path, SCEN / "all.toml", "--duration", "2",
                "--set", 'inject=[{kind="overrun", task="robot_joint", frames=[300], extra_us=3000}]')
    report = tmp_path / "review.html"
    assert fswemu("review", str(mcap), "--html", str(report)).returncode == 0
    shot = tmp_path / "review.png"
    r = subprocess.run(
        [browser, "--headless=new", "--no-sandbox", "--disable-gpu", "--enable-logging=stderr", "--v=0",
         "--window-size=1200,2000", f"--screenshot={shot}", report.as_uri()],
        capture_output=True, text=True, timeout=120,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    console = [line for line in r.stderr.splitlines() if re.search(r"CONSOLE|Uncaught", line)]
    assert console == [], console
    png = shot.read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 50_000  # a page with plots, not a blank one


@pytest.mark.parametrize("policy", ["catch_up", "skip"])
def test_a_realtime_run_with_late_frames_replays_bit_exact(tmp_path: Path, policy: str) -> None:
    # A 25 ms overrun in a 10 ms frame makes the next wake-up late: one catch-up (or one skip) decision,
    # counted once in housekeeping, and the overrun already in the recorded execution times.
    out = tmp_path / policy
    inject = 'inject=[{kind="overrun", task="lateral_law", frames=[100, 200], extra_us=25000}]'
    r = fswemu(
        "run", str(LATERAL), "--mode", "realtime", "--duration", "3", "-q", "--out", str(out),
        "--set", f'executive.lateness_policy="{policy}"', "--set", inject,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    counters = load_json(out / "summary.json")["counters"]
    assert counters["multi_slot_catchups" if policy == "catch_up" else "skip_events"] >= 2
    rc, rep = _replay(out / "run.mcap")
    assert rc == 0 and rep["bit_exact"], rep["first_divergence"]


@pytest.mark.parametrize(
    "command",
    [
        ["info", "{f}"],
        ["replay", "{f}"],
        ["budget", "{f}"],
        ["export", "{f}", "--topic", "/fsw/frame", "{d}/out.csv"],
        ["diff", "{f}", "{f}"],
        ["review", "{f}"],
        ["salvage", "{f}", "{d}/out.mcap"],
    ],
)
def test_every_log_reader_names_a_file_that_is_not_mcap_once_in_one_line(tmp_path: Path, command: list[str]) -> None:
    junk = tmp_path / "notes.mcap"
    junk.write_bytes(b"# not a log\n")
    r = fswemu(*[a.format(f=junk, d=tmp_path) for a in command])
    assert r.returncode == 2
    err = r.stderr.strip()
    last = err.splitlines()[-1]  # (a stale compiled build adds a line of its own before it)
    assert "Traceback" not in err and err.count(str(junk)) == 1
    assert last.startswith(f"fswemu {command[0]}: ") and "not an MCAP file (starts with b'# not a '" in last


@pytest.mark.parametrize(
    "command", [["info"], ["budget"], ["review"], ["replay"], ["export", "--topic", "/fsw/frame", "x.csv"]]
)
def test_an_empty_log_is_refused_by_name_not_read_as_an_empty_run(tmp_path: Path, command: list[str]) -> None:
    empty = tmp_path / "run.mcap"
    empty.write_bytes(b"")  # what a run killed as it opened its log leaves
    r = fswemu(command[0], str(empty), *command[1:])
    assert r.returncode == 2 and f"{empty}: holds no MCAP records (0 bytes): nothing was logged" in r.stderr
    r = fswemu("diff", str(empty), str(empty))
    assert r.returncode == 2 and "holds no MCAP records" in r.stderr


def test_replay_flies_the_recorded_files_not_todays(tmp_path: Path) -> None:
    import shutil

    # a project of its own: scenario, schedules and gains side by side, as a user's checkout would have them
    proj = tmp_path / "proj"
    for d in ("scenarios", "schedules", "gains"):
        shutil.copytree(REPO / d, proj / d)
    mcap = _run(tmp_path, proj / "scenarios" / "lateral.toml", "--duration", "3")
    gains = proj / "gains" / "lateral_rho_0.json"
    tuned = json.loads(gains.read_text())
    tuned["G"] = [[1.5 * g for g in row] for row in tuned["G"]]
    gains.write_text(json.dumps(tuned))  # the gains tuned after the run
    rc, rep = _replay(mcap)
    assert rc == 0 and rep["bit_exact"], rep["first_divergence"]
    # a --set that re-chooses the gains takes them from the disk: today's file, a what-if
    rc, rep = _replay(mcap, "--set", "lateral_law.design=0.0")
    assert rc == 1 and set(rep["differing_frames"]) == {"ACCEL_CMD"}
    shutil.rmtree(proj)  # the project moved away: the log still holds everything the flight software read
    rc, rep = _replay(mcap)
    assert rc == 0 and rep["bit_exact"], rep["first_divergence"]
    r = fswemu("replay", str(mcap), "--set", "lateral_law.design=0.05")
    assert r.returncode == 2 and "lateral_rho_0.05.json: gains file not found" in r.stderr


def test_a_replay_log_diffs_against_its_recording_like_a_run(lateral_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "again"
    r = fswemu("replay", str(lateral_log), "--out", str(out))
    assert r.returncode == 0, r.stdout + r.stderr
    r = fswemu("diff", str(lateral_log), str(out / "run.mcap"), "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    # the replay reports the files that flew as the run named them (not its temporary copies)
    assert d["configuration"] == [] and d["parameters"] == []
    # no runner summary in a replay's log: timing and counters are counted from the log itself
    assert d["timing"] and all(row["a"] and row["b"] for row in d["timing"].values())
    assert d["timing"]["lateral_law"]["b"]["activations"] == 2000


def test_lockstep_frames_pair_by_queue_time_then_in_order() -> None:
    from tools.replay import Frame, _pair_by_queue_time

    def rec(tq: int, seq: int) -> Frame:
        return Frame(tq + 100, tq, seq, 0x200, 0, bytes([seq]), "fsw", "ACCEL_CMD")

    recorded = [rec(0, 0), rec(10, 1), rec(40, 4)]  # nothing at 20 and 30: the controller was bus-off
    replayed = [(k, tq, 0x200, 0, b"") for k, tq in enumerate((0, 10, 20, 30, 40))]
    pairs, dropped = _pair_by_queue_time(recorded, replayed, [(20, 35)])
    assert dropped == 2 and [(a.tq_ns if a else None, b[1] if b else None) for a, b in pairs] == [
        (0, 0), (10, 10), (40, 40)
    ]
    # a what-if that moves the timing: no queue time pairs, so the frames pair in order (a queue-time
    # divergence each), not as one missing and one extra frame each
    pairs, dropped = _pair_by_queue_time(recorded, [(k, tq + 1, 0x200, 0, b"") for k, tq in enumerate((0, 10, 40))], [])
    assert dropped == 0 and [(a.tq_ns, b[1]) for a, b in pairs if a and b] == [(0, 1), (10, 11), (40, 41)]


@pytest.fixture(scope="module")
def realtime_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _run(tmp_path_factory.mktemp("rt"), LATERAL, "--mode", "realtime", "--duration", "3")


def test_replay_out_into_the_runs_own_directory_is_refused(lateral_log: Path, tmp_path: Path) -> None:
    import shutil

    run = tmp_path / "copy"
    shutil.copytree(lateral_log.parent, run)
    before = (run / "run.mcap").read_bytes()
    for out in (run, tmp_path / "link"):
        if out.name == "link":
            out.symlink_to(run)  # the same directory by another name
        r = fswemu("replay", str(run / "run.mcap"), "--out", str(out))
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and "is the log being replayed" in r.stderr
        assert (run / "run.mcap").read_bytes() == before  # the recording is untouched
        assert not (run / "replay.json").exists()
    (tmp_path / "file").write_text("x")
    r = fswemu("replay", str(lateral_log), "--out", str(tmp_path / "file"))
    assert r.returncode == 2 and "is a file, not a directory" in r.stderr


def test_replay_out_may_replace_a_replays_log_but_not_another_recording(lateral_log: Path, tmp_path: Path) -> None:
    import shutil

    other = tmp_path / "other"
    shutil.copytree(lateral_log.parent, other)
    before = (other / "run.mcap").read_bytes()
    r = fswemu("replay", str(lateral_log), "--out", str(other))
    assert r.returncode == 2 and "is a recorded run, not a replay's log" in r.stderr, r.stderr
    assert (other / "run.mcap").read_bytes() == before
    for _ in range(2):  # the second replay into the same directory replaces the first's log
        r = fswemu("replay", str(lateral_log), "--out", str(tmp_path / "rp"))
        assert r.returncode == 0, r.stderr


def test_realtime_inputs_are_fed_up_to_each_frames_last_seq_and_by_sender() -> None:
    from bus.wire import iter_frames
    from tools.replay import Frame, _packets

    def fr(seq: int, sender: str = "plant", message: str = "AIR_RATES") -> Frame:
        return Frame(seq * 10, seq * 10, seq, 0x100, 0, bytes(8), sender, message)

    # one tick's frames, then a babbling node's burst right behind them, then (its SYNC lost) the next tick's
    frames = [fr(0, message="SYNC"), fr(1), fr(2), fr(3, "15", ""), fr(4, "15", ""), fr(5), fr(6)]
    ids = {"plant": 2, "fsw": 1, "hub": 0}
    got = [[(f.seq, f.sender) for f in iter_frames(p)] for p in _packets(frames, ids)]
    # a packet per sender, each frame with the sender the hub stamped (the babbler's is 15, not the plant's)
    assert got == [[(0, 2), (1, 2), (2, 2)], [(3, 15), (4, 15)], [(5, 2), (6, 2)]]
    # realtime: a minor frame took in the frames up to seq 1, the next up to 5: packets end exactly there
    cut = [[f.seq for f in iter_frames(p)] for p in _packets(frames, ids, [1, 5])]
    assert cut == [[0, 1], [2], [3, 4], [5], [6]]


@pytest.mark.parametrize(
    "fault",
    [
        'kind="babble", at_s=1.0, duration_s=0.05',
        'kind="corrupt", at_s=1.0, duration_s=0.1, message="AIR_DATA"',
        'kind="delay", at_s=1.0, duration_s=0.1, message="AIR_RATES", delay_ms=30',
        'kind="sync_lost", at_s=1.0, duration_s=0.05',
        'kind="bus_off", at_s=1.0, duration_s=0.3, node="fsw"',
    ],
    ids=["babble", "corrupt", "delay", "sync_lost", "bus_off"],
)
def test_a_realtime_run_with_a_bus_or_sync_fault_replays_bit_exact(tmp_path: Path, fault: str) -> None:
    # Whether a packet rebuilt from the log straddles a minor frame's last_seq depends on this host's timing;
    # the unit test above pins the packet boundaries, this one the whole path on real fault runs.
    mcap = _run(tmp_path, LATERAL, "--mode", "realtime", "--duration", "3", "--set", f"inject=[{{{fault}}}]")
    rc, rep = _replay(mcap)
    assert rc == 0 and rep["bit_exact"], rep["first_divergence"]
    # bus_off: what the flight software sent while its controller was off is set aside, not a divergence
    assert (rep["replayed_while_bus_off"] > 0) == fault.startswith('kind="bus_off"')


def test_a_replay_log_keeps_the_recorded_ground_commands(
    lateral_log: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    # A ground command as a GCS session leaves it in the log (/fsw/uplink and the event the link logged):
    # the roll limit cut to 0.05 from frame 150. The replay's own log must hold both, so that it replays
    # bit-exact (the command re-applied) and a review of it still shows the command.
    from tools import replay as rp
    from tools.runlog.reader import iter_messages

    frame = 150
    change: dict[str, Any] = {"t_ns": frame * 10_000_000, "frame": frame, "action": "param_set", "name": "LAT_LIM_ROLL",
              "old": 3.0, "new": 0.05}  # fmt: skip
    text = f"LAT_LIM_ROLL: 3 -> 0.05 (ground), in force from frame {frame}"
    real = rp._load_recorded

    def with_uplink(path: Path, sets: list[str]) -> rp.Recorded:
        rec = real(path, sets)
        rec.uplink = [change]
        rec.uplink_events = [(change["t_ns"], 2, "param_set", text, "mavlink")]
        return rec

    monkeypatch.setattr(rp, "_load_recorded", with_uplink)
    out = tmp_path / "rp"
    # the recording itself flew without the change: its replay with it differs, from the frame it took hold
    assert rp.main_replay(str(lateral_log), [], str(out), True) == 1
    assert json.loads(capsys.readouterr().out)["first_divergence"]["tick"] >= frame
    log = out / "run.mcap"
    assert [json.loads(d) for _t, _l, d in iter_messages(log, ["/fsw/uplink"])] == [change]
    events = [json.loads(d) for _t, _l, d in iter_messages(log, ["/fsw/events"])]
    (ev,) = [e for e in events if e["name"] == "param_set"]
    assert ev["message"] == text and ev["file"] == "mavlink"
    assert ev["timestamp"] == {"sec": 1, "nsec": 500_000_000}
    # the replay's log replayed (a fresh process: no patch) re-applies the change and matches itself
    rc, rep = _replay(log)
    assert rc == 0 and rep["bit_exact"], rep["first_divergence"]


def test_a_realtime_log_whose_frame_records_end_first_replays_up_to_them(realtime_log: Path, tmp_path: Path) -> None:
    from tools import replay as rp

    # A crash cuts the telemetry (/fsw/frame) and the bus records (/can/frames) at different points: the
    # frames the log holds beyond the last minor-frame record were never run by the replay, and are no
    # divergence. As the log would be read had it ended there (no summary):
    rec = rp.load_recorded(realtime_log)
    rec.frames = [f for f in rec.frames if f[0] <= 90]
    rec.complete = False
    sent, _ = rp.replay(rec)
    rep = rp.compare(rec, sent)
    assert rep["bit_exact"], rep["first_divergence"]
    assert rep["frames_compared"] == rep["recorded_frames"] and 270 <= rep["recorded_frames"] < 300
    assert "the log ends mid-run: compared up to its last recorded minor frame" in rp._text(rep, "x")
    # and on the file, cut as a crash leaves it (and salvaged)
    data = realtime_log.read_bytes()
    for frac in (3, 5, 7):
        cut = tmp_path / f"cut{frac}.mcap"
        cut.write_bytes(data[: len(data) * frac // 10])
        fixed = tmp_path / f"salvaged{frac}.mcap"
        assert fswemu("salvage", str(cut), str(fixed)).returncode == 0
        for log in (cut, fixed):
            rc, rep = _replay(log)
            assert rc == 0 and rep["log_complete"] is False, (log.name, rep["first_divergence"])


def test_what_a_replay_cannot_change_is_refused_by_key(lateral_log: Path, realtime_log: Path) -> None:
    # what the plant or the hub did is in the recorded frames: a --set of it was accepted, changed nothing,
    # and the replay reported "bit-exact"
    for key, why in (
        ('inject=[{kind="drop", at_s=1, duration_s=0.2, message="AIR_RATES"}]', "a drop fault is the hub's"),
        ('inject=[{kind="stale", at_s=1, duration_s=0.2, message="AIR_RATES"}]', "a stale fault is the plant's"),
        ("aircraft.noise=false", "[aircraft] is the plant model's"),
        ('"aircraft".noise=false', "[aircraft] is the plant model's"),  # a quoted key is the same key
        ('"scenario".duration_s=1.0', "[scenario]"),
        ("robot.tip_noise_m=0", "[robot] tip_noise_m is the plant model's"),
        ("bus.bitrate=500000", "[bus] bitrate is the recording's"),
        ("bus.data_bitrate=4000000", "[bus] data_bitrate is the recording's"),
        ("mc.runs=3", "[mc] is the Monte Carlo campaign's"),
    ):
        r = fswemu("replay", str(lateral_log), "--set", key)
        err = r.stderr.strip()
        assert r.returncode == 2 and why in err and "cannot change" in err, (key, err)
        assert len(err.splitlines()) == 1 and "Traceback" not in err
    # realtime: the recorded execution times hold the run's overruns; one more is not honoured
    r = fswemu("replay", str(realtime_log), "--set", 'inject=[{kind="overrun", task="lateral_law", frames=[100]}]')
    assert r.returncode == 2 and "an overrun cannot change in a realtime replay" in r.stderr
    # what a replay does honour still works: a lockstep overrun moves the outputs, a task's key is taken
    overrun = 'inject=[{kind="overrun", task="lateral_law", frames=[100], extra_us=3000}]'
    rc, rep = _replay(lateral_log, "--set", overrun)
    first = rep["first_divergence"]
    assert rc == 1 and isinstance(first, dict) and first["tick"] == 100
    rc, rep = _replay(lateral_log, "--set", "robot.omega_hz=3")  # the robot task's key (lateral flies no robot)
    assert rc == 0


def test_a_replay_log_keeps_each_frames_sender(tmp_path: Path) -> None:
    mcap = _run(tmp_path, LATERAL, "--duration", "2", "--set", 'inject=[{kind="babble", at_s=1.0, duration_s=0.05}]')
    out = tmp_path / "rp"
    r = fswemu("replay", str(mcap), "--out", str(out))
    assert r.returncode == 0, r.stdout + r.stderr
    from collections import Counter

    from tools.runlog.reader import iter_messages

    def senders(log: Path) -> Counter[tuple[str, str]]:
        frames = (json.loads(d) for _t, _l, d in iter_messages(log, ["/can/frames"]))
        return Counter((f["sender"], f["message"]) for f in frames if f["sender"] != "fsw")

    rec, rep = senders(mcap), senders(out / "run.mcap")
    assert rec[("15", "")] == 370 and rep == rec  # the babbler's frames stay its own (node 15), not the plant's
    rc, rp_ = _replay(out / "run.mcap")
    assert rc == 0, rp_["first_divergence"]


def test_a_replay_log_keeps_what_the_link_plant_and_runner_logged(tmp_path: Path) -> None:
    # A ground session whose refusals the link logged (param_refused, command_refused), on a run with a hub
    # fault: a replay re-applies the ground's commands but has no link, no plant and no runner, so its log
    # lacked those events, and a review of it missed them. They are copied, marked, and kept by a replay of it.
    import subprocess
    import time

    pytest.importorskip("pymavlink")
    from conftest import start_fswemu, stop
    from pymavlink import mavutil
    from pymavlink.dialects.v20 import common as mav

    from tools.replay import COPIED
    from tools.runlog.reader import iter_messages

    gs = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190, dialect="common")
    port = int(gs.port.getsockname()[1])
    out = tmp_path / "run"
    drop = 'inject=[{kind="drop", at_s=1, duration_s=0.2, message="AIR_RATES"}]'
    url = f'mavlink.url="udpout:127.0.0.1:{port}"'
    proc = start_fswemu("run", str(LATERAL), "--duration", "60", "--out", str(out), "-q", "--set", url, "--set", drop)

    def wait(kind: str, **match: Any) -> Any:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            m = gs.recv_match(type=kind, blocking=True, timeout=0.5)
            if m is not None and all(getattr(m, k) == v for k, v in match.items()):
                return m
        pytest.fail(f"no {kind} from the flight software")

    try:
        wait("HEARTBEAT")
        # held (lockstep: simulation time stands still) while the refused requests go in
        gs.mav.command_long_send(1, 1, mav.MAV_CMD_DO_PAUSE_CONTINUE, 0, 0, 0, 0, 0, 0, 0, 0)
        wait("COMMAND_ACK")
        gs.mav.param_set_send(1, 1, b"LAT_LIM_YAW", 99.0, mav.MAV_PARAM_TYPE_REAL32)
        wait("PARAM_VALUE", param_id="LAT_LIM_YAW")
        gs.mav.command_long_send(1, 1, mav.MAV_CMD_DO_PAUSE_CONTINUE, 0, 7, 0, 0, 0, 0, 0, 0)  # neither 0 nor 1
        wait("COMMAND_ACK")
        gs.mav.command_long_send(1, 1, mav.MAV_CMD_DO_PAUSE_CONTINUE, 0, 1, 0, 0, 0, 0, 0, 0)
        wait("COMMAND_ACK")
        _out, err = proc.communicate(timeout=120)
    except subprocess.TimeoutExpired:
        pytest.fail("the run did not end within 120 s")
    finally:
        stop(proc)
        gs.close()
    assert proc.returncode == 0, err
    mcap = out / "run.mcap"

    def events(log: Path, topic: str) -> list[dict[str, Any]]:
        return [json.loads(d) for _t, _l, d in iter_messages(log, [topic])]

    rec = {t: events(mcap, t) for t in ("/fsw/events", "/plant/events", "/run/events")}
    assert {"param_refused", "command_refused"} <= {e["name"] for e in rec["/fsw/events"]}
    assert any(e["file"] == "hub" for e in rec["/run/events"])  # the hub's fault notice
    first = tmp_path / "rp1"
    r = fswemu("replay", str(mcap), "--out", str(first))
    assert r.returncode == 0, r.stdout + r.stderr
    again = tmp_path / "rp2"
    r = fswemu("replay", str(first / "run.mcap"), "--json", "--out", str(again))
    assert r.returncode == 0 and json.loads(r.stdout)["bit_exact"], r.stdout + r.stderr

    def key(e: dict[str, Any]) -> tuple[Any, ...]:
        return e["timestamp"]["sec"], e["timestamp"]["nsec"], e["level"], e["name"], e["file"]

    for log in (first / "run.mcap", again / "run.mcap"):
        for topic in ("/plant/events", "/run/events"):
            got = events(log, topic)
            assert sorted(map(key, got)) == sorted(map(key, rec[topic])), (log, topic)
            # marked once, a replay of a replay's log too
            assert all(e["message"].endswith(COPIED) and COPIED not in e["message"][: -len(COPIED)] for e in got)
        fsw = {e["name"]: e for e in events(log, "/fsw/events")}
        for name in ("param_refused", "command_refused", "mavlink_link", "executive_end"):
            want = next(e for e in rec["/fsw/events"] if e["name"] == name)
            assert key(fsw[name]) == key(want) and fsw[name]["message"] == want["message"] + COPIED, (log, name)
        # what the replay logs itself again is not copied as well: once each
        names = [e["name"] for e in events(log, "/fsw/events")]
        assert names.count("ground_hold") == names.count("ground_resume") == names.count("param_refused") == 1
    rep = json.loads(fswemu("review", str(again / "run.mcap"), "--json").stdout)
    assert {"param_refused", "command_refused", "injected_drop"} <= set(rep["anomaly_counts"])


def test_a_realtime_replay_log_keeps_the_recorded_injected_overrun_once(tmp_path: Path) -> None:
    # a realtime replay does not burn an injected overrun again (the recorded execution times hold it), so
    # its executive did not log it: the review of the replay's log lost the injected fault
    from tools.replay import COPIED
    from tools.runlog.reader import iter_messages

    overrun = 'inject=[{kind="overrun", task="lateral_law", frames=[100], extra_us=15000}]'
    mcap = _run(tmp_path, LATERAL, "--mode", "realtime", "--duration", "2", "--set", overrun)
    out = tmp_path / "rp"
    r = fswemu("replay", str(mcap), "--out", str(out))
    assert r.returncode == 0, r.stdout + r.stderr

    def injected(log: Path) -> list[dict[str, Any]]:
        evs = (json.loads(d) for _t, _l, d in iter_messages(log, ["/fsw/events"]))
        return [e for e in evs if e["name"] == "injected_overrun"]

    (want,) = injected(mcap)
    (got,) = injected(out / "run.mcap")
    assert got["message"] == want["message"] + COPIED
    assert (got["timestamp"], got["file"]) == (want["timestamp"], want["file"]) and got["file"] == "lateral_law"


def test_a_replay_with_no_recorded_frame_to_compare_is_not_bit_exact(
    lateral_log: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    # A salvaged log whose bus records were lost with a torn chunk holds the plant's first frames but none of
    # the flight software's: "bit-exact: 0 flight-software frames compared", exit 0, confirmed nothing.
    from tools import replay as rp

    real = rp._load_recorded

    def cut(path: Path, sets: list[str]) -> rp.Recorded:
        rec = real(path, sets)
        rec.fsw = []
        rec.complete = False
        return rec

    monkeypatch.setattr(rp, "_load_recorded", cut)
    assert rp.main_replay(str(lateral_log), [], None, True) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    err = captured.err.strip()
    assert len(err.splitlines()) == 1 and err.startswith(f"fswemu replay: {lateral_log}: nothing to compare: ")
    assert "(the log ends mid-run)" in err
