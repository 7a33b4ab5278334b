"""The MAVLink ground link: a real MAVLink client (pymavlink mavutil) against ``fswemu run``, and its parts alone.

Every run here streams to a ground station socket of its own (an ephemeral UDP port), so that runs in
parallel, and a QGroundControl left open on 14550, never see each other's packets.
"""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from conftest import LATERAL, REPO, fswemu, load_json, stop

from bus.faults import FAULT_KINDS, MAV_CMD_INJECT_FAULT
from flight_sw.executive.task import TaskContext
from flight_sw.mavlink.commands import (
    MAV_CMD_DO_FLIGHTTERMINATION,
    MAV_CMD_DO_PAUSE_CONTINUE,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_UNSUPPORTED,
    Abort,
    Hold,
    Inject,
    Note,
    Reply,
    Resume,
    SetParam,
    StreamParams,
    TimesyncReply,
    example_handler,
)
from flight_sw.mavlink.link import text_chunks
from flight_sw.mavlink.params import ParamError, ParamTable
from tools.runlog.reader import iter_messages, read_summary

pymavlink = pytest.importorskip("pymavlink")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mav  # noqa: E402

ALL = REPO / "scenarios" / "all.toml"
ROBOT = REPO / "scenarios" / "robot.toml"
OVERRUN = FAULT_KINDS.index("overrun")


# -- helpers ------------------------------------------------------------------------------------------------
class Ground:
    """A ground station on an ephemeral port: pymavlink's mavutil, as MAVProxy or a script would use it."""

    def __init__(self) -> None:
        self.m = mavutil.mavlink_connection(
            "udpin:127.0.0.1:0", source_system=255, source_component=190, dialect="common"
        )
        self.port = int(self.m.port.getsockname()[1])

    @property
    def url(self) -> str:
        return f'mavlink.url="udpout:127.0.0.1:{self.port}"'

    def wait(self, kind: str, timeout: float = 10.0, **match: Any) -> Any:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = self.m.recv_match(type=kind, blocking=True, timeout=0.5)
            if m is not None and all(getattr(m, k) == v for k, v in match.items()):
                return m
        pytest.fail(f"no {kind} {match or ''} from the flight software within {timeout} s")

    def command(self, cmd: int, *params: float) -> Any:
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        self.m.mav.command_long_send(1, 1, cmd, 0, *p)
        return self.wait("COMMAND_ACK", command=cmd)

    def all_params(self, timeout: float = 10.0) -> dict[str, Any]:
        self.m.mav.param_request_list_send(1, 1)
        got: dict[str, Any] = {}
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = self.m.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
            if m is None:
                continue
            got[m.param_id] = m
            if len(got) == m.param_count:
                return got
        pytest.fail(f"only {len(got)} parameters arrived: {sorted(got)}")

    def close(self) -> None:
        self.m.close()


@pytest.fixture
def ground() -> Iterator[Ground]:
    g = Ground()
    try:
        yield g
    finally:
        g.close()


def _start(out: Path, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "run", *args, "--out", str(out), "-q"],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


def _finish(proc: subprocess.Popen[str], timeout: float = 60.0) -> str:
    try:
        _out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        pytest.fail(f"fswemu run did not end by itself within {timeout} s")
    return err


def _topic(mcap: Path, topic: str) -> list[dict[str, Any]]:
    return [json.loads(d) for _t, _l, d in iter_messages(mcap, [topic])]


def _tlog(path: Path) -> list[Any]:
    log = mavutil.mavlink_connection(str(path), dialect="common")
    out = []
    while True:
        m = log.recv_match()
        if m is None:
            break
        out.append(m)
    log.close()
    return out


