"""The flexible robot in the loop: joint drives, the robot_joint task, the shaped SIL runs, the table and the CLI."""

from __future__ import annotations

import json
import math
from itertools import pairwise
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import REPO, fswemu

from bus.catalogue import load_catalogue
from bus.schema import ConfigError
from flight_sw.apps.robot.kinematics import joint_command, rigid_bias, rigid_mass_matrix
from flight_sw.apps.robot.task import SECTION as TASK_SECTION
from flight_sw.apps.robot.task import RobotJointTask
from flight_sw.executive.task import TaskContext
from sim_plant.robot.dynamics import ACTUATED, N_JOINTS
from sim_plant.robot.model import Drive
from tools.inproc import run_inprocess
from tools.robot_report import Trace, _run_case, metrics, robot_path
from tools.scenario import load_scenario

ROBOT = REPO / "scenarios" / "robot.toml"
I1, I2 = ACTUATED


def _q(q1: float, q2: float) -> list[float]:
    q = [0.0] * N_JOINTS
    q[I1], q[I2] = q1, q2
    return q


# -- the joint drives ------------------------------------------------------------------------------


def test_drive_is_off_until_enabled_and_set_points_act_from_the_next_sync() -> None:
    d = Drive((40.0, 10.0), watchdog_ns=20_000_000)
    q, qd = _q(0.1, 2.0), [0.0] * N_JOINTS
    d.receive("ROBOT_QREF", (0.2, 2.1, 0), 1_000_000)
    assert d.torque(0.001, q, qd) == (0.0, 0.0)  # off, and nothing latched yet
    d.receive("ROBOT_QDREF", (0.0, 0.0, 0), 1_000_000)
    d.receive("ROBOT_TFF", (0.5, -0.25, 0), 1_000_000)
    d.receive("ROBOT_GAINS", (2.0, 0.5, 0.4, 1, 0, 0), 1_000_000)
    d.receive("ROBOT_DRIVE", (10.0, 0.5, 0, 0, 0), 1_000_000)
    assert d.torque(0.0015, q, qd) == (0.0, 0.0)  # received, but the drive latches on the SYNC
    d.latch(2_000_000, (0.1, 2.0))
    # T = T_ff + Mg [w^2 e + 2 zeta w e'] with e = (0.1, 0.1): a = (10, 10)
    t1, t2 = d.torque(0.002, q, qd)
    assert t1 == pytest.approx(0.5 + 2.0 * 10.0 + 0.5 * 10.0)
    assert t2 == pytest.approx(-0.25 + 0.5 * 10.0 + 0.4 * 10.0)


def test_drive_ramps_the_reference_limits_torque_and_holds_on_watchdog() -> None:
    d = Drive((1.0, 10.0), watchdog_ns=20_000_000)
    for msg, vals in (
        ("ROBOT_QREF", (0.0, 1.0, 0)),
        ("ROBOT_QDREF", (0.5, 0.0, 0)),
        ("ROBOT_GAINS", (1.0, 0.0, 1.0, 1, 0, 0)),
        ("ROBOT_DRIVE", (10.0, 0.0, 0, 0, 0)),
    ):
        d.receive(msg, vals, 0)
    d.latch(0, (0.0, 1.0))
    assert d.reference(0.004) == pytest.approx((0.002, 1.0))  # first-order hold between set points
    # a large error: joint 1 limited to 1 N m, joint 2 (limit 10) not
    t1, t2 = d.torque(0.0, _q(-1.0, 0.95), [0.0] * N_JOINTS)
    assert t1 == 1.0 and t2 == pytest.approx(100.0 * 0.05)
    d.latch(10_000_000, (0.0, 1.0))  # no new set point, within the watchdog
    assert not d.holding
    d.latch(22_000_000, (0.0, 1.0))
    assert d.holding and d.watchdog_trips == 1
    assert d.reference(0.5) == pytest.approx((0.5 * 0.022, 1.0))  # frozen where the ramp was, no rate
    assert d.qdc == (0.0, 0.0) and d.tff == (0.0, 0.0)


