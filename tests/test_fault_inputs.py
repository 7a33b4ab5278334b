"""Fault descriptions a run cannot carry out are refused before anything starts, naming the key; faults that
are accepted do what they say (the handshake survives a bus_off on any hub, the run's own CAN IDs are hit, a
stall lasts its own duration, a one-shot fault logs its end)."""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

import pytest
from conftest import LATERAL, fswemu, start_fswemu, stop, wait_for

from bus.catalogue import load_catalogue
from bus.faults import MAX_OVERRUN_EXTRA_US, MAX_SYNC_SPREAD, FaultError, parse_fault
from bus.schema import ConfigError
from flight_sw.config import build_flight_software
from sim_plant.faults import PlantFaults
from tools import faults as fault_tool
from tools import inject as inject_tool
from tools.inject import check_scenario_faults
from tools.runlog.reader import iter_topic_data
from tools.scenario import load_scenario

REPO = Path(__file__).resolve().parents[1]
CAT = load_catalogue()


# -- parse_fault: integer keys and magnitudes -------------------------------------------------------------
@pytest.mark.parametrize(
    ("raw", "says"),
    [
        ({"kind": "babble", "at_s": 1, "duration_s": 0.05, "id": math.inf}, "id = inf must be a non-negative integer"),
        ({"kind": "babble", "at_s": 1, "duration_s": 0.05, "id": math.nan}, "id = nan must be a non-negative integer"),
        (
            {"kind": "corrupt", "at_s": 1, "message": "AIR_RATES", "attempts": math.inf},
            "attempts = inf must be a non-negative integer",
        ),
        ({"kind": "sync_noise", "at_s": 1, "spread": -math.inf}, "spread = -inf must be a non-negative integer"),
        ({"kind": "sync_noise", "at_s": 1, "spread": 1e300}, f"spread = 1e+300 must be 1..{MAX_SYNC_SPREAD} ticks"),
        ({"kind": "sync_noise", "at_s": 1, "spread": 1e20}, "spread = 1e+20 must be 1.."),
        ({"kind": "sync_noise", "at_s": 1, "spread": MAX_SYNC_SPREAD + 1}, "must be 1.."),
        ({"kind": "overrun", "at_s": 1, "task": "lateral_law", "extra_us": 7e7}, "extra_us = 7e+07 is more than"),
    ],
)
def test_a_magnitude_that_cannot_be_applied_is_refused_naming_the_key(raw: dict[str, Any], says: str) -> None:
    with pytest.raises(FaultError) as ei:
        parse_fault(raw, "fault")
    assert str(ei.value).startswith("fault: ") and says in str(ei.value)


def test_the_bounds_themselves_are_accepted() -> None:
    assert parse_fault({"kind": "sync_noise", "at_s": 1, "spread": MAX_SYNC_SPREAD}).params["spread"] == 2**31
    raw = {"kind": "overrun", "at_s": 1, "task": "lateral_law", "extra_us": MAX_OVERRUN_EXTRA_US}
    assert parse_fault(raw).params["extra_us"] == MAX_OVERRUN_EXTRA_US


def test_the_largest_spread_does_not_crash_the_plant() -> None:
    pf = PlantFaults(CAT, 1, lambda *_a: None)
    pf.add({"kind": "sync_noise", "at_s": 0.0, "duration_s": 1.0, "spread": MAX_SYNC_SPREAD}, "t", 0)
    pf.begin_tick(0)
    tick = pf.sync_tick(5, 0)
    assert tick is not None and tick != 5 and tick >= 0


@pytest.mark.parametrize("value", ["inf", "nan"])
def test_fswemu_run_with_an_infinite_integer_key_is_bad_input(tmp_path: Path, value: str) -> None:
    inj = f'inject=[{{kind="babble",at_s=1,duration_s=0.05,id={value}}}]'
    r = fswemu("run", str(LATERAL), "--duration", "3", "--out", str(tmp_path / "o"), "-q", "--set", inj, timeout=60)
    assert r.returncode == 2 and f"[[inject]] #0: id = {value} must be a non-negative integer" in r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1