# -- the ground station, end to end -------------------------------------------------------------------------
def test_ground_station_session_in_lockstep(tmp_path: Path, ground: Ground) -> None:
    """HEARTBEAT at 1 Hz of simulation time, every parameter read, one set, one refused, under a hold."""
    out = tmp_path / "gs"
    # 120 s: about 3 s of wall time at lockstep speed, ample for the hold to land well before the end
    proc = _start(out, str(LATERAL), "--duration", "120", "--set", ground.url)
    try:
        hb = ground.wait("HEARTBEAT", timeout=30)
        assert hb.type == mav.MAV_TYPE_FIXED_WING and hb.system_status == mav.MAV_STATE_ACTIVE
        # hold the simulation (lockstep: time stands still) so that the session does not race the run
        assert ground.command(MAV_CMD_DO_PAUSE_CONTINUE, 0).result == MAV_RESULT_ACCEPTED
        ground.wait("HEARTBEAT", system_status=mav.MAV_STATE_STANDBY)  # the link still beats while held
        params = ground.all_params()
        assert set(params) == {
            "BUD_ATTITUDE_REF", "BUD_HOUSEKEEPING", "BUD_LATERAL_LAW", "BUD_MAVLINK",
            "LAT_GAINSET", "LAT_LIM_ROLL", "LAT_LIM_YAW",
        }  # fmt: skip
        assert params["LAT_LIM_ROLL"].param_value == pytest.approx(3.0)
        assert params["BUD_LATERAL_LAW"].param_value == 1000.0
        assert sorted(p.param_index for p in params.values()) == list(range(len(params)))
        ground.m.mav.param_request_read_send(1, 1, b"LAT_LIM_YAW", -1)
        assert ground.wait("PARAM_VALUE", param_id="LAT_LIM_YAW").param_value == pytest.approx(3.0)
        # a change: LAT_LIM_ROLL 3.0 -> 2.5, answered with the new value
        ground.m.mav.param_set_send(1, 1, b"LAT_LIM_ROLL", 2.5, mav.MAV_PARAM_TYPE_REAL32)
        assert ground.wait("PARAM_VALUE", param_id="LAT_LIM_ROLL").param_value == pytest.approx(2.5)
        # out of range: refused, answered with the value in force, and said why
        ground.m.mav.param_set_send(1, 1, b"LAT_LIM_YAW", 99.0, mav.MAV_PARAM_TYPE_REAL32)
        assert ground.wait("PARAM_VALUE", param_id="LAT_LIM_YAW").param_value == pytest.approx(3.0)
        text = ground.wait("STATUSTEXT", timeout=5)
        while "param_refused" not in text.text:
            text = ground.wait("STATUSTEXT", timeout=5)
        assert text.severity == mav.MAV_SEVERITY_WARNING and "LAT_LIM_YAW" in text.text
        assert ground.command(MAV_CMD_DO_PAUSE_CONTINUE, 1).result == MAV_RESULT_ACCEPTED
        err = _finish(proc)
    finally:
        stop(proc)
    assert proc.returncode == 0, err
    s = load_json(out / "summary.json")
    assert s["status"] == "ok" and s["frames"] == 12000 and s["mavlink"]["param_sets"] == 1
    mcap = out / "run.mcap"
    counts = read_summary(mcap).topics
    assert counts["/mavlink/tx"] > 0 and counts["/mavlink/rx"] >= 6 and counts["/fsw/uplink"] == 3
    # HEARTBEAT at 1 Hz of simulation time (those sent while held are stamped with the held instant)
    tx = _topic(mcap, "/mavlink/tx")
    running = [m["t_ns"] for m in tx if m["msg"] == "HEARTBEAT" and m["fields"]["system_status"] == 4]
    assert running[:3] == [50_000_000, 1_050_000_000, 2_050_000_000]
    assert {b - a for a, b in itertools.pairwise(running)} == {1_000_000_000}
    assert len(running) == 120
    # the change is an event at the frame it was in force from, right after the PARAM_SET came in
    uplink = _topic(mcap, "/fsw/uplink")
    assert [u["action"] for u in uplink] == ["hold", "param_set", "resume"]
    change = uplink[1]
    assert (change["name"], change["old"], change["new"]) == ("LAT_LIM_ROLL", 3.0, 2.5)
    events = _topic(mcap, "/fsw/events")
    ev = next(e for e in events if e["name"] == "param_set")
    t_ev = ev["timestamp"]["sec"] * 1_000_000_000 + ev["timestamp"]["nsec"]
    assert t_ev == change["t_ns"] == change["frame"] * 10_000_000
    rx_set = next(m for m in _topic(mcap, "/mavlink/rx") if m["msg"] == "PARAM_SET")
    assert rx_set["t_ns"] < t_ev <= rx_set["t_ns"] + 10_000_000
    assert "LAT_LIM_ROLL: 3 -> 2.5" in ev["message"]
    assert any(e["name"] == "param_refused" and "LAT_LIM_YAW" in e["message"] for e in events)
    # replay re-applies the change where it was made (the next test shows it matters)
    r = fswemu("replay", str(mcap), "--json")
    assert r.returncode == 0, r.stdout + r.stderr
    assert json.loads(r.stdout)["bit_exact"] is True
    from tools import replay as rp

    rec = rp.load_recorded(mcap)
    assert [u["action"] for u in rec.uplink] == ["hold", "param_set", "resume"]
    # the traffic both ways is in the tlog beside run.mcap, readable by mavutil
    packets = _tlog(out / "run.tlog")
    kinds = {m.get_type() for m in packets}
    assert {"HEARTBEAT", "SYS_STATUS", "ATTITUDE", "NAMED_VALUE_FLOAT", "STATUSTEXT", "PARAM_VALUE"} <= kinds
    assert {"PARAM_SET", "PARAM_REQUEST_LIST", "COMMAND_LONG"} <= kinds  # the uplink too
    assert len(packets) == counts["/mavlink/tx"] + counts["/mavlink/rx"]


def test_limits_change_is_flown_and_replay_needs_it(tmp_path: Path, ground: Ground) -> None:
    """A gain-set change through the ground: replay re-applies it (bit-exact), without it it diverges."""
    out = tmp_path / "gains"
    proc = _start(out, str(LATERAL), "--duration", "120", "--set", ground.url)
    try:
        ground.wait("HEARTBEAT", timeout=30)
        ground.command(MAV_CMD_DO_PAUSE_CONTINUE, 0)
        ground.m.mav.param_set_send(1, 1, b"LAT_GAINSET", 0.0, mav.MAV_PARAM_TYPE_REAL32)
        assert ground.wait("PARAM_VALUE", param_id="LAT_GAINSET").param_value == 0.0
        ground.command(MAV_CMD_DO_PAUSE_CONTINUE, 1)
        err = _finish(proc)
    finally:
        stop(proc)
    assert proc.returncode == 0, err
    from tools import replay as rp

    mcap = out / "run.mcap"
    rec = rp.load_recorded(mcap)
    (change,) = [u for u in rec.uplink if u["action"] == "param_set"]
    assert change["name"] == "LAT_GAINSET" and change["old"] == 2.0 and change["new"] == 0.0
    sent, _ = rp.replay(rec)
    assert rp.compare(rec, sent)["bit_exact"] is True
    sent, _ = rp.replay(rec, apply_uplink=False)
    rep = rp.compare(rec, sent)
    assert rep["bit_exact"] is False
    first = rep["first_divergence"]
    assert first["message"] == "ACCEL_CMD" and first["tick"] >= change["frame"]


