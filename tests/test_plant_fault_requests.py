"""Fault requests sent to a bare bus socket (no run directory to check them against) that the owner cannot act
on: the plant and the executive refuse them in the run's log (a warning, nothing armed) and to the requester
(the hub passes the owner's answer back: exit 2 with the reason), and a plant crash comes before what it causes
on the timeline."""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path
from typing import Any

from conftest import LATERAL, fswemu, start_fswemu, stop, wait_for

from tools.runlog.reader import iter_topic_data


def _events(mcap: Path) -> list[dict[str, Any]]:
    out = []
    for topic, t_ns, data in iter_topic_data(mcap, ["/plant/events", "/fsw/events"]):
        ev = json.loads(data)
        out.append({**ev, "topic": topic, "t_ns": t_ns})
    return out


def _inject(channel: str, *args: str, refused: str = "") -> subprocess.CompletedProcess[str]:
    """``refused``: what the owner's refusal says (exit 2), else the owner armed it (exit 0)."""
    r = fswemu("inject", channel, *args, timeout=30)
    if refused:
        assert r.returncode == 2 and "fswemu inject: refused: " in r.stderr and refused in r.stderr, r.stderr
    else:
        assert r.returncode == 0 and " armed by the " in r.stdout, r.stdout + r.stderr
    return r


def test_requests_on_a_bare_socket_the_owner_cannot_act_on_are_refused_in_the_log(tmp_path: Path) -> None:
    out = tmp_path / "r"
    run = start_fswemu("run", str(LATERAL), "--duration", "600", "--out", str(out), "-q")
    try:
        wait_for(lambda: (out / "run.json").exists() or run.poll() is not None, 20, "run.json")
        channel = str(json.loads((out / "run.json").read_text())["channel"])
        time.sleep(1.0)  # under way (tests/test_faults.py _start_run): frames 0 and 1 are long past
        # the lateral plant never sends it
        _inject(channel, "stale", "--message", "ROBOT_JOINTS", refused="this run's plant does not send ROBOT_JOINTS")
        overrun = ("overrun", "--task", "lateral_law", "--extra-us", "100", "--frames", "0,1")  # long past
        _inject(channel, *overrun, refused="frames = minor frames 0, 1, already started")
        bias = ("bias", "--message", "AIR_RATES", "--bias", "0.5", "--at", "500", "--duration", "0.1")
        _inject(channel, *bias)
        _inject(channel, *bias, refused="is already armed: an identical fault is not armed twice")
        # last: each node takes requests in order, so once the plant has crashed every earlier one was read
        _inject(channel, "plant_crash")
        assert run.wait(timeout=120) == 1
    finally:
        stop(run)
    ev = _events(out / "run.mcap")
    names = [e["name"] for e in ev]
    assert "injected_stale" not in names and "injected_overrun" not in names
    refused: dict[str, list[str]] = {"/plant/events": [], "/fsw/events": []}
    for e in ev:
        if e["name"] == "fault_refused":
            assert e["level"] == 3, e
            refused[e["topic"]].append(e["message"])
    plant, fsw = refused["/plant/events"], refused["/fsw/events"]
    assert len(plant) == 2 and "this run's plant does not send ROBOT_JOINTS (it sends " in plant[0], plant
    assert "is already armed: an identical fault is not armed twice" in plant[1], plant
    assert len(fsw) == 1 and "frames = minor frames 0, 1, already started" in fsw[0], fsw
    armed = [e for e in ev if e["name"] == "fault_armed"]
    assert [e["topic"] for e in armed] == ["/plant/events", "/plant/events"]  # one bias, then the crash
    # the crash happens before the flight software loses its time master, and the review says so first
    crash = next(e for e in ev if e["name"] == "injected_plant_crash")
    lost = next(e for e in ev if e["name"] == "plant_lost")
    assert crash["t_ns"] <= lost["t_ns"], (crash, lost)
    rep = json.loads(fswemu("review", str(out / "run.mcap"), "--json", timeout=60).stdout)
    first = [a["kind"] for a in rep["anomalies"] if a["kind"] in ("injected_plant_crash", "plant_lost")]
    assert first == ["injected_plant_crash", "plant_lost"], first