# -- what only the run knows: its plant's messages, its end, its ticks, its bit rate ------------------------
def _build(*faults: dict[str, Any], duration_s: float = 3.0, sets: tuple[str, ...] = ()) -> None:
    scn = load_scenario(LATERAL, list(sets), duration_s=duration_s).resolved
    scn["inject"] = list(faults)
    # as fswemu run checks them: it knows the plant, the flight software does not
    check_scenario_faults(build_flight_software(scn, CAT).faults, scn, CAT)


@pytest.mark.parametrize(
    ("fault", "says"),
    [
        (
            {"kind": "stale", "at_s": 1.0, "duration_s": 0.1, "message": "ROBOT_JOINTS"},
            "[[inject]] #0: this run's plant does not send ROBOT_JOINTS (it sends AIR_DATA, AIR_RATES, PILOT_INPUT)",
        ),
        (
            {"kind": "stale", "at_s": 1.0, "duration_s": 0.1, "message": "SYNC"},
            "[[inject]] #0: message = 'SYNC' is the lockstep's time, not a sensor (sync_lost, sync_noise)",
        ),
        (
            {"kind": "drop", "at_s": 100.0, "duration_s": 0.1, "message": "AIR_RATES"},
            "[[inject]] #0: at_s = 100 is at or after the run's end (3 s)",
        ),
        (
            {"kind": "drop", "at_s": 3.0, "duration_s": 0.1, "message": "AIR_RATES"},
            "[[inject]] #0: at_s = 3 is at or after the run's end (3 s)",
        ),
        (
            {"kind": "overrun", "task": "lateral_law", "extra_us": 10.0, "frames": [5, 100_000_000]},
            "[[inject]] #0: frames = 100000000 is at or after the run's end (300 minor frames, 3 s)",
        ),
        (
            {"kind": "stale", "at_s": 1.001, "duration_s": 0.005, "message": "AIR_RATES"},
            "[[inject]] #0: the window at_s = 1.001, duration_s = 0.005 holds no instant the fault can act at",
        ),
        (
            {"kind": "sync_lost", "at_s": 1.001, "duration_s": 0.005},
            "(the plant ticks every 10 ms; the next is 1.01 s)",
        ),
        (
            {"kind": "babble", "at_s": 1.0, "duration_s": 100.0},
            "[[inject]] #0: duration_s = 100 is a babble of 740740 frames; the hub builds at most 200000 (27 s at",
        ),
    ],
)
def test_a_fault_the_run_cannot_carry_out_is_refused(fault: dict[str, Any], says: str) -> None:
    with pytest.raises(ConfigError) as ei:
        _build(fault)
    assert says in str(ei.value)


def test_faults_the_run_can_carry_out_are_accepted() -> None:
    _build(
        {"kind": "stale", "at_s": 1.001, "duration_s": 0.01, "message": "AIR_RATES"},  # holds the send at 1.01 s
        {"kind": "stale", "at_s": 1.001, "message": "AIR_RATES"},  # one-shot: the first send from at_s on
        {"kind": "drop", "at_s": 2.99, "duration_s": 0.1, "message": "AIR_RATES"},
        {"kind": "overrun", "task": "lateral_law", "extra_us": 10.0, "frames": [299]},
        {"kind": "babble", "at_s": 1.0, "duration_s": 20.0},  # 148,148 frames: within the hub's burst
    )


def test_fswemu_run_refuses_a_fault_after_its_end_as_bad_input(tmp_path: Path) -> None:
    inj = 'inject=[{kind="drop",at_s=100,duration_s=0.1,message="AIR_RATES"}]'
    out = tmp_path / "o"
    r = fswemu("run", str(LATERAL), "--duration", "3", "--out", str(out), "-q", "--set", inj, timeout=60)
    assert r.returncode == 2 and "at_s = 100 is at or after the run's end (3 s)" in r.stderr
    assert "Traceback" not in r.stderr and not out.exists()