def test_realtime_heartbeat_fault_command_and_abort(tmp_path: Path, ground: Ground) -> None:
    """Realtime: 1 Hz HEARTBEAT on the wall clock, a fault command whose effect the review shows, an abort."""
    out = tmp_path / "rt"
    proc = _start(out, str(LATERAL), "--mode", "realtime", "--duration", "30", "--set", ground.url)
    try:
        first = ground.wait("HEARTBEAT", timeout=30)
        t0 = time.monotonic()
        times = [t0]
        while len(times) < 3:
            ground.wait("HEARTBEAT", timeout=3)
            times.append(time.monotonic())
        gaps = [b - a for a, b in itertools.pairwise(times)]
        assert all(0.8 < g < 1.2 for g in gaps), gaps
        assert first.type == mav.MAV_TYPE_FIXED_WING
        # a hold cannot stop a realtime plant: refused, with the reason
        assert ground.command(MAV_CMD_DO_PAUSE_CONTINUE, 0).result == MAV_RESULT_DENIED
        # a bad fault (no such task index): refused
        assert ground.command(MAV_CMD_INJECT_FAULT, OVERRUN, 0.05, 3000, 42).result == MAV_RESULT_DENIED
        # lateral_law (task 0) burns 3 ms more in each frame of 50 ms: five budget overruns (1 ms budget)
        ack = ground.command(MAV_CMD_INJECT_FAULT, OVERRUN, 0.05, 3000, 0)
        assert ack.result == MAV_RESULT_ACCEPTED
        time.sleep(0.5)
        assert ground.command(MAV_CMD_DO_FLIGHTTERMINATION, 1).result == MAV_RESULT_ACCEPTED
        last = ground.wait("HEARTBEAT", timeout=5, system_status=mav.MAV_STATE_FLIGHT_TERMINATION)
        assert last.custom_mode == 3
        err = _finish(proc, 30)
    finally:
        stop(proc)
    assert proc.returncode == 0, err
    assert "ended by the ground" in err
    s = load_json(out / "summary.json")
    assert s["status"] == "ok" and s["stopped_by_ground"] is True
    assert s["exit"] == {"hub": 0, "fsw": 0, "plant": 0}
    assert s["frames"] < 3000 and "MAV_CMD_DO_FLIGHTTERMINATION" in s["end"]
    # five frames of 10 ms (fewer only if a loaded host made the lateness policy skip one of them)
    injected = s["counters"]["injected_faults"]
    assert 1 <= injected <= 5 and s["counters"]["budget_overruns"] >= injected
    assert read_summary(out / "run.mcap").complete
    r = fswemu("review", str(out / "run.mcap"), "--json")
    assert r.returncode == 0, r.stderr
    review = json.loads(r.stdout)
    counts = review["anomaly_counts"]
    assert counts["injected_overrun"] == injected and counts["budget_overrun"] >= injected
    assert any(e["kind"] == "ground_abort" for e in review["timeline"])
    refused = [e for e in _topic(out / "run.mcap", "/fsw/events") if e["name"] == "command_refused"]
    assert len(refused) == 2 and "realtime" in refused[0]["message"] and "task index" in refused[1]["message"]
    assert {m.get_type() for m in _tlog(out / "run.tlog")} >= {"HEARTBEAT", "COMMAND_LONG", "COMMAND_ACK"}


def test_lockstep_abort_ends_the_run_cleanly(tmp_path: Path, ground: Ground) -> None:
    out = tmp_path / "abort"
    proc = _start(out, str(LATERAL), "--duration", "3600", "--set", ground.url)
    try:
        ground.wait("HEARTBEAT", timeout=30)
        assert ground.command(MAV_CMD_DO_FLIGHTTERMINATION, 1).result == MAV_RESULT_ACCEPTED
        err = _finish(proc, 60)
    finally:
        stop(proc)
    s = load_json(out / "summary.json")
    assert proc.returncode == 0, err
    assert s["status"] == "ok" and s["stopped_by_ground"] is True and s["exit"]["plant"] == 0
    r = fswemu("replay", str(out / "run.mcap"), "--json")
    assert r.returncode == 0 and json.loads(r.stdout)["bit_exact"] is True


def test_passive_link_all_scenario_and_disabled_link(tmp_path: Path, ground: Ground) -> None:
    """all.toml: a rocket with attitude and position; [mavlink] enabled = false: no traffic, no tlog."""
    out = tmp_path / "all"
    r = fswemu("run", str(ALL), "--out", str(out), "--duration", "3", "-q", "--set", ground.url, timeout=180)
    assert r.returncode == 0, r.stderr
    tx = _topic(out / "run.mcap", "/mavlink/tx")
    hb = next(m for m in tx if m["msg"] == "HEARTBEAT")
    assert hb["fields"]["type"] == mav.MAV_TYPE_ROCKET
    names = {m["fields"]["name"] for m in tx if m["msg"] == "NAMED_VALUE_FLOAT"}
    assert {"omega", "alpha3", "tip_err_mm", "p", "a_roll_cmd"} <= names
    assert {"ATTITUDE", "LOCAL_POSITION_NED", "SYS_STATUS", "SYSTEM_TIME", "TIMESYNC"} <= {m["msg"] for m in tx}
    st = next(m for m in tx if m["msg"] == "SYSTEM_TIME")
    assert st["fields"]["time_unix_usec"] == st["t_ns"] // 1000  # simulation time
    # LOCAL_POSITION_NED: from the pad, Earth-fixed (not geocentric and inertial: z -6378 km, 465 m/s at rest)
    ned = [m["fields"] for m in tx if m["msg"] == "LOCAL_POSITION_NED"]
    first, last = ned[0], ned[-1]
    assert first["time_boot_ms"] < 100  # at lift-off, on the pad
    assert max(abs(first[k]) for k in ("x", "y", "z")) < 0.05 and max(abs(first[k]) for k in ("vx", "vy", "vz")) < 0.05
    # a vertical climb for the first seconds: up (z < 0), faster and faster, hardly any horizontal motion
    assert -100.0 < last["z"] < -20.0 and last["vz"] < -30.0 and abs(last["x"]) + abs(last["y"]) < 0.5
    assert all(b["z"] < a["z"] for a, b in itertools.pairwise(ned[1:]))
    for a, b in itertools.pairwise(ned):  # the velocity is the rate of the position, in the same frame
        dt = (b["time_boot_ms"] - a["time_boot_ms"]) / 1000
        assert b["z"] - a["z"] == pytest.approx(dt * (a["vz"] + b["vz"]) / 2, abs=0.1)
    assert (out / "run.tlog").stat().st_size > 0
    off = tmp_path / "off"
    r = fswemu("run", str(LATERAL), "--out", str(off), "--duration", "2", "-q", "--set", "mavlink.enabled=false")
    assert r.returncode == 0, r.stderr
    assert not (off / "run.tlog").exists()
    assert "/mavlink/tx" not in read_summary(off / "run.mcap").topics
    assert "mavlink" not in load_json(off / "summary.json")
    r = fswemu("run", str(LATERAL), "--out", str(off), "-q", "--set", 'mavlink.url="tcp:1.2.3.4"')
    assert r.returncode == 2 and "udpout:HOST:PORT" in r.stderr and "Traceback" not in r.stderr