# -- the task ---------------------------------------------------------------------------------------


def _task(**over: Any) -> RobotJointTask:
    sc = load_scenario(ROBOT, [f"robot.{k}={v!r}" if isinstance(v, str) else f"robot.{k}={v}" for k, v in over.items()])
    return RobotJointTask.from_config(sc.resolved["robot"], ROBOT.parent, 2_000_000)


def _ctx(t_ns: int, values: tuple[float, ...], fresh: bool = True) -> TaskContext:
    return TaskContext(t_ns=t_ns, period_ns=2_000_000, values=values, fresh=(fresh,) * 4)


def test_pd_law_is_the_notes_eqs_7_8_on_the_unshaped_command() -> None:
    task = _task(shaper="none", torque_limit_nm=[50.0, 50.0])  # no feedforward limited
    t_ns = round((task.path.start_s + 0.3) * 1e9)  # in the first segment's motion
    out = task.step(_ctx(t_ns, (0.0, 0.0, 0.0, 0.0)))
    p, pd, pdd = task.path.sample(t_ns * 1e-9 + 0.002)  # the set point for the next SYNC
    q, qd, qdd = joint_command(p, pd, pdd, 1.0, 1)
    assert out[0][:2] == pytest.approx(q, abs=1e-12) and out[1] == pytest.approx(qd, abs=1e-12)
    assert out[0][2] == ((t_ns + 2_000_000) // 2_000_000) & 0xF  # the tick the set point is for
    assert out[3][:3] == pytest.approx((8.0 / 3.0, 0.0, 1.0 / 3.0))
    assert out[2] == pytest.approx((8.0 / 3.0 * qdd[0], qdd[1] / 3.0))
    assert out[4] == pytest.approx((2 * math.pi * 8.21, 0.707, 0, 0))  # ROBOT_DRIVE on the first activation


def test_drive_message_goes_out_at_its_own_rate() -> None:
    task = _task(shaper="none")
    sent = [task.step(_ctx(k * 2_000_000, (0.0,) * 4))[4] is not None for k in range(101)]
    assert [k for k, s in enumerate(sent) if s] == [0, 50, 100]


@pytest.mark.parametrize("every", [1, 7, 50])
def test_declared_outputs_say_how_often_the_task_sends_them(every: int) -> None:
    # The bus analysis takes ROBOT_DRIVE's period from the declaration (Output.every): it must be drive_every of
    # this instance's configuration, and what step() does. A class-wide declaration could not follow the config.
    task = _task(shaper="none", drive_every=every)
    assert [(o.message, o.every) for o in task.outputs] == [
        ("ROBOT_QREF", 1),
        ("ROBOT_QDREF", 1),
        ("ROBOT_TFF", 1),
        ("ROBOT_GAINS", 1),
        ("ROBOT_DRIVE", every),
    ]
    steps = [task.step(_ctx(k * 2_000_000, (0.0,) * 4)) for k in range(3 * every + 1)]
    for i, o in enumerate(task.outputs):
        sent = [k for k, out in enumerate(steps) if out[i] is not None]
        assert {b - a for a, b in pairwise(sent)} == {o.every}, o.message


def test_fblin_law_is_eq_6_and_falls_back_to_pd_when_measurements_are_stale() -> None:
    task = _task(shaper="none", law="fblin")
    t_ns = round((task.path.start_s + 0.3) * 1e9)
    meas = (0.3, 2.0, 0.4, -0.2)
    out = task.step(_ctx(t_ns, meas))
    p, pd, pdd = task.path.sample(t_ns * 1e-9 + 0.002)
    _q_c, _qd_c, qdd = joint_command(p, pd, pdd, 1.0, 1)
    m11, m12, m22 = rigid_mass_matrix(2.0, 1.0, 1.0)
    c1, c2 = rigid_bias(2.0, 0.4, -0.2, 1.0, 1.0)
    assert out[3][:3] == pytest.approx((m11, m12, m22))
    assert out[2] == pytest.approx((m11 * qdd[0] + m12 * qdd[1] + c1, m12 * qdd[0] + m22 * qdd[1] + c2))
    ctx = _ctx(t_ns + 2_000_000, meas, fresh=False)
    out = task.step(ctx)
    assert out[3][:3] == pytest.approx((8.0 / 3.0, 0.0, 1.0 / 3.0))
    assert [e[1] for e in ctx.events] == ["robot_fblin_fallback"]
    ctx = _ctx(t_ns + 4_000_000, meas)
    task.step(ctx)
    assert [e[1] for e in ctx.events] == ["robot_fblin_resumed"]


def test_feedforward_is_torque_limited_and_flagged() -> None:
    task = _task(shaper="none", torque_limit_nm=[1.0, 0.3], torque_fraction=1.0)
    task.limits = (0.01, 0.3)  # the path was planned for 1 N m; fly it with a 0.01 N m joint-1 limit
    t_ns = round((task.path.start_s + 0.05) * 1e9)
    out = task.step(_ctx(t_ns, (0.0,) * 4))
    assert abs(out[2][0]) == pytest.approx(0.01) and out[3][4] & 1
    assert task.saturations == 1


def test_the_default_modes_are_the_designs_closed_loop_pairs() -> None:
    # The flight software cannot read the plant's data file: its [robot] modes default is a copy of what
    # `fswemu design robot` computes from robot.toml. Changing one without the other fails here.
    from tools.design_robot import robot_design

    pairs = [m for m in robot_design()["modes"] if m["oscillatory"]][:2]
    for (w, z), m in zip(TASK_SECTION["modes"].default, pairs, strict=True):
        assert w == pytest.approx(m["frequency_rad_s"], rel=1e-3)
        assert z == pytest.approx(m["damping"], rel=0.05)


def test_shared_robot_section_checks_keys_of_both_sides() -> None:
    load_scenario(ROBOT, ["robot.law='fblin'", "robot.step_ms=1.0"])  # a task key and a plant key
    with pytest.raises(ConfigError, match="no key 'shapr'"):
        load_scenario(ROBOT, ["robot.shapr='zv'"])
    with pytest.raises(ConfigError, match="law"):
        load_scenario(ROBOT, ["robot.law='lqr'"])


def test_unreachable_corner_is_a_clear_error() -> None:
    sc = load_scenario(ROBOT, ["robot.corners=[[0.0, 1.0], [2.5, 0.0]]"])
    with pytest.raises(ValueError, match=r"corner 1 .*reach"):
        robot_path(sc.resolved)


# -- the metrics --------------------------------------------------------------------------------------


def test_residual_vibration_is_the_deflection_peak_in_each_dwell_window() -> None:
    path = robot_path(load_scenario(ROBOT).resolved)
    t = np.arange(0.0, path.start_s + path.period_s + 0.01, 0.002)
    rigid = np.array([path.sample(float(x))[0] for x in t])
    tip = rigid.copy()
    w = path.segments(1)[1]
    # a 1 mm vibration only inside segment 1's window, nothing elsewhere
    sel = (t >= w.t_motion_end + 1.8) & (t <= w.t_dwell_end)
    tip[sel, 0] += 1e-3 * np.cos(7.38 * t[sel])
    m = metrics(Trace(t, tip, rigid), path, 1.8)
    assert m["segments_measured"] == 4
    assert m["residual_per_segment_m"][1] == pytest.approx(1e-3, rel=1e-3)
    assert m["residual_per_segment_m"][0] == m["residual_per_segment_m"][2] == 0.0
    assert m["tracking_rms_m"] < 1e-3


# -- SIL: the shaped runs (in-process: the frames of fswemu run, tests/test_inproc.py) ----------------


@pytest.fixture(scope="module")
def pd_cases() -> dict[tuple[str, float], dict[str, Any]]:
    out = {}
    for shaper, err in (("none", 0.0), ("zvd", 0.0), ("zvd", -0.2), ("zvd", 0.2), ("zv", 0.0)):
        out[(shaper, err)] = _run_case(("pd", shaper, err, str(ROBOT), (), 1.8))
    return out


def test_zvd_leaves_less_than_a_tenth_of_the_unshaped_vibration(pd_cases: dict[tuple[str, float], Any]) -> None:
    base = pd_cases[("none", 0.0)]["residual_vibration_m"]
    assert base > 5e-3  # the unshaped time-optimal moves do ring (a 1.2 Hz mode with zeta 0.002)
    assert pd_cases[("zvd", 0.0)]["residual_vibration_m"] <= 0.10 * base


@pytest.mark.parametrize("err", [-0.2, 0.2])
def test_zvd_with_20_percent_frequency_error_stays_under_30_percent(
    pd_cases: dict[tuple[str, float], Any], err: float
) -> None:
    base = pd_cases[("none", 0.0)]["residual_vibration_m"]
    assert pd_cases[("zvd", err)]["residual_vibration_m"] <= 0.30 * base


def test_zv_is_less_robust_than_zvd(pd_cases: dict[tuple[str, float], Any]) -> None:
    assert pd_cases[("zv", 0.0)]["residual_vibration_m"] > pd_cases[("zvd", 0.0)]["residual_vibration_m"]
    # the law follows a shaped command far better than the time-optimal bang-bang one (which saturates the drives)
    assert pd_cases[("none", 0.0)]["feedforward_saturations"] > 0
    assert pd_cases[("zvd", 0.0)]["tracking_shaped_rms_m"] < pd_cases[("none", 0.0)]["tracking_shaped_rms_m"]


def test_robot_runs_are_deterministic_and_fblin_runs() -> None:
    sc = load_scenario(ROBOT, ["scenario.duration_s=2.0", "robot.law='fblin'"])
    cat = load_catalogue(sc.resolved["bus"]["dbc"])
    a = run_inprocess(sc.resolved, cat, record=True)
    b = run_inprocess(sc.resolved, cat, record=True)
    assert a.frames == b.frames and len(a.frames) == 2 * a.ticks == 2000  # one packet each way a tick
    assert a.task_summaries["robot_joint"]["fblin_fallback_frames"] == 0
    assert a.results["robot"]["plant"]["step_splits"] == 0


# -- the real processes and the CLI ---------------------------------------------------------------------


def test_fswemu_run_robot_writes_truth_and_the_robot_figures(tmp_path: Path) -> None:
    out = tmp_path / "run"
    r = fswemu("run", str(ROBOT), "--out", str(out), "--duration", "4", "-q", timeout=180)
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "ok" and s["counters"]["frame_overruns"] == 0
    rb = s["robot"]
    assert rb["law"] == "pd" and rb["shaper"] == "zvd" and rb["segments_measured"] >= 0
    assert 0.0 < rb["peak_deflection_m"] < 0.1 and math.isfinite(rb["tracking_rms_m"])
    from tools.runlog.reader import iter_messages

    first = json.loads(next(iter(iter_messages(out / "run.mcap", ["/plant/robot/truth"])))[2])
    assert {"t_ns", "q", "tip_xy", "tip_xy_rigid"} <= set(first) and len(first["q"]) == N_JOINTS
    info = fswemu("info", str(out / "run.mcap"), "--json")
    assert info.returncode == 0, info.stderr
    assert json.loads(info.stdout)["robot"]["residual_vibration_m"] == rb["residual_vibration_m"]


def test_robot_table_cli_writes_the_table_and_the_plot(tmp_path: Path) -> None:
    out = tmp_path / "table"
    r = fswemu(
        "robot-table", str(ROBOT), "--out", str(out), "--set", "scenario.duration_s=6.0", "--workers", "2", timeout=300
    )
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    rows = s["robot_table"]
    assert {(x["law"], x["shaper"]) for x in rows} >= {
        (law, sh) for law in ("pd", "fblin") for sh in ("none", "zv", "zvd", "ei")
    }
    assert all(x["residual_ratio"] == 1.0 and x["segments_measured"] == 1 for x in rows if x["shaper"] == "none")
    assert (out / "tip_path.png").stat().st_size > 10_000
    info = fswemu("info", str(out / "summary.json"))
    assert info.returncode == 0 and "| fblin | ei | +20 % |" in info.stdout


def test_robot_table_refuses_a_scenario_without_the_robot() -> None:
    r = fswemu("robot-table", str(REPO / "scenarios" / "lateral.toml"), "--out", "/tmp/unused-robot-table")
    assert r.returncode == 2 and "no robot" in r.stderr


def test_a_set_point_that_arrives_a_tick_late_ramps_from_its_own_time() -> None:
    # realtime: the flight software's frame for tick 5 ran late, its set arrives in tick 6 and is latched at
    # SYNC 7; the reference must be the one it would have had (q_c + q_c' (t - t_5)), not restart at t_7
    tick = 2_000_000
    d = Drive((3.0, 1.0), watchdog_ns=20_000_000)
    for msg, vals in (
        ("ROBOT_QREF", (0.1, 2.0, 5, 0)),
        ("ROBOT_QDREF", (0.5, -0.25, 0)),
        ("ROBOT_GAINS", (1.0, 0.0, 1.0, 1, 0, 0)),
        ("ROBOT_DRIVE", (10.0, 0.5, 0, 0, 0)),
    ):
        d.receive(msg, vals, 13_000_000)
    d.latch(7 * tick, (0.1, 2.0), tick)
    assert d.reference(0.016) == pytest.approx((0.1 + 0.5 * 0.006, 2.0 - 0.25 * 0.006))
    # on time (lockstep): the set for tick 8 latched at SYNC 8
    d.receive("ROBOT_QREF", (0.2, 2.1, 8, 1), 15_000_000)
    d.latch(8 * tick, (0.1, 2.0), tick)
    assert d.reference(0.016) == pytest.approx((0.2, 2.1))


def test_elbow_minus_one_starts_the_plant_on_the_branch_the_task_commands() -> None:
    # [robot] elbow is read by both sides: the plant starts in the mirror pose the task's inverse kinematics
    # commands, instead of elbow-up with the drives then slewing the arm through the singular pose
    from sim_plant.process import build_model

    sc = load_scenario(ROBOT, ["robot.elbow=-1"])
    arm = build_model("robot", sc.resolved["robot"], ROBOT.parent, np.random.SeedSequence(1))
    x0 = arm.initial_state()
    task = RobotJointTask.from_config(sc.resolved["robot"], ROBOT.parent, 2_000_000)
    q_c = task.step(_ctx(0, (0.0,) * 4))[0][:2]
    assert x0[I2] < 0.0 and (x0[I1], x0[I2]) == pytest.approx(q_c, abs=1e-9)
    r = _run_case(("pd", "none", 0.0, str(ROBOT), ("scenario.duration_s=3.0", "robot.elbow=-1"), 1.8))
    assert r["tracking_max_m"] < 0.05  # the mirror pose flies the path as the elbow-up one does (was 2.96 m)


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--settle", "nan"], ["--settle nan", "dwell_s (3 s)"]),
        (["--settle", "-0.5"], ["--settle -0.5", "0 <= S"]),
        (["--settle", "3.0"], ["--settle 3", "< dwell_s"]),
        (["--set", "robot.law='fblin'", "--set", "robot.mode_error=0.1"], ["robot.law", "robot.mode_error"]),
        (["--set", "robot.shaper='zv'"], ["--set robot.shaper"]),
        (["--set", "robot.step_ms=7.0"], ["step_ms = 7", "2 ms tick"]),
    ],
)
def test_robot_table_refuses_what_it_could_not_honour_before_any_run(
    tmp_path: Path, args: list[str], words: list[str]
) -> None:
    out = tmp_path / "table"
    r = fswemu("robot-table", str(ROBOT), "--out", str(out), *args)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "runs of" not in r.stderr, r.stderr
    for w in words:
        assert w in r.stderr, r.stderr
    assert not out.exists()