# -- the plant's faults: each stall its own length; one-shot faults log their end ---------------------------
def test_each_plant_stall_lasts_its_own_duration() -> None:
    pf = PlantFaults(CAT, 1, lambda *_a: None)
    pf.add({"kind": "plant_stall", "at_s": 0.5, "duration_s": 0.1}, "a", 0)
    pf.add({"kind": "plant_stall", "at_s": 1.0, "duration_s": 1.5}, "b", 0)
    assert pf.begin_tick(400_000_000) == ""
    assert pf.begin_tick(500_000_000) == "stall" and pf.stall_s() == pytest.approx(0.1)
    assert pf.begin_tick(510_000_000) == ""
    assert pf.begin_tick(1_000_000_000) == "stall" and pf.stall_s() == pytest.approx(1.5)


def test_one_shot_plant_faults_log_their_end() -> None:
    events: list[tuple[str, int]] = []
    pf = PlantFaults(CAT, 1, lambda _lvl, name, _text, t: events.append((name, t)))
    rates = CAT.message("AIR_RATES")
    pf.add({"kind": "stale", "at_s": 1.0, "message": "AIR_RATES"}, "a", 0)
    pf.add({"kind": "sync_lost", "at_s": 1.0}, "b", 0)
    pf.add({"kind": "plant_stall", "at_s": 1.0, "duration_s": 0.2}, "c", 0)
    pf.sent("AIR_RATES", bytes(8), 3)
    assert pf.begin_tick(1_000_000_000) == "stall"
    assert pf.sync_tick(100, 1_000_000_000) is None
    _vals, _ctr, resend = pf.sensor(rates, (0.0, 0.0), 1_000_000_000, 4)
    assert resend == bytes(8)
    pf.begin_tick(1_010_000_000)
    assert [n for n, _t in events].count("injected_stale") == 1
    assert events.count(("fault_end", 1_010_000_000)) == 3  # stale, sync_lost, the stall: each after its tick
    assert pf.sync_tick(101, 1_010_000_000) == 101  # one SYNC lost, not two
    pf.begin_tick(1_020_000_000)
    assert [n for n, _t in events].count("fault_end") == 3  # each end once


# -- tools ---------------------------------------------------------------------------------------------------
def _inject_args(*argv: str) -> argparse.Namespace:
    ap = argparse.ArgumentParser()
    inject_tool.add_parser(ap.add_subparsers())
    return ap.parse_args(["inject", *argv])


def test_fswemu_inject_takes_the_overrun_frames() -> None:
    a = _inject_args("out", "overrun", "--task", "lateral_law", "--extra-us", "15000", "--frames", "300,301")
    raw = inject_tool.fault_table(a)
    assert raw["frames"] == [300, 301]
    assert parse_fault(raw, tasks=["lateral_law"]).params["frames"] == [300, 301]
    with pytest.raises(FaultError, match="--frames does not apply to kind 'drop'"):
        inject_tool.fault_table(_inject_args("out", "drop", "--message", "AIR_RATES", "--frames", "3"))


def test_fswemu_inject_refuses_bad_frames_in_one_line(tmp_path: Path) -> None:
    args = ("overrun", "--task", "lateral_law", "--extra-us", "1", "--frames", "x")
    r = fswemu("inject", str(tmp_path), *args, timeout=30)
    assert r.returncode == 2 and "--frames: 'x': expected comma-separated minor-frame indices" in r.stderr