def test_udpout_sequence_numbers_replies_and_timesync(tmp_path: Path, ground: Ground) -> None:
    """seq advances by one a packet (no loss for a ground station on a clean link, consecutive in the tlog);
    udpout answers at the configured address, as pymavlink's udpout; a TIMESYNC answer names the requester."""
    out = tmp_path / "seq"
    proc = _start(out, str(LATERAL), "--duration", "60", "--set", ground.url)
    other = None
    try:
        ground.wait("HEARTBEAT", timeout=30)
        assert ground.command(MAV_CMD_DO_PAUSE_CONTINUE, 0).result == MAV_RESULT_ACCEPTED
        # another port asks: the answer goes to the configured ground station, none to the asker
        (fsw_host, fsw_port) = next(iter(ground.m.clients))
        other = mavutil.mavlink_connection(
            f"udpout:{fsw_host}:{fsw_port}", source_system=254, source_component=1, dialect="common"
        )
        other.mav.param_request_read_send(1, 1, b"LAT_LIM_YAW", -1)
        assert ground.wait("PARAM_VALUE", param_id="LAT_LIM_YAW").param_value == pytest.approx(3.0)
        ground.m.mav.timesync_send(0, 123_456)
        reply = ground.wait("TIMESYNC", ts1=123_456)
        assert reply.tc1 > 0
        # common.xml's extension fields after tc1, ts1: target_system, target_component of the requester
        payload = bytes(reply.get_msgbuf())[10:-2]
        assert len(payload) == 18 and tuple(payload[16:]) == (255, 190)
        assert other.recv_match(blocking=True, timeout=1.0) is None
        assert ground.command(MAV_CMD_DO_PAUSE_CONTINUE, 1).result == MAV_RESULT_ACCEPTED
        ground.wait("HEARTBEAT", timeout=30, system_status=mav.MAV_STATE_POWEROFF)  # the last packet but its text
        err = _finish(proc)
    finally:
        stop(proc)
        if other is not None:
            other.close()
    assert proc.returncode == 0, err
    while ground.m.recv_match(blocking=True, timeout=0.3) is not None:
        pass
    assert ground.m.mav_count > 1000 and ground.m.mav_loss == 0
    sent = [m for m in _tlog(out / "run.tlog") if m.get_srcSystem() == 1]
    seqs = [m.get_seq() for m in sent]
    assert seqs[0] == 0 and len(seqs) > 256 and all(b == (a + 1) % 256 for a, b in itertools.pairwise(seqs))


def _free_udp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_udpin_only_mavlink_takes_the_stream_over(tmp_path: Path) -> None:
    """udpin: the ground station that spoke MAVLink gets the telemetry; garbage from another port does not divert it."""
    import socket

    port = _free_udp_port()
    out = tmp_path / "udpin"
    proc = _start(out, str(LATERAL), "--duration", "120", "--set", f'mavlink.url="udpin:127.0.0.1:{port}"')
    gs = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{port}", source_system=255, source_component=190, dialect="common"
    )
    junk = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    junk.bind(("127.0.0.1", 0))
    junk.settimeout(2.5)
    try:
        deadline = time.monotonic() + 30
        hb = None
        while hb is None and time.monotonic() < deadline:  # the link sends nothing until it has heard from us
            gs.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            hb = gs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
        assert hb is not None, "no HEARTBEAT from the flight software"
        gs.mav.command_long_send(1, 1, MAV_CMD_DO_PAUSE_CONTINUE, 0, 0, 0, 0, 0, 0, 0, 0)
        assert gs.recv_match(type="COMMAND_ACK", blocking=True, timeout=10).result == MAV_RESULT_ACCEPTED
        junk.sendto(b"not MAVLink at all", ("127.0.0.1", port))
        # held: a STANDBY HEARTBEAT each wall second, still to the ground station, none to the garbage's port
        hb = None
        deadline = time.monotonic() + 5
        while hb is None and time.monotonic() < deadline:
            m = gs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if m is not None and m.system_status == mav.MAV_STATE_STANDBY:
                hb = m
        assert hb is not None, "the stream went elsewhere"
        with pytest.raises(TimeoutError):
            junk.recvfrom(65536)
        gs.mav.command_long_send(1, 1, MAV_CMD_DO_FLIGHTTERMINATION, 0, 1, 0, 0, 0, 0, 0, 0)
        err = _finish(proc)
    finally:
        stop(proc)
        gs.close()
        junk.close()
    assert proc.returncode == 0, err
    rx = _topic(out / "run.mcap", "/mavlink/rx")
    assert any(m["msg"] == "BAD_DATA" for m in rx) and any(m["msg"] == "COMMAND_LONG" for m in rx)


def test_ground_link_that_cannot_open_stops_the_run(tmp_path: Path) -> None:
    """A udpin port in use, an address not this host's: exit 2 before anything starts, the key named."""
    import socket

    out = tmp_path / "busy"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        port = busy.getsockname()[1]
        r = fswemu("run", str(LATERAL), "--out", str(out), "-q", "--set", f'mavlink.url="udpin:127.0.0.1:{port}"')
        assert r.returncode == 2 and "Traceback" not in r.stderr
        (line,) = [x for x in r.stderr.splitlines() if x.startswith("fswemu run:")]
        assert "[mavlink] url" in line and f"port {port} on 127.0.0.1 is in use" in line
        assert not (out / "run.mcap").exists()  # nothing started
        # the link disabled: the port is none of the run's business
        r = fswemu(
            "run", str(LATERAL), "--out", str(out), "-q", "--duration", "1",
            "--set", f'mavlink.url="udpin:127.0.0.1:{port}"', "--set", "mavlink.enabled=false",
        )  # fmt: skip
        assert r.returncode == 0, r.stderr
    r = fswemu("run", str(LATERAL), "--out", str(out), "-q", "--set", 'mavlink.url="udpin:192.0.2.1:14551"')
    assert r.returncode == 2 and "192.0.2.1 is not an address of this host" in r.stderr and "Traceback" not in r.stderr


