"""Timing-budget verification: all.toml, fswemu budget, limits and JUnit, target-CPU emulation, the test helper."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from conftest import REPO, fswemu

from bus.catalogue import load_catalogue
from bus.schema import ConfigError
from tools.budget import BudgetError, load_limits
from tools.inproc import run_inprocess
from tools.scenario import load_scenario, scenario_catalogue
from tools.testing import Run, run_scenario

ALL = REPO / "scenarios" / "all.toml"
TASKS = {"robot_joint", "lateral_law", "attitude_ref", "guidance", "housekeeping", "mavlink"}


@pytest.fixture(scope="module")
def all_run(tmp_path_factory: pytest.TempPathFactory) -> Run:
    # The run: every app in one executive, 60 s in lockstep, the real processes.
    return run_scenario(ALL, out=tmp_path_factory.mktemp("all") / "run", duration_s=60, timeout_s=400)


def test_all_toml_runs_every_app_and_the_default_limits_pass(all_run: Run, tmp_path: Path) -> None:
    s = all_run.summary
    assert s["status"] == "ok" and s["sim_time_s"] == pytest.approx(60.0)
    assert set(s["tasks"]) == TASKS
    assert {"aircraft", "launch_vehicle", "robot"} <= set(s["results"])
    junit = tmp_path / "budget.xml"
    r = fswemu("budget", str(all_run.mcap), "--junit", str(junit), "--json", timeout=120)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr
    rep = json.loads(r.stdout)
    assert set(rep["tasks"]) == TASKS and rep["passed"]
    for t in rep["tasks"].values():
        assert t["activations"] > 0 and {"p99", "p99_9", "max"} <= set(t["cpu_us"])
    suite = ET.parse(junit).getroot()
    assert suite.get("failures") == "0" and int(suite.get("tests", "0")) >= len(TASKS)


def test_measured_bus_latency_and_load_are_within_the_analysis(all_run: Run) -> None:
    from tools.bus_analyze import analyze_scenario

    sc = load_scenario(ALL, ["scenario.duration_s=60"])
    ana = analyze_scenario(sc.resolved, scenario_catalogue(sc.resolved))
    measured = all_run.summary["bus"]
    for name, m in measured["messages"].items():
        assert m["latency_us"]["max"] <= ana["messages"][name]["wcrt_us"], name
    assert measured["load_pct"] == pytest.approx(ana["load_pct"], rel=0.02)


def test_a_limit_tighter_than_reality_fails_and_junit_names_the_task(all_run: Run, tmp_path: Path) -> None:
    p99 = all_run.task("robot_joint")["cpu_us"]["p99"]
    limits = tmp_path / "limits.toml"
    limits.write_text(f"[tasks.robot_joint]\np99_us = {p99 / 2}\n\n[tasks.guidance]\nmargin_pct = 10\n")
    junit = tmp_path / "budget.xml"
    r = fswemu("budget", str(all_run.mcap), "--limits", str(limits), "--junit", str(junit), timeout=120)
    assert r.returncode == 1, r.stdout[-3000:] + r.stderr
    assert "robot_joint: p99_us" in r.stdout
    failing = [
        c.get("name") for c in ET.parse(junit).getroot().iter("testcase") if c.find("failure") is not None
    ]
    assert failing == ["task.robot_joint.p99_us"]


def test_budget_pngs_and_bad_limits(all_run: Run, tmp_path: Path) -> None:
    r = fswemu("budget", str(all_run.mcap), "--png", str(tmp_path / "png"), timeout=120)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "png" / "utilisation_per_slot.png").stat().st_size > 10_000
    assert (tmp_path / "png" / "execution_time_histograms.png").stat().st_size > 10_000
    bad = tmp_path / "bad.toml"
    bad.write_text("[tasks.robot_joint]\np95_us = 3\n")
    r = fswemu("budget", str(all_run.mcap), "--limits", str(bad))
    assert r.returncode == 2 and "p95_us: unknown limit" in r.stderr


def test_the_user_helper_asserts_on_timing(all_run: Run) -> None:
    # on this host: p99 within the budgets (its rare spikes are the host's: docs/budget.md)
    all_run.assert_budget("robot_joint", p99_us=300)
    all_run.assert_budget("guidance", p99_us=1400)
    with pytest.raises(AssertionError, match=r"robot_joint .*p99"):
        all_run.assert_budget("robot_joint", p99_us=0.001)
    with pytest.raises(AssertionError, match="no task 'nope'"):
        all_run.assert_budget("nope", p99_us=1)


def test_limits_file_errors_name_the_file_and_key(tmp_path: Path) -> None:
    p = tmp_path / "l.toml"
    p.write_text("[task.x]\n")
    with pytest.raises(BudgetError, match=r"l\.toml: unknown table \[task\]"):
        load_limits(p, {"x"}, set())
    p.write_text("[tasks.ghost]\nmax_us = 1\n")
    with pytest.raises(BudgetError, match=r"\[tasks\.ghost\]: no such task"):
        load_limits(p, {"x"}, set())
    p.write_text("[messages.SYNC]\nlatency_us = -1\n")
    with pytest.raises(BudgetError, match="non-negative"):
        load_limits(p, set(), {"SYNC"})


# -- target-CPU emulation -------------------------------------------------------------------------------


def _counts(sets: list[str]) -> dict[str, int]:
    sc = load_scenario(ALL, ["scenario.duration_s=10", *sets])
    r = run_inprocess(sc.resolved, scenario_catalogue(sc.resolved))
    keys = ("target_budget_overruns", "target_frame_overruns", "skipped_slots", "skipped_activations")
    return {k: r.counters[k] for k in keys}


@pytest.fixture(scope="module")
def scaled() -> dict[float, dict[str, int]]:
    # all.toml never gives frames up (skip_after_slots), so every activation runs at every K
    return {k: _counts([f"executive.cpu_scale={k}"]) for k in (1, 5, 20, 50)}


def test_emulated_overruns_are_reproducible(scaled: dict[float, dict[str, int]]) -> None:
    again = _counts(["executive.cpu_scale=20"])
    assert again == scaled[20]
    # at K = 20 every activation of the tasks whose 20x cost exceeds the budget overruns, and no other: robot_joint
    # (500 Hz), lateral_law (100), attitude_ref (25), mavlink (10), housekeeping (1) over 10 s; guidance fits
    assert scaled[20]["target_budget_overruns"] == 10 * (500 + 100 + 25 + 10 + 1)


def test_emulated_overruns_never_fall_as_the_computer_slows(scaled: dict[float, dict[str, int]]) -> None:
    ks = sorted(scaled)
    for key in ("target_budget_overruns", "target_frame_overruns"):
        values = [scaled[k][key] for k in ks]
        assert values == sorted(values), (key, values)
    assert scaled[1]["target_budget_overruns"] == 0 and scaled[50]["target_frame_overruns"] > 0


def test_with_skipping_the_missed_activations_never_fall() -> None:
    # The default lateness policy gives frames up when far behind: a skipped frame runs nothing and so
    # overruns nothing; overruns + skipped activations is what grows with K.
    runs = {k: _counts([f"executive.cpu_scale={k}", "executive.skip_after_slots=0"]) for k in (20, 50)}
    assert runs[50]["skipped_slots"] > 0
    missed = [runs[k]["target_budget_overruns"] + runs[k]["skipped_activations"] for k in (20, 50)]
    assert missed == sorted(missed)


def test_cpu_scale_needs_a_cost_model_and_lockstep() -> None:
    with pytest.raises(ConfigError, match="cost_us"):
        from flight_sw.config import build_flight_software

        sc = load_scenario(REPO / "scenarios" / "lateral.toml", ["executive.cpu_scale=5"])
        build_flight_software(sc.resolved, load_catalogue(sc.resolved["bus"]["dbc"]))


def test_summary_reports_the_emulation(tmp_path: Path) -> None:
    run = run_scenario(ALL, out=tmp_path / "run", duration_s=2, sets=["executive.cpu_scale=5"], timeout_s=120)
    assert run.summary["executive"]["cpu_scale"] == 5.0 and run.summary["executive"]["cost_model"] == "table"
    assert run.budget["emulated"] and run.budget["clock"] == "target"
    # the table's robot_joint cost (60 µs) x 5
    assert run.task("robot_joint")["target_us"]["max"] == pytest.approx(300.0)


# -- the verdict reads the log, and a crashed or failed run does not pass -------------------------------


def _lateral_budget(tmp_path: Path, scenario: Path, *sets: str) -> tuple[Path, dict[str, object]]:
    out = tmp_path / "run"
    args = [a for s in sets for a in ("--set", s)]
    r = fswemu("run", str(scenario), "--out", str(out), "--duration", "2", "-q", *args, timeout=120)
    assert r.returncode in (0, 1), r.stderr
    return out / "run.mcap", load_json_of(out / "summary.json")


def load_json_of(p: Path) -> dict[str, object]:
    return json.loads(p.read_text())


def _budget(mcap: Path, *args: str) -> tuple[int, dict[str, object]]:
    r = fswemu("budget", str(mcap), "--json", *args, timeout=120)
    assert r.returncode in (0, 1), r.stderr
    return r.returncode, json.loads(r.stdout)


def test_the_message_analysis_uses_the_logged_schedule_not_the_disk(tmp_path: Path) -> None:
    import shutil

    proj = tmp_path / "proj"
    for d in ("scenarios", "schedules", "gains"):
        shutil.copytree(REPO / d, proj / d)
    mcap, _ = _lateral_budget(tmp_path, proj / "scenarios" / "lateral.toml")
    rc, before = _budget(mcap)
    shutil.rmtree(proj)  # the project moved on: the log holds the schedule, gains and catalogue
    rc2, after = _budget(mcap)
    assert rc == rc2 == 0 and after["message_analysis_error"] is None
    wcrt = {n: m["wcrt_us"] for n, m in after["messages"].items()}  # type: ignore[attr-defined]
    assert wcrt == {n: m["wcrt_us"] for n, m in before["messages"].items()}  # type: ignore[attr-defined]
    assert all(v is not None for v in wcrt.values()) and len(wcrt) >= 5


def test_a_crashed_or_failed_run_fails_the_verdict(tmp_path: Path) -> None:
    mcap, s = _lateral_budget(tmp_path, REPO / "scenarios" / "lateral.toml", 'inject=[{kind="plant_crash", at_s=1.0}]')
    assert s["status"] == "failed"
    rc, rep = _budget(mcap)
    failed = [(v["kind"], v["name"], v["limit"]) for v in rep["verdicts"] if not v["passed"]]  # type: ignore[attr-defined]
    assert rc == 1 and failed == [("run", "status", "ok")]
    cut = tmp_path / "cut.mcap"
    data = mcap.read_bytes()
    cut.write_bytes(data[: len(data) * 6 // 10])  # the runner itself died: no summary, no footer
    r = fswemu("budget", str(cut), timeout=120)
    assert r.returncode == 1 and "UNFINISHED log" in r.stdout
    assert "run log: the log is unfinished (the run crashed)" in r.stdout


def test_an_overloaded_bus_is_a_warning_of_the_run_and_a_failed_verdict(tmp_path: Path) -> None:
    # 50 kbit/s cannot carry lateral.toml's traffic (~190 %): the run ends, but neither it nor the gate is silent
    out = tmp_path / "run"
    r = fswemu("run", str(REPO / "scenarios" / "lateral.toml"), "--out", str(out), "--duration", "2", "-q",
               "--set", "bus.bitrate=50000", timeout=120)
    assert r.returncode == 0, r.stderr
    s = load_json_of(out / "summary.json")
    (warning,) = s["warnings"]  # type: ignore[misc]
    assert warning.startswith("bus load 18") and "cannot carry this traffic at 50000 bit/s" in warning
    assert f"fswemu run: warning: {warning}" in r.stderr
    info = json.loads(fswemu("info", str(out / "run.mcap"), "--json").stdout)
    assert info["run_warnings"] == [warning]
    rc, rep = _budget(out / "run.mcap")
    bus = [v for v in rep["verdicts"] if v["kind"] == "bus"]  # type: ignore[attr-defined]
    assert rc == 1 and [(v["name"], v["limit"], v["bound"], v["source"], v["passed"]) for v in bus] == [
        ("load", "load_pct", 100.0, "bus capacity", False)
    ]
    limits = tmp_path / "l.toml"
    limits.write_text("[bus]\nload_pct = 500\n")
    _rc, rep = _budget(out / "run.mcap", "--limits", str(limits))
    bus = [v for v in rep["verdicts"] if v["kind"] == "bus"]  # type: ignore[attr-defined]
    assert [(v["bound"], v["source"], v["passed"]) for v in bus] == [(500.0, "limits file", True)]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("tasks = 5\n", "tasks = 5 must be a table"),
        ('messages = "x"\n', "messages = 'x' must be a table"),
        ("[frame]\nlate_us = -3\n", "[frame] late_us = -3 must be a non-negative number"),
        ("[frame]\njitter = 1\n", "the limits are utilisation_pct and late_us"),
        ("[bus]\nload = 1\n", "[bus]: the one limit is load_pct"),
        ("[bus]\nload_pct = -1\n", "[bus] load_pct = -1 must be a non-negative number"),
    ],
)
def test_a_malformed_limits_file_is_bad_input(tmp_path: Path, text: str, message: str) -> None:
    p = tmp_path / "l.toml"
    p.write_text(text)
    with pytest.raises(BudgetError) as exc:
        load_limits(p, {"x"}, {"SYNC"})
    assert message in str(exc.value) and "l.toml" in str(exc.value)


def test_rate_group_slips_count_every_phase_and_realtime_jitter_is_no_slip() -> None:
    import numpy as np

    from tools.budget import RunData, TaskData, _rate_groups, late_tolerance_us

    # a 1 Hz group of two tasks at different slots of a 2 ms minor frame (guidance at 2, housekeeping at 3)
    tasks = {"g": TaskData(releases=[2, 502, 1002]), "h": TaskData(releases=[3, 503, 1003])}
    frames = np.arange(1500)
    skipped = np.isin(frames, [502, 503, 777])
    lateness = np.full(1500, 3.0)  # a realtime host wakes every frame a few µs late
    lateness[1002] = 900.0  # and one frame truly late
    run = RunData(
        path=Path("x.mcap"),
        meta={"fsw": {"task_periods_ns": json.dumps({"g": 10**9, "h": 10**9})}},
        schedule={},
        resolved=None,
        period_us=2000.0,
        slots=500,
        cost_model="ideal",
        cpu_scale=1.0,
        overrun_clock="wall",
        tasks=tasks,
        frame=frames,
        util_wall=np.zeros(1500),
        util_cpu=np.zeros(1500),
        util_target=np.zeros(1500),
        lateness_us=lateness,
        skipped=skipped,
        bus={},
        complete=True,
        mode="realtime",
    )
    tol = late_tolerance_us(run, {})
    assert tol == 200.0  # 10 % of the minor frame
    g = _rate_groups(run, tol)["1 Hz"]
    assert g["skipped_releases"] == 2 and g["late_releases"] == 1 and g["slips"] == 3
    strict = _rate_groups(run, late_tolerance_us(run, {"frame": {"late_us": 1.0}}))["1 Hz"]
    assert strict["late_releases"] == 4  # 6 releases, 2 of them skipped


def test_a_skip_decided_near_the_end_gives_up_only_frames_that_exist() -> None:
    # 50x slower: the cFS-style skip (half a major frame behind) fires near the end as well, and must not
    # count frames past the run's last one (it did: 1004 skipped + 1543 run of 2500)
    sc = load_scenario(ALL, ["scenario.duration_s=5", "executive.cpu_scale=50", "executive.skip_after_slots=0"])
    r = run_inprocess(sc.resolved, scenario_catalogue(sc.resolved))
    c = r.counters
    assert c["skip_events"] >= 2 and c["skipped_slots"] > 0
    assert c["slots_processed"] + c["skipped_slots"] == sc.resolved["run"]["n_ticks"] == 2500


# -- honest verdicts: what the onboard clock shows, what the analysis cannot bound, what never ran ----------


def _synthetic_run(tasks: dict[str, object], n: int = 300, **kw: object) -> object:
    """A lockstep run of an ideal computer with these tasks (no scenario: no message analysis)."""
    import numpy as np

    from tools.budget import RunData

    fields: dict[str, object] = {
        "path": Path("x.mcap"),
        "meta": {},
        "schedule": {},
        "resolved": None,
        "period_us": 10_000.0,
        "slots": 100,
        "cost_model": "ideal",
        "cpu_scale": 1.0,
        "overrun_clock": "cpu",
        "tasks": tasks,
        "frame": np.arange(n),
        "util_wall": np.zeros(n),
        "util_cpu": np.zeros(n),
        "util_target": np.zeros(n),
        "lateness_us": np.zeros(n),
        "skipped": np.zeros(n, dtype=bool),
        "bus": {},
        "complete": True,
        "run_status": "ok",
    }
    fields.update(kw)
    return RunData(**fields)  # type: ignore[arg-type]


def _failed(rep: dict[str, object]) -> list[tuple[str, str, str]]:
    return [(v["kind"], v["name"], v["limit"]) for v in rep["verdicts"] if not v["passed"]]  # type: ignore[attr-defined]


def test_an_injected_overrun_skip_or_safe_mode_fails_the_default_gate(tmp_path: Path) -> None:
    # One 5 ms overrun in 300 activations of the ideal computer hides below the p99 of this host's clock; the
    # onboard clock (deterministic in lockstep) shows it. It passed: "18 of 18 pass".
    mcap, s = _lateral_budget(
        tmp_path, REPO / "scenarios" / "lateral.toml",
        'inject=[{kind="overrun", task="lateral_law", frames=[100], extra_us=5000}]',
    )
    assert s["counters"]["target_budget_overruns"] == 1  # type: ignore[index]
    rc, rep = _budget(mcap)
    assert rc == 1 and _failed(rep) == [("task", "lateral_law", "target_overruns")]
    # 35 ms in a 10 ms frame with the safe-mode policy: frames skipped, safe mode latched
    (tmp_path / "run").rename(tmp_path / "first")
    mcap, s = _lateral_budget(
        tmp_path, REPO / "scenarios" / "lateral.toml", "executive.lateness_policy=safe_mode",
        'inject=[{kind="overrun", task="lateral_law", frames=[100], extra_us=35000}]',
    )
    assert s["counters"]["safe_mode_entries"] == 1 and s["counters"]["skipped_slots"] > 0  # type: ignore[index]
    rc, rep = _budget(mcap)
    failed = _failed(rep)
    assert rc == 1 and {
        ("task", "lateral_law", "target_overruns"),
        ("frame", "minor frame", "target_utilisation_pct"),
        ("frame", "minor frame", "skipped"),
        ("frame", "minor frame", "safe_mode"),
    } <= set(failed)


def test_a_missed_deadline_fails_and_a_limits_file_may_allow_it() -> None:
    from tools.budget import TaskData, report

    g = TaskData(frame=[0, 100], releases=[0, 100], wall=[5.0, 5.0], cpu=[5.0, 5.0], target=[0.0, 0.0],
                 budget_us=8000.0, budgets=[8000.0, 8000.0], deadline_misses=1)
    run = _synthetic_run({"guidance": g})
    rep = report(run, {})  # type: ignore[arg-type]
    assert not rep["passed"] and _failed(rep) == [("task", "guidance", "deadline_misses")]
    allowed = report(run, {"tasks": {"guidance": {"deadline_misses": 1.0}}})  # type: ignore[arg-type]
    assert allowed["passed"]
    # in realtime the onboard computer is this host: reported, not a verdict
    rt = _synthetic_run({"guidance": g}, mode="realtime", overrun_clock="wall")
    assert report(rt, {})["passed"]  # type: ignore[arg-type]


def test_each_activation_is_checked_against_its_own_budget() -> None:
    from tools.budget import TaskData, _text, junit_xml, report

    # lateral_law in two activities (slot 0 at 5 µs, every frame at 1000 µs): the first record's budget was
    # taken for all, 237 "overruns" where the executive counted 3
    n = 300
    budgets = [5.0 if k % 100 == 0 else 1000.0 for k in range(n)]
    td = TaskData(frame=list(range(n)), releases=list(range(n)), wall=[20.0] * n, cpu=[20.0] * n,
                  target=[0.0] * n, budget_us=5.0, budgets=budgets)
    rep = report(_synthetic_run({"lateral_law": td}), {})  # type: ignore[arg-type]
    t = rep["tasks"]["lateral_law"]
    assert t["overruns"] == 3 and t["budget_range_us"] == [5.0, 1000.0] and t["margin_us"] == -15.0
    assert _failed(rep) == [("task", "lateral_law (budget 5 µs)", "p99_us")]
    assert {v["name"] for v in rep["verdicts"] if v["kind"] == "task" and v["passed"]} >= {
        "lateral_law (budget 1000 µs)"
    }
    assert "lateral_law 5-1000 µs" in _text(rep) and 'name="task.lateral_law (budget 5 µs).p99_us"' in junit_xml(rep)


def test_a_task_that_never_ran_is_not_checked_rather_than_failed() -> None:
    from tools.budget import TaskData, _text, junit_xml, report

    ran = TaskData(frame=[0, 1], releases=[0, 1], wall=[9.0, 9.0], cpu=[9.0, 9.0], target=[0.0, 0.0],
                   budget_us=1000.0, budgets=[1000.0, 1000.0])
    rep = report(_synthetic_run({"lateral_law": ran, "housekeeping": TaskData(budget_us=1000.0)}), {})  # type: ignore[arg-type]
    assert rep["passed"]  # it failed: "task housekeeping: p99_us = None not <= 1000.0"
    skipped = [(v["name"], v["limit"], v["reason"]) for v in rep["not_checked"]]
    assert ("housekeeping", "p99_us", "no activations in the run") in skipped
    assert rep["tasks"]["housekeeping"]["margin_us"] is None
    text = _text(rep)
    assert "housekeeping" in text and "no activations in the run" in text and "not checked" in text
    xml = ET.fromstring(junit_xml(rep))
    assert xml.get("skipped") == str(len(skipped)) and len(xml.findall("testcase/skipped")) == len(skipped)


def test_releases_in_skipped_frames_are_releases() -> None:
    import numpy as np

    from tools.budget import TaskData, _rate_groups

    # a 500 Hz task at every 2 ms frame: the log has no activation in a skipped frame, which is still a release
    frames = np.arange(1000)
    skipped = (frames >= 500) & (frames < 750)
    td = TaskData(releases=[int(f) for f in frames[~skipped]])
    run = _synthetic_run({"robot_joint": td}, n=1000, period_us=2000.0, skipped=skipped,
                         meta={"fsw": {"task_periods_ns": json.dumps({"robot_joint": 2_000_000})}})
    g = _rate_groups(run)["500 Hz"]  # type: ignore[arg-type]
    assert g["skipped_releases"] == 250 and g["releases"] == 1000 and g["slips"] <= g["releases"]


def test_realtime_messages_are_not_checked_against_the_analysis_but_limits_apply(tmp_path: Path) -> None:
    # In realtime the hub times packets in arrival order: SYNC waited behind the software's outputs (714 µs
    # against a WCRT of 270) and failed the gate at 9.5 % bus load.
    out = tmp_path / "rt"
    r = fswemu("run", str(REPO / "scenarios" / "lateral.toml"), "--mode", "realtime", "--duration", "1",
               "--out", str(out), "-q", timeout=120)
    assert r.returncode == 0, r.stderr
    limits = tmp_path / "l.toml"
    limits.write_text("[messages.SYNC]\nlatency_us = 0.5\n")
    junit = tmp_path / "b.xml"
    _rc, rep = _budget(out / "run.mcap", "--limits", str(limits), "--junit", str(junit))
    msgs = [v for v in rep["verdicts"] if v["kind"] == "message"]  # type: ignore[attr-defined]
    assert [(v["name"], v["source"], v["passed"]) for v in msgs] == [("SYNC", "limits file", False)]
    skipped = {v["name"]: v for v in rep["not_checked"] if v["kind"] == "message"}  # type: ignore[attr-defined]
    assert "SYNC" not in skipped and {"AIR_DATA", "ACCEL_CMD", "FRAME_DONE"} <= set(skipped)
    assert all("realtime" in v["reason"] and v["source"] == "analysed WCRT" for v in skipped.values())
    cases = {c.get("name"): c for c in ET.parse(junit).getroot().iter("testcase")}
    assert cases["message.AIR_DATA.latency_us"].find("skipped") is not None
    assert cases["message.SYNC.latency_us"].find("failure") is not None


def test_bad_limits_files_and_damaged_logs_are_one_line_exit_2(tmp_path: Path) -> None:
    mcap, _ = _lateral_budget(tmp_path, REPO / "scenarios" / "lateral.toml")
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\xff\xfe")
    for bad, words in ((binary, "not a UTF-8 text file"), (tmp_path, "cannot read the limits file")):
        r = fswemu("budget", str(mcap), "--limits", str(bad))
        assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
        assert str(bad) in r.stderr and words in r.stderr and "Traceback" not in r.stderr
    # one byte flipped inside a chunk: CorruptLogError was a traceback, exit 1
    from mcap.reader import make_reader

    with mcap.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    timing = next(c.id for c in summary.channels.values() if c.topic == "/fsw/timing")
    chunk = next(ci for ci in summary.chunk_indexes if timing in ci.message_index_offsets)
    data = bytearray(mcap.read_bytes())
    data[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0xFF  # in the compressed records budget reads
    flipped = tmp_path / "flipped.mcap"
    flipped.write_bytes(bytes(data))
    r = fswemu("budget", str(flipped))
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "flipped.mcap: damaged log" in r.stderr


def test_run_scenario_takes_relative_paths_from_the_callers_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import shutil

    for d in ("scenarios", "schedules", "gains"):
        shutil.copytree(REPO / d, tmp_path / "proj" / d)
    monkeypatch.chdir(tmp_path)
    # both relative to here, not to the repository where the run starts
    run = run_scenario("proj/scenarios/lateral.toml", out="rel", duration_s=0.5, timeout_s=120)
    assert run.out == tmp_path / "rel" and (tmp_path / "rel" / "run.mcap").is_file()
    assert run.summary["status"] == "ok" and run.budget["passed"]


def test_an_unfinished_log_with_a_message_limit_is_unfinished_not_bad_input(tmp_path: Path) -> None:
    mcap, _ = _lateral_budget(tmp_path, REPO / "scenarios" / "lateral.toml")
    cut = tmp_path / "cut.mcap"
    data = mcap.read_bytes()
    cut.write_bytes(data[: len(data) * 6 // 10])  # the runner died: no summary, so no measured message
    limits = tmp_path / "l.toml"
    limits.write_text("[messages.SYNC]\nlatency_us = 500\n")
    # exit 2 it was: "no such message on the bus of this run"
    r = fswemu("budget", str(cut), "--limits", str(limits), timeout=120)
    assert r.returncode == 1 and "run log: the log is unfinished" in r.stdout, r.stderr
    assert "not checked: message SYNC: latency_us (limits file): no latency measured: the log is unfinished" in r.stdout
    # the catalogue the run flew still refuses a name that is not in it
    limits.write_text("[messages.SYNK]\nlatency_us = 500\n")
    r = fswemu("budget", str(cut), "--limits", str(limits), timeout=120)
    assert r.returncode == 2 and "[messages.SYNK]: no such message" in r.stderr


def test_the_measured_cost_model_gets_no_onboard_default_gate(tmp_path: Path) -> None:
    # measured scales this host's CPU time: its 'onboard' clock carries host noise, so the deterministic
    # defaults (target overruns, deadline misses, skipped frames, safe mode) would fail on noise
    mcap, _s = _lateral_budget(tmp_path, REPO / "scenarios" / "lateral.toml", "executive.cost_model=measured")
    _rc, rep = _budget(mcap)
    sources = {v["source"] for v in rep["verdicts"]}  # type: ignore[attr-defined]
    assert sources and not any("onboard computer" in s for s in sources)


def test_budget_and_summary_json_give_a_changed_budget_the_same_answer() -> None:
    # A BUD_* PARAM_SET in mid-run (300 -> 5000 -> 1000 µs), then a safe-mode-skipped activation: `fswemu budget`
    # said budget_us 5000 (the largest), summary.json 1000 (the last): two answers for one run.
    from bus.telemetry import ACT_SAFE_SKIPPED
    from tools.budget import TaskData, add_timing_record, report
    from tools.runstats import RunStats

    recs = [(300.0, False)] * 3 + [(5000.0, False)] * 3 + [(1000.0, False)] * 3 + [(1000.0, True)]
    tasks: dict[str, TaskData] = {}
    stats = RunStats()
    for k, (b, skipped) in enumerate(recs):
        add_timing_record(tasks, {"task": "lateral_law", "frame": k, "budget_us": b, "safe_mode_skipped": skipped,
                                  "exec_wall_us": 50.0, "exec_cpu_us": 50.0, "exec_target_us": 0.0})
        stats.add_activation("lateral_law", 50_000, 50_000, round(b * 1000), ACT_SAFE_SKIPPED if skipped else 0)
    t = report(_synthetic_run(dict(tasks), n=len(recs)), {})["tasks"]["lateral_law"]  # type: ignore[arg-type]
    s = stats.summary()["tasks"]["lateral_law"]
    assert t["budget_us"] == s["budget_us"] == 5000.0  # the largest, in both
    assert t["budget_range_us"] == s["budget_range_us"] == [300.0, 5000.0]
    assert t["budget_last_us"] == s["budget_last_us"] == 1000.0  # in force at the end
    assert [g["budget_us"] for g in t["per_budget"]] == [300.0, 1000.0, 5000.0]


def test_a_log_without_frame_records_leaves_the_frame_limits_unchecked() -> None:
    # It failed "frame minor frame: utilisation_pct (p99) = None not <= 100.0" and passed "skipped = 0" of 0 frames.
    from tools.budget import TaskData, _text, report

    rep = report(_synthetic_run({"law": TaskData(budget_us=5.0)}, n=0), {})  # type: ignore[arg-type]
    assert rep["passed"] and not [v for v in rep["verdicts"] if v["kind"] == "frame"]
    frame = {v["limit"]: v["reason"] for v in rep["not_checked"] if v["kind"] == "frame"}
    assert set(frame) == {"utilisation_pct (p99)", "skipped", "safe_mode"}
    assert all("no minor-frame records" in r for r in frame.values())
    assert "not checked: frame minor frame: utilisation_pct (p99) (schedule): no minor-frame records" in _text(rep)


def test_a_margin_limit_on_a_task_with_a_zero_budget_is_not_checked_not_failed_on_none() -> None:
    from tools.budget import TaskData, report

    n = 300
    td = TaskData(frame=list(range(n)), releases=list(range(n)), wall=[20.0] * n, cpu=[20.0] * n,
                  target=[0.0] * n, budget_us=0.0, budgets=[0.0] * n)
    rep = report(_synthetic_run({"hk": td}), {"tasks": {"hk": {"margin_pct": 10.0}}})  # type: ignore[arg-type]
    assert not [v for v in rep["verdicts"] if v["limit"] == "margin_pct"]  # type: ignore[index]
    (v,) = [v for v in rep["not_checked"] if v["limit"] == "margin_pct"]  # type: ignore[index]
    assert v["name"] == "hk" and v["reason"] == "its budget is 0 µs"