def test_fswemu_faults_puts_a_relative_out_where_the_user_is(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[tuple[list[str], Path]] = []

    class FakePopen:  # the case's child, as far as _run sees it: started, then communicated with
        returncode = 0

        def __init__(self, cmd: list[str], *, cwd: Path, **_kw: Any) -> None:
            out = Path(cmd[cmd.index("--out") + 1])
            # the child resolves its --out against its own cwd (the repository): it must be given an absolute one
            assert out.is_absolute(), f"relative --out {out} handed to a child in {cwd}"
            out.mkdir(parents=True)
            (out / "summary.json").write_text(json.dumps({"status": "ok"}))
            calls.append((cmd, cwd))

        def communicate(self, timeout: float | None = None) -> tuple[None, str]:
            return None, ""

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(fault_tool.subprocess, "Popen", FakePopen)
    assert fault_tool._run(Path("rel/case"), (), "lockstep", 3.0) == {"status": "ok"}
    assert (tmp_path / "rel" / "case" / "summary.json").exists() and calls
    seen: list[Path] = []
    monkeypatch.setattr(fault_tool, "run_catalogue", lambda work, _only: seen.append(work) or [])
    a = argparse.Namespace(doc=None, only=[], out="runs/f", json=False)
    assert fault_tool.cmd_faults(a) == 0 and seen == [tmp_path / "runs" / "f"]


# -- live runs -----------------------------------------------------------------------------------------------
def test_bus_off_on_a_hub_started_alone_does_not_deadlock_the_lockstep(tmp_path: Path) -> None:
    sock = tmp_path / "bus.sock"
    hub = start_fswemu("hub", str(sock))
    try:
        wait_for(sock.exists, 30, "the hub's socket")
        for node in ("fsw", "plant"):
            inj = f'inject=[{{kind="bus_off",at_s=1.0,duration_s=0.3,node="{node}"}}]'
            out = tmp_path / node
            # without the handshake IDs the hub drops FRAME_DONE (or SYNC): the run fails after its 60 s stall timeout
            r = fswemu("run", str(LATERAL), "--duration", "3", "--out", str(out), "-q", "--channel", str(sock),
                       "--set", inj, "--set", "monitor.stall_timeout_s=10", timeout=100)
            assert r.returncode == 0, r.stderr
            names = [json.loads(d)["name"] for _t, _n, d in iter_topic_data(out / "run.mcap", ["/run/events"])]
            assert "injected_bus_off" in names and "fault_end" in names
    finally:
        stop(hub)


def test_fswemu_inject_hits_the_run_s_own_can_ids(tmp_path: Path) -> None:
    dbc = tmp_path / "custom.dbc"
    dbc.write_text((REPO / "bus" / "catalogue.dbc").read_text().replace("BO_ 256 AIR_RATES", "BO_ 258 AIR_RATES")
                   .replace("BO_ 256 ", "BO_ 258 "))
    assert load_catalogue(dbc).message("AIR_RATES").frame_id == 258
    out = tmp_path / "rt"
    run = start_fswemu("run", str(LATERAL), "--mode", "realtime", "--duration", "6", "--set", f"bus.dbc={dbc}",
                       "--out", str(out), "-q")
    try:
        wait_for(lambda: (out / "run.json").exists() or run.poll() is not None, 30, "the run's run.json")
        time.sleep(1.0)
        inj = fswemu("inject", str(out), "drop", "--message", "AIR_RATES", "--duration", "0.5", timeout=30)
        assert inj.returncode == 0, inj.stderr
        assert run.wait(timeout=60) == 0, run.stderr.read() if run.stderr else ""
    finally:
        stop(run)  # only after a failed assertion: the run ends by itself
    texts = [json.loads(d)["message"] for _t, _n, d in iter_topic_data(out / "run.mcap", ["/run/events"])]
    over = [t for t in texts if t.startswith("fault over: drop")]
    assert over and over[0] != "fault over: drop, 0 frame(s) hit", texts  # 0.5 s of a 10 ms message: about 50


def test_a_scenario_listing_the_same_fault_twice_is_refused_naming_both_entries() -> None:
    bias = {"kind": "bias", "at_s": 1.0, "duration_s": 0.5, "message": "AIR_RATES", "signal": "p", "bias": 0.1}
    with pytest.raises(ConfigError, match=r"\[\[inject\]\] #2: the same fault as \[\[inject\]\] #0 \(bias"):
        _build(bias, {**bias, "at_s": 2.0}, dict(bias))
    _build(bias, {**bias, "bias": 0.2})  # two biases of their own: the user's to add up