# -- the parts alone ------------------------------------------------------------------------------------------
def _lateral_executive(*sets: str) -> Any:
    from bus.telemetry import TelemetryLink
    from flight_sw.config import build_flight_software
    from flight_sw.executive.executive import Executive
    from tools.scenario import load_scenario, scenario_catalogue

    scn = load_scenario(LATERAL, list(sets))
    cat = scenario_catalogue(scn.resolved)
    fsw = build_flight_software(scn.resolved, cat)
    return Executive(fsw.schedule, fsw.tasks, cat, fsw.config, lambda _f: None, TelemetryLink(None)), cat


class _Counters(dict[str, int]):
    def __missing__(self, key: str) -> int:
        return 0


def test_task_messages_follow_simulation_time() -> None:
    ex, _cat = _lateral_executive()
    task = ex.tasks["mavlink"]
    assert [i.signal.split(".")[0] for i in task.inputs if i.signal.startswith("NAV")] == []  # no launch vehicle
    assert all(i.optional for i in task.inputs)
    seen: list[tuple[int, str]] = []
    c = _Counters(frame_overruns=2, budget_overruns=3, stale_inputs=70000, malformed_frames=4, safe_mode=0)
    c["peak_frame_exec_ns"] = 2_500_000  # a quarter of the 10 ms frame
    for k in range(21):
        t = k * 100_000_000
        ctx = TaskContext(frame=k * 10 + 5, t_ns=t, values=(0.1,) * len(task.inputs), fresh=(True,) * len(task.inputs))
        ctx.counters = c
        task.step(ctx)
        seen.extend((t, m[0]) for m in task.outbox)
        if t == 1_000_000_000:
            status = next(m for m in task.outbox if m[0] == "SYS_STATUS")[1]
            assert status[3] == 250  # load: peak utilisation in 0.1 %
            assert status[9:13] == (2, 3, 65535, 4)  # frame, budget overruns, stale (saturated), malformed
    beats = [t for t, n in seen if n == "HEARTBEAT"]
    assert beats == [0, 1_000_000_000, 2_000_000_000]
    assert sum(n == "ATTITUDE" for _t, n in seen) == 21  # 10 Hz
    assert [t for t, n in seen if n == "NAMED_VALUE_FLOAT"][:1] == [0]
    assert sum(n == "NAMED_VALUE_FLOAT" for _t, n in seen) == 5 * 9  # 2 Hz x the lateral scenario's 9 values
    ctx = TaskContext(t_ns=2_100_000_000, values=(0.1,) * len(task.inputs), fresh=(False,) * len(task.inputs))
    ctx.counters = c
    task.step(ctx)
    assert "ATTITUDE" not in {m[0] for m in task.outbox}  # stale values are not shown


def test_task_rates_are_checked_against_the_schedule() -> None:
    from bus.schema import ConfigError

    with pytest.raises(ConfigError, match="attitude_hz = 50 is faster than the mavlink task runs"):
        _lateral_executive("mavlink.attitude_hz=50")
    with pytest.raises(ConfigError, match="udpout:HOST:PORT"):
        _lateral_executive('mavlink.url="udpout:localhost"')


def test_parameters_ranges_and_setters() -> None:
    ex, _cat = _lateral_executive()
    table = ParamTable.collect(ex)
    lat = ex.tasks["lateral_law"]
    assert table.value("LAT_LIM_ROLL") == 3.0
    ch = table.set("LAT_LIM_ROLL", 2.0)
    assert (ch.old, ch.new) == (3.0, 2.0) and lat.limits == (2.0, 3.0)
    with pytest.raises(ParamError, match="out of range"):
        table.set("LAT_LIM_ROLL", 5.0)
    with pytest.raises(ParamError, match="whole number"):
        table.set("LAT_GAINSET", 1.5)
    with pytest.raises(ParamError, match="finite"):
        table.set("LAT_LIM_YAW", float("nan"))
    names = [Path(p).name for p in lat.describe()["gain_sets"]]
    assert names == sorted(names) and names[int(table.value("LAT_GAINSET"))] == "lateral_rho_0.json"
    k_before = lat.K
    table.set("LAT_GAINSET", names.index("lateral_rho_100000.json"))
    assert lat.gains.path.name == "lateral_rho_100000.json" and k_before != lat.K
    # budgets: frame 50 holds lateral_law, attitude_ref and housekeeping: 9 ms + 0.5 + 1 > 10 ms
    assert table.set("BUD_LATERAL_LAW", 2000).new == 2000.0
    assert ex.budget_ns("lateral_law") == 2_000_000
    with pytest.raises(ParamError, match="minor frame 50 would hold 10500"):
        table.set("BUD_LATERAL_LAW", 9000)
    assert ex.budget_ns("lateral_law") == 2_000_000


def test_robot_shaper_parameter() -> None:
    from bus.telemetry import TelemetryLink
    from flight_sw.config import build_flight_software
    from flight_sw.executive.executive import Executive
    from tools.scenario import load_scenario, scenario_catalogue

    scn = load_scenario(ROBOT)
    cat = scenario_catalogue(scn.resolved)
    fsw = build_flight_software(scn.resolved, cat)
    ex = Executive(fsw.schedule, fsw.tasks, cat, fsw.config, lambda _f: None, TelemetryLink(None))
    table = ParamTable.collect(ex)
    robot = ex.tasks["robot_joint"]
    for k in range(50):
        ex.run_frame(k, k * ex.period_ns, k * ex.period_ns)
    history = list(robot.filter.history)
    assert table.set("ROB_SHAPER", 1).old == 2.0  # zvd -> zv
    assert robot.cfg["shaper"] == "zv" and robot.drive_msg[3] == 1
    assert robot.filter.history == history[-robot.filter.depth :]  # the command's memory carries over
    table.set("ROB_SHAPER", 0)
    assert robot.filter is None and robot.describe()["shaper"] == "none"
    ex.run_frame(50, 50 * ex.period_ns, 50 * ex.period_ns)