def test_robot_table_refuses_to_write_over_a_run(tmp_path: Path) -> None:
    run = tmp_path / "run"
    run.mkdir()
    (run / "run.mcap").write_bytes(b"")
    (run / "summary.json").write_text('{"status": "ok"}')
    r = fswemu("robot-table", str(ROBOT), "--out", str(run))
    assert r.returncode == 2 and "run.mcap" in r.stderr and "Traceback" not in r.stderr
    assert (run / "summary.json").read_text() == '{"status": "ok"}'
    afile = tmp_path / "afile"
    afile.write_text("")
    r = fswemu("robot-table", str(ROBOT), "--out", str(afile))
    assert r.returncode == 2 and "is a file" in r.stderr


@pytest.mark.parametrize(("step", "ok"), [("7.0", False), ("3.0", False), ("0.3", False), ("0.5", True), ("2", True)])
def test_plant_step_must_divide_the_tick(step: str, ok: bool) -> None:
    from flight_sw.config import build_flight_software
    from tools.scenario import scenario_catalogue

    sc = load_scenario(ROBOT, [f"robot.step_ms={step}"])
    if ok:
        build_flight_software(sc.resolved, scenario_catalogue(sc.resolved))
    else:
        with pytest.raises(ConfigError, match=r"\[robot\] step_ms = .* must divide the 2 ms tick"):
            build_flight_software(sc.resolved, scenario_catalogue(sc.resolved))


