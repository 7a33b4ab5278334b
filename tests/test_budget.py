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