def test_uplink_handler_parameters() -> None:
    h = example_handler()
    gcs = mav.MAVLink(None, 255, 190)
    (a,) = h.handle(gcs.param_request_list_encode(1, 1))
    assert isinstance(a, StreamParams) and a.indices == (0, 1, 2)
    (a,) = h.handle(gcs.param_request_read_encode(1, 1, b"", 1))
    assert isinstance(a, Reply) and a.message[0] == "PARAM_VALUE" and a.message[1][0] == b"LAT_LIM_ROLL"
    (a,) = h.handle(gcs.param_request_read_encode(1, 0, b"ROB_SHAPER", -1))
    assert isinstance(a, Reply) and a.message[1][1:] == (2.0, 9, 3, 2)
    assert h.handle(gcs.param_set_encode(1, 1, b"LAT_LIM_ROLL", 2.0, 9)) == [SetParam("LAT_LIM_ROLL", 2.0)]
    reply, note = h.handle(gcs.param_set_encode(1, 1, b"LAT_LIM_ROLL", 7.0, 9))
    assert isinstance(reply, Reply) and reply.message[1][1] == 3.0  # unchanged
    assert isinstance(note, Note) and note.name == "param_refused" and "out of range" in note.text
    (note,) = h.handle(gcs.param_set_encode(1, 1, b"NO_SUCH", 1.0, 9))
    assert isinstance(note, Note) and "no such parameter" in note.text
    assert h.handle(gcs.param_set_encode(7, 1, b"LAT_LIM_ROLL", 2.0, 9)) == []  # another system's
    (a,) = h.handle(gcs.timesync_encode(0, 123))
    assert a == TimesyncReply(123)
    assert h.handle(gcs.timesync_encode(5, 123)) == []  # a reply to our own request
    assert h.handle(gcs.heartbeat_encode(6, 8, 0, 0, 0)) == []


def _cmd(h: Any, cmd: int, *p: float, confirmation: int = 0) -> list[Any]:
    gcs = mav.MAVLink(None, 255, 190)
    q = [*p, 0, 0, 0, 0, 0, 0, 0][:7]
    return list(h.handle(gcs.command_long_encode(1, 1, cmd, confirmation, *q)))


def _result(actions: list[Any]) -> int:
    (ack,) = [a for a in actions if isinstance(a, Reply) and a.message[0] == "COMMAND_ACK"]
    return int(ack.message[1][1])


def test_uplink_handler_commands() -> None:
    h = example_handler()
    acts = _cmd(h, MAV_CMD_DO_PAUSE_CONTINUE, 0)
    assert _result(acts) == MAV_RESULT_ACCEPTED and Hold() in acts
    h.held = True
    acts = _cmd(h, MAV_CMD_DO_PAUSE_CONTINUE, 1)
    assert _result(acts) == MAV_RESULT_ACCEPTED and Resume() in acts
    assert _result(_cmd(h, MAV_CMD_DO_PAUSE_CONTINUE, 7)) == MAV_RESULT_DENIED
    acts = _cmd(h, MAV_CMD_DO_FLIGHTTERMINATION, 1)
    assert _result(acts) == MAV_RESULT_ACCEPTED and any(isinstance(a, Abort) for a in acts)
    assert _result(_cmd(h, MAV_CMD_DO_FLIGHTTERMINATION, 0)) == MAV_RESULT_DENIED
    assert _result(_cmd(h, 520)) == MAV_RESULT_UNSUPPORTED
    rt = example_handler(realtime=True)
    acts = _cmd(rt, MAV_CMD_DO_PAUSE_CONTINUE, 0)
    assert _result(acts) == MAV_RESULT_DENIED and any(isinstance(a, Note) and "realtime" in a.text for a in acts)


def test_uplink_handler_fault_commands() -> None:
    h = example_handler()
    acts = _cmd(h, MAV_CMD_INJECT_FAULT, OVERRUN, 0.1, 2500, 0)
    (inj,) = [a for a in acts if isinstance(a, Inject)]
    assert inj.fault == {"kind": "overrun", "duration_s": pytest.approx(0.1), "extra_us": 2500.0, "task": "lateral_law"}
    assert inj.extra == {} and inj.command == MAV_CMD_INJECT_FAULT
    # a bus fault names its message by CAN ID: the hub needs the id
    acts = _cmd(h, MAV_CMD_INJECT_FAULT, FAULT_KINDS.index("drop"), 0.5, 0, 256)
    (inj,) = [a for a in acts if isinstance(a, Inject)]
    assert inj.fault["message"] == "AIR_RATES" and inj.extra == {"can_id": 256, "extended": False}
    for bad in ((99,), (OVERRUN, 0.1, 2500, 9), (FAULT_KINDS.index("drop"), 0.5, 0, 12345), (0.5,)):
        acts = _cmd(h, MAV_CMD_INJECT_FAULT, *bad)
        assert _result(acts) == MAV_RESULT_DENIED and not any(isinstance(a, Inject) for a in acts)
        assert any(isinstance(a, Note) and a.name == "command_refused" for a in acts)
    # re-sent with confirmation > 0 (our ACK was lost): answered again, not injected twice
    first = _cmd(h, MAV_CMD_INJECT_FAULT, OVERRUN, 0.1, 2500, 1)
    again = _cmd(h, MAV_CMD_INJECT_FAULT, OVERRUN, 0.1, 2500, 1, confirmation=1)
    assert any(isinstance(a, Inject) for a in first) and not any(isinstance(a, Inject) for a in again)


def test_uplink_handler_survives_any_bytes() -> None:
    import random

    h = example_handler()
    rnd = random.Random(7)
    gcs = mav.MAVLink(None, 255, 190)
    good = gcs.param_request_list_encode(1, 1).pack(gcs)
    for _ in range(300):
        junk = bytes(rnd.randrange(256) for _ in range(rnd.randrange(1, 300)))
        h.feed(junk)
        h.feed(junk[: rnd.randrange(len(junk) + 1)] + good)
    assert h.bad_packets > 0
    assert any(isinstance(a, StreamParams) for a in h.feed(good))