def test_the_tasks_copy_of_the_plant_step_default_is_the_plants() -> None:
    from flight_sw.apps.robot.task import PLANT_STEP_MS_DEFAULT
    from sim_plant.robot.model import SECTION as PLANT_SECTION

    assert PLANT_SECTION["step_ms"].default == PLANT_STEP_MS_DEFAULT


def test_plant_reports_the_step_it_took() -> None:
    from sim_plant.process import build_model

    sc = load_scenario(ROBOT, ["robot.step_ms=7.0"])  # refused by robot_joint at load; the plant alone cuts it
    arm = build_model("robot", sc.resolved["robot"], ROBOT.parent, np.random.SeedSequence(1))
    arm.advance(0, 2_000_000, arm.initial_state())
    assert arm.results(2_000_000, arm.initial_state())["plant"]["plant_step_ms"] == 2.0


def test_watchdog_zero_holds_at_the_first_sync_without_a_set_point() -> None:
    # 0 is not "off": no late set point is tolerated
    d = Drive((3.0, 1.0), watchdog_ns=0)
    for msg, vals in (("ROBOT_QREF", (0.1, 2.0, 0)), ("ROBOT_GAINS", (1.0, 0.0, 1.0, 1, 0, 0))):
        d.receive(msg, vals, 0)
    d.latch(2_000_000, (0.1, 2.0))
    d.receive("ROBOT_QREF", (0.1, 2.0, 1), 2_500_000)
    d.latch(4_000_000, (0.1, 2.0))
    assert not d.holding  # a set at every SYNC: never trips
    d.latch(6_000_000, (0.1, 2.0))
    assert d.holding and d.watchdog_trips == 1
    sc = load_scenario(ROBOT, ["scenario.duration_s=1.0", "robot.watchdog_ms=0"])
    res = run_inprocess(sc.resolved, load_catalogue(sc.resolved["bus"]["dbc"]))
    assert res.results["robot"]["plant"]["drive_watchdog_trips"] == 0  # lockstep, the task at the tick rate