def test_statustext_chunks() -> None:
    assert text_chunks("short") == [b"short"]
    long = "budget_overrun: lateral_law took 3016 µs of its 1000 µs budget in frame 1234, " * 2
    chunks = text_chunks(long)
    assert 1 < len(chunks) <= 4 and all(len(c) <= 50 for c in chunks)
    assert b"".join(chunks).decode().startswith("budget_overrun: lateral_law took 3016 µs")  # whole characters
    assert text_chunks("x" * 100) == [b"x" * 50, b"x" * 50, b""]  # a full last chunk is terminated
    assert text_chunks("y" * 500)[-1].endswith(b"...")


def test_ground_link_check_and_the_fallback_warning(monkeypatch: pytest.MonkeyPatch) -> None:
    """check_ground_link refuses what cannot open; a link lost after the check is a warning of the run."""
    import socket
    from types import SimpleNamespace

    from bus.schema import ConfigError
    from bus.telemetry import TelemetryLink
    from flight_sw.mavlink.link import check_ground_link
    from flight_sw.process import _ground_link, _link_failure
    from tools.run import run_warnings

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        port = busy.getsockname()[1]
        ex, cat = _lateral_executive(f'mavlink.url="udpin:127.0.0.1:{port}"')
        task = ex.tasks["mavlink"]
        with pytest.raises(ConfigError, match=rf"\[mavlink\] url = .*port {port} on 127.0.0.1 is in use"):
            check_ground_link(task)
        # taken between the check and the flight software's start: it flies on, and fswemu run says so
        notes: list[tuple[str, str, int]] = []
        link = _ground_link(ex, task, cat, SimpleNamespace(nodes={}), TelemetryLink(None), None, 0, notes)
        assert link is None and [n[0] for n in notes] == ["mavlink_unavailable"]
        final = _link_failure(notes, task)
        (warning,) = run_warnings({"mavlink": final["mavlink"]}, 500_000)
        assert f"no ground link on udpin:127.0.0.1:{port}: port {port}" in warning
    assert _link_failure([], task) == {} and run_warnings({}, 500_000) == []

    def no_such_host(*_a: Any, **_k: Any) -> Any:
        raise socket.gaierror(socket.EAI_NONAME, "Name or service not known")

    ex, _cat = _lateral_executive('mavlink.url="udpout:gcs.example:14550"')
    monkeypatch.setattr(socket, "getaddrinfo", no_such_host)
    with pytest.raises(ConfigError, match=r"cannot resolve the host 'gcs\.example'"):
        check_ground_link(ex.tasks["mavlink"])
    ex, _cat = _lateral_executive('mavlink.url="udpout:gcs.example:14550"', "mavlink.enabled=false")
    check_ground_link(ex.tasks["mavlink"])  # not opened, not checked


def test_local_ned_is_earth_fixed_from_the_pad() -> None:
    """A point fixed on the Earth stays put in LOCAL_POSITION_NED, however far the Earth has turned."""
    import math

    from flight_sw.apps.mavlink.task import LaunchSite, local_ned

    site = LaunchSite(math.radians(-2.3045), math.radians(65.0996))
    w, lat, az = site.omega, site.latitude, site.azimuth
    k = (math.sin(lat), math.cos(az) * math.cos(lat), math.sin(az) * math.cos(lat))
    r_pad = 6_378_102.0
    # 100 m north, 50 m east, 20 m up of the pad, in L at lift-off (north = (0, cos az, sin az), east = (0, sin az,
    # -cos az), up = x)
    p0 = (r_pad + 20.0, 100 * math.cos(az) + 50 * math.sin(az), 100 * math.sin(az) - 50 * math.cos(az))

    def turned(u: tuple[float, ...], a: float) -> tuple[float, float, float]:
        c, s = math.cos(a), math.sin(a)
        kd = sum(ki * ui for ki, ui in zip(k, u, strict=True)) * (1 - c)
        kxu = (k[1] * u[2] - k[2] * u[1], k[2] * u[0] - k[0] * u[2], k[0] * u[1] - k[1] * u[0])
        return (u[0] * c + kxu[0] * s + k[0] * kd, u[1] * c + kxu[1] * s + k[1] * kd, u[2] * c + kxu[2] * s + k[2] * kd)

    for t in (0.0, 10.0, 600.0):
        r = turned(p0, w * t)
        v = (w * (k[1] * r[2] - k[2] * r[1]), w * (k[2] * r[0] - k[0] * r[2]), w * (k[0] * r[1] - k[1] * r[0]))
        assert math.hypot(*v) > 400.0  # inertially, it moves with the Earth's surface
        n, e, d, vn, ve, vd = local_ned(r, v, t, site, r_pad)
        assert (n, e, d) == pytest.approx((100.0, 50.0, -20.0), abs=1e-6)
        assert (vn, ve, vd) == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)


# -- the link alone, driven frame by frame (lockstep, no plant, no bus) ------------------------------------
class _Bench:
    """A MavlinkLink on the lateral executive, its post-frame hook called here: every call reads the socket
    (20 ms of simulation time apart, and more than 1 ms of wall time)."""

    def __init__(self, url: str) -> None:
        from flight_sw.mavlink.link import MavlinkLink

        self.ex, cat = _lateral_executive(f'mavlink.url="{url}"')
        self.link = MavlinkLink(self.ex, self.ex.tasks["mavlink"], cat)
        self.k = 0

    def frames(self, n: int = 3) -> None:
        time.sleep(0.05)  # what was sent to the link has arrived
        for _ in range(n):
            time.sleep(0.002)
            self.link.after_frame(self.k)
            self.k += 2

    def close(self) -> None:
        self.link.close(self.k * self.ex.period_ns)


def test_udpin_answers_go_to_the_ground_station_that_asked() -> None:
    """udpin, two ground stations: the telemetry follows the last one that spoke, but an answer (PARAM_VALUE,
    COMMAND_ACK, TIMESYNC, the parameter list) goes to the one that asked, even when the other spoke since."""
    port = _free_udp_port()
    bench = _Bench(f"udpin:127.0.0.1:{port}")
    a = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255, source_component=190)
    b = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=254, source_component=190)
    try:
        a.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        bench.frames()
        a.mav.param_request_read_send(1, 1, b"LAT_LIM_ROLL", -1)
        a.mav.command_long_send(1, 1, 520, 0, 0, 0, 0, 0, 0, 0, 0)
        a.mav.timesync_send(0, 4242)
        a.mav.param_request_list_send(1, 1)
        b.mav.heartbeat_send(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)  # b takes the stream over
        bench.frames(6)
        bench.link.replies.append((("STATUSTEXT", (6, b"to the stream", 0, 0)), None))
        bench.frames(1)
        got_a = []
        while (m := a.recv_match(blocking=True, timeout=0.3)) is not None:
            got_a.append(m)
        got_b = []
        while (m := b.recv_match(blocking=True, timeout=0.3)) is not None:
            got_b.append(m)
    finally:
        bench.close()
        a.close()
        b.close()
    kinds_a = [m.get_type() for m in got_a]
    assert kinds_a.count("PARAM_VALUE") == 1 + len(bench.link.params)  # the read, then the whole list
    assert [m.result for m in got_a if m.get_type() == "COMMAND_ACK"] == [MAV_RESULT_UNSUPPORTED]
    assert [m.ts1 for m in got_a if m.get_type() == "TIMESYNC"] == [4242]
    assert {m.get_type() for m in got_b} == {"STATUSTEXT"}  # the stream (its events) goes to b, no answers
    assert any(m.text == "to the stream" for m in got_b) and not any(
        m.get_type() == "STATUSTEXT" and m.text == "to the stream" for m in got_a
    )


def test_bad_bytes_beside_good_packets_are_logged_and_counted(ground: Ground) -> None:
    """A datagram with a bad packet, junk or a cut packet next to a good one: the good one is performed, the
    rest is counted (rx_bad) and logged as BAD_DATA like a wholly bad datagram; a fault command re-sent
    (confirmation 1) gets the ACK the first copy got, FAILED when the fault could not be sent."""
    import socket

    from bus.telemetry import MAV_RX

    h = example_handler()
    gcs = mav.MAVLink(None, 255, 190)
    good = bytes(gcs.param_request_list_encode(1, 1).pack(gcs))
    bad = bytearray(good)
    bad[-1] ^= 0xFF  # its CRC
    for datagram, junk in ((bytes(bad) + good, bytes(bad)), (good + b"junk", b"junk"), (good + good[:7], good[:7])):
        assert [m.get_type() for m in h.parse(datagram)] == ["PARAM_REQUEST_LIST"]
        assert h.bad_data == [junk]
    assert h.parse(good) and h.bad_data == []

    bench = _Bench(f"udpout:127.0.0.1:{ground.port}")
    fsw_port = bench.link.sock.getsockname()[1]
    gcs_out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        gcs_out.sendto(b"junk" + good, ("127.0.0.1", fsw_port))
        gcs_out.sendto(b"nothing but junk", ("127.0.0.1", fsw_port))
        bench.frames()
        assert bench.link.stats["rx_bad"] == 2 and bench.link.stats["rx_packets"] == 1
        log = bytes(bench.link.tel.buffer)
        assert log.count(b"junk") == 2 and b"nothing but junk" in log
        assert bytes([MAV_RX]) in log
        # no bus here: the fault command fails, and its re-sent copy is told so, not ACCEPTED
        for confirmation in (0, 1):
            cmd = gcs.command_long_encode(1, 1, MAV_CMD_INJECT_FAULT, confirmation, OVERRUN, 0.1, 2500, 0, 0, 0, 0)
            gcs_out.sendto(cmd.pack(gcs), ("127.0.0.1", fsw_port))
            bench.frames()
            ack = ground.wait("COMMAND_ACK", timeout=5, command=MAV_CMD_INJECT_FAULT)
            assert ack.result == mav.MAV_RESULT_FAILED
    finally:
        bench.close()
        gcs_out.close()


def test_nothing_is_changed_after_the_ground_ended_the_run() -> None:
    """An abort ends the run at this boundary: a PARAM_SET or a command after it (the same datagram, the same
    read) is refused, not logged as in force from a frame that never runs; a re-sent abort is ACCEPTED again."""
    h = example_handler()
    gcs = mav.MAVLink(None, 255, 190)
    h.ended = True
    acts = h.handle(gcs.param_set_encode(1, 1, b"LAT_LIM_ROLL", 2.5, 9))
    assert not any(isinstance(a, SetParam) for a in acts)
    assert [a.message[1][1] for a in acts if isinstance(a, Reply)] == [3.0]  # the value in force
    assert any(isinstance(a, Note) and a.name == "param_refused" and "the run is ending" in a.text for a in acts)
    acts = _cmd(h, MAV_CMD_DO_PAUSE_CONTINUE, 0)
    assert _result(acts) == MAV_RESULT_DENIED and Hold() not in acts
    acts = _cmd(h, MAV_CMD_DO_FLIGHTTERMINATION, 1)
    assert _result(acts) == MAV_RESULT_ACCEPTED and not any(isinstance(a, Abort) for a in acts)

    port = _free_udp_port()
    bench = _Bench(f"udpout:127.0.0.1:{port}")
    fsw = ("127.0.0.1", bench.link.sock.getsockname()[1])
    import socket

    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(
                bytes(gcs.command_long_encode(1, 1, MAV_CMD_DO_FLIGHTTERMINATION, 0, 1, 0, 0, 0, 0, 0, 0).pack(gcs))
                + bytes(gcs.param_set_encode(1, 1, b"LAT_LIM_YAW", 1.0, 9).pack(gcs)),
                fsw,
            )
        bench.frames(1)
        assert bench.ex.stop_reason is not None and bench.link.params.value("LAT_LIM_YAW") == 3.0
        assert bench.link.stats["param_sets"] == 0 and bench.link.stats["param_refusals"] == 1
        assert b'"param_set"' not in bytes(bench.link.tel.buffer)  # no /fsw/uplink record of a change
    finally:
        bench.close()
