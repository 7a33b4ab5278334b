"""Fault injection: the catalogue's table, the hub's packet rewriting, the input monitors, the plant's
sensor faults, and every fault flown end to end (detected, logged, handled, log complete)."""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import time
from pathlib import Path

import pytest
from conftest import fswemu, start_fswemu, stop

from bus.catalogue import load_catalogue
from bus.faults import FAULT_KINDS, FaultError, fault_from_command, parse_fault
from bus.hubfaults import CAN_ERR_BUSOFF, CAN_ERR_PROT, BusFaultEngine, build_packet, parse_records
from bus.model import BusModel
from bus.schema import ConfigError
from bus.wire import FLAG_ERROR, MAX_PACKET
from flight_sw.config import build_flight_software
from flight_sw.executive.inputs import R_FROZEN, R_INVALID, R_RANGE, R_STEP, MessageMonitor, MonitorConfig
from sim_plant.faults import PlantFaults
from tools import faults as fault_tool
from tools.runlog.reader import iter_topic_data
from tools.scenario import load_scenario

REPO = Path(__file__).resolve().parents[1]
CAT = load_catalogue()
RATES = CAT.message("AIR_RATES")
DATA = CAT.message("AIR_DATA")
SYNC = CAT.message("SYNC")


# -- the table -----------------------------------------------------------------------------------------
def test_every_kind_has_a_case_in_the_catalogue_run() -> None:
    assert {c.fault["kind"] for c in fault_tool.CASES} == set(FAULT_KINDS)


@pytest.mark.parametrize(
    ("raw", "says"),
    [
        ({"kind": "melt"}, "kind = 'melt' is not a fault kind"),
        ({"kind": "drop", "at_s": 1.0}, "needs message"),
        ({"kind": "drop", "message": "AIR_RATES", "bias": 1.0}, "unknown key 'bias'"),
        ({"kind": "drop", "message": "FRAME_DONE"}, "lockstep handshake"),
        ({"kind": "delay", "message": "AIR_RATES", "delay_ms": -1.0}, "delay_ms = -1.0 must be >= 0"),
        ({"kind": "corrupt", "message": "AIR_RATES", "attempts": 40}, "attempts = 40 must be 1..32"),
        ({"kind": "bias", "message": "AIR_RATES", "signal": "q", "bias": 1.0}, "signal = 'q' is not a signal of"),
        ({"kind": "noise", "message": "AIR_RATES", "sigma": math.nan}, "must be a finite number"),
        ({"kind": "bus_off", "node": "ground"}, "node = 'ground' is not on the bus"),
        ({"kind": "drop", "message": "AIR_RATES", "duration_s": 1e300}, "duration_s = 1e+300 is longer than any run"),
        ({"kind": "delay", "message": "AIR_RATES", "delay_ms": 1e12}, "delay_ms = 1000000000000.0 is longer than any"),
    ],
)
def test_bad_faults_are_refused_with_the_key(raw: dict, says: str) -> None:
    signals = {m.name: [s.name for s in m.signals if s.name != "counter"] for m in CAT.messages}
    with pytest.raises(FaultError, match="fault") as ei:
        parse_fault(raw, "fault", messages=[m.name for m in CAT.messages], signals=signals, nodes=("fsw", "plant"))
    assert says in str(ei.value)


def test_the_mavlink_fault_command_maps_to_a_fault_table() -> None:
    by_id = {m.frame_id: m.name for m in CAT.messages}
    drop = fault_from_command([FAULT_KINDS.index("drop"), 0.5, 0, RATES.frame_id], by_id, {}, [])
    assert drop == {"kind": "drop", "duration_s": 0.5, "message": "AIR_RATES"}
    over = fault_from_command([FAULT_KINDS.index("overrun"), 0, 3000, 1], by_id, {}, ["lateral_law", "housekeeping"])
    assert over["task"] == "housekeeping" and over["extra_us"] == 3000
    parse_fault(over, "cmd", tasks=["lateral_law", "housekeeping"])
    with pytest.raises(FaultError, match="param1"):
        fault_from_command([99, 0, 0, 0], by_id, {}, [])
    with pytest.raises(FaultError, match="param4"):
        fault_from_command([FAULT_KINDS.index("drop"), 0, 0, 0x7FF], by_id, {}, [])


def test_scenario_faults_are_checked_against_the_catalogue(tmp_path: Path) -> None:
    scn = load_scenario(REPO / "scenarios" / "lateral.toml").resolved
    scn["inject"] = [{"kind": "stuck", "at_s": 1.0, "message": "ACCEL_CMD"}]
    with pytest.raises(ConfigError, match=r"\[\[inject\]\] #0: message = 'ACCEL_CMD' is not a plant sensor"):
        build_flight_software(scn, CAT)
    scn["inject"] = [{"kind": "drop", "message": "AIR_RATES"}]
    with pytest.raises(ConfigError, match="needs at_s"):
        build_flight_software(scn, CAT)
    scn["inject"] = []
    scn["monitor"] = {"max_step": {"AIR_RATES.q": 0.1}}
    with pytest.raises(ConfigError, match=r"\[monitor\] max_step.AIR_RATES.q"):
        build_flight_software(scn, CAT)


# -- the hub ----------------------------------------------------------------------------------------------
def _packet(t_ns: int, *msgs: tuple[object, tuple[float, ...]]) -> bytearray:
    return build_packet(2, [(t_ns, m.frame_id, 0, m.encode_c(v, 0)) for m, v in msgs])  # type: ignore[attr-defined]


def _engine(kind: str, **kw: object) -> BusFaultEngine:
    eng = BusFaultEngine(BusModel(), frozenset({SYNC.frame_id, CAT.message("FRAME_DONE").frame_id}))
    node_id = kw.pop("node_id", None)
    raw = {"kind": kind, "at_s": 1.0, "duration_s": 0.1, **kw}
    msg = kw.get("message")
    key = CAT.message(str(msg)).frame_id if msg else None
    eng.add(parse_fault(raw), key=key, node_id=node_id if isinstance(node_id, int) else None)
    return eng


def _ids(packets: list[tuple[int, bytearray]]) -> list[list[int]]:
    return [[r[1] for r in parse_records(p, len(p))] for _s, p in packets]


def test_drop_removes_only_that_message_inside_the_window_and_leaves_sync_alone() -> None:
    eng = _engine("drop", message="AIR_RATES")
    pkt = _packet(900_000_000, (SYNC, (90, 2, 0)), (RATES, (0.1, 0.2)))
    assert _ids(eng.process(pkt, len(pkt), 2)) == [[SYNC.frame_id, RATES.frame_id]]  # before the window
    pkt = _packet(1_000_000_000, (SYNC, (100, 2, 0)), (RATES, (0.1, 0.2)), (DATA, (0.0, 0.0)))
    during = eng.process(pkt, len(pkt), 2)
    assert _ids(during) == [[SYNC.frame_id, DATA.frame_id]]
    assert eng.notices[0]["state"] == "start" and eng.notices[0]["t_ns"] == 1_000_000_000
    pkt = _packet(1_100_000_000, (RATES, (0.1, 0.2)))
    after = eng.process(pkt, len(pkt), 2)
    assert _ids(after) == [[RATES.frame_id]] and not eng.armed and eng.notices[-1]["state"] == "end"


def test_corrupt_puts_error_frames_before_the_retransmission() -> None:
    eng = _engine("corrupt", message="AIR_RATES", attempts=2)
    pkt = _packet(1_000_000_000, (RATES, (0.1, 0.2)))
    out = eng.process(pkt, len(pkt), 2)
    recs = parse_records(out[0][1], len(out[0][1]))
    assert [(r[1], r[2] & FLAG_ERROR) for r in recs] == [(CAN_ERR_PROT, FLAG_ERROR)] * 2 + [(RATES.frame_id, 0)]


def test_delay_holds_the_frame_until_a_packet_at_its_release_time() -> None:
    eng = _engine("delay", message="AIR_RATES", delay_ms=30.0)
    pkt = _packet(1_000_000_000, (RATES, (0.1, 0.2)))
    assert _ids(eng.process(pkt, len(pkt), 2)) == []
    pkt = _packet(1_020_000_000, (DATA, (0.0, 0.0)))
    assert _ids(eng.process(pkt, len(pkt), 2)) == [[DATA.frame_id]]
    pkt = _packet(1_030_000_000, (DATA, (0.0, 0.0)))
    out = eng.process(pkt, len(pkt), 2)
    assert _ids(out) == [[RATES.frame_id], [DATA.frame_id]]
    assert parse_records(out[0][1], len(out[0][1]))[0][0] == 1_030_000_000  # queued at its release


def test_babble_fills_the_window_with_back_to_back_frames() -> None:
    eng = _engine("babble")
    pkt = _packet(1_000_000_000, (RATES, (0.1, 0.2)))
    out = eng.process(pkt, len(pkt), 2)
    burst = parse_records(out[0][1], len(out[0][1]))
    d = BusModel().duration_ns(8, 0)
    assert out[0][0] == 15 and len(burst) == 100_000_000 // d and burst[1][0] - burst[0][0] == d
    assert _ids(out[1:]) == [[RATES.frame_id]]


def test_a_babble_id_past_11_bits_is_sent_as_29_bit_frames() -> None:
    from bus.wire import FLAG_EXTENDED

    eng = _engine("babble", id=0x18DAF110)
    pkt = _packet(1_000_000_000, (RATES, (0.1, 0.2)))
    out = eng.process(pkt, len(pkt), 2)
    burst = parse_records(out[0][1], len(out[0][1]))
    d = BusModel().duration_ns(8, FLAG_EXTENDED)
    assert all(r[1] == 0x18DAF110 and r[2] & FLAG_EXTENDED for r in burst) and burst[1][0] - burst[0][0] == d


def test_a_long_babble_comes_in_packets_that_fit_a_datagram() -> None:
    eng = BusFaultEngine(BusModel())
    eng.add(parse_fault({"kind": "babble", "at_s": 0.0, "duration_s": 2.0}))
    pkt = _packet(0, (RATES, (0.1, 0.2)))
    out = eng.process(pkt, len(pkt), 2)
    assert len(out) > 2 and all(len(p) <= MAX_PACKET for _s, p in out)
    assert sum(len(parse_records(p, len(p))) for _s, p in out[:-1]) == 2_000_000_000 // BusModel().duration_ns(8, 0)


def test_bus_off_silences_the_node_and_tells_only_it() -> None:
    eng = _engine("bus_off", node="plant", node_id=2)
    pkt = _packet(1_000_000_000, (SYNC, (100, 1, 0)), (RATES, (0.1, 0.2)))
    out = eng.process(pkt, len(pkt), 2)
    assert out[0][0] == -3 and parse_records(out[0][1], len(out[0][1]))[0][1] == CAN_ERR_BUSOFF
    assert _ids(out[1:]) == [[SYNC.frame_id]]  # the handshake still gets through


# -- the monitors -------------------------------------------------------------------------------------------
def test_monitor_full_scale_range_step_and_frozen() -> None:
    cfg = MonitorConfig(
        range={"AIR_RATES.p": (-2.0, 2.0)}, max_step={"AIR_RATES.p": 0.1}, frozen_frames={"AIR_RATES": 3}
    )
    m = MessageMonitor(RATES, cfg)

    def check(p: float, r: float = 0.0, c: int = 0) -> int:
        vals = RATES.decode(RATES.encode_c((p, r), c))
        return m.check(vals, RATES.encode_c((p, r), c))[0]

    assert check(0.1, 0.01, 0) == 0
    assert check(-3.2768, 0.02, 1) == R_INVALID  # the not-available pattern
    assert check(2.5, 0.03, 2) == R_RANGE
    assert check(0.9, 0.04, 3) == R_STEP  # a spike ...
    assert check(0.12, 0.05, 4) == 0  # ... not confirmed: the next good sample passes
    assert check(0.5, 0.06, 5) == R_STEP
    assert check(0.52, 0.07, 6) == 0  # a real change: the second sample confirms it
    assert [check(0.52, 0.07, c) for c in (7, 8, 9, 10)] == [0, 0, R_FROZEN, R_FROZEN]  # counter aside, frozen
    assert check(0.53, 0.07, 11) == 0


# -- the plant's faults --------------------------------------------------------------------------------------
def test_plant_sensor_faults() -> None:
    events: list[tuple[int, str, str, int]] = []
    pf = PlantFaults(CAT, 7, lambda *e: events.append(e))
    pf.add({"kind": "stale", "at_s": 0.02, "duration_s": 0.01, "message": "AIR_RATES"}, "t", 0)
    pf.add({"kind": "nan", "at_s": 0.04, "duration_s": 0.01, "message": "AIR_DATA", "signal": "a_y"}, "t", 0)
    pf.add({"kind": "stuck", "at_s": 0.06, "duration_s": 0.02, "message": "AIR_RATES"}, "t", 0)
    pf.begin_tick(10_000_000)
    v, c, resend = pf.sensor(RATES, (0.1, 0.2), 10_000_000, 5)
    assert resend is None and c == 5
    pf.sent("AIR_RATES", RATES.encode_c(v, c), c)
    pf.begin_tick(20_000_000)
    v, c, resend = pf.sensor(RATES, (0.3, 0.4), 20_000_000, 6)
    assert resend == RATES.encode_c((0.1, 0.2), 5) and c == 5  # the very same frame again
    v, _c, _r = pf.sensor(DATA, (0.1, 0.2), 40_000_000, 0)
    assert v[0] == -3.2768 and v[1] == 0.2
    assert pf.sensor(RATES, (0.5, 0.6), 60_000_000, 0)[0] == [0.5, 0.6]
    assert pf.sensor(RATES, (0.7, 0.8), 70_000_000, 0)[0] == [0.5, 0.6]
    assert [e[1] for e in events] == ["injected_stale"]  # begin_tick reports what starts at a tick


def test_sync_noise_is_seeded() -> None:
    def ticks(seed: int) -> list[int | None]:
        pf = PlantFaults(CAT, seed, lambda *e: None)
        pf.add({"kind": "sync_noise", "at_s": 0.0, "duration_s": 1.0, "spread": 50}, "t", 0)
        return [pf.sync_tick(k, k * 10_000_000) for k in range(20)]

    assert ticks(1) == ticks(1) and ticks(1) != ticks(2)
    assert all(t != k for k, t in enumerate(ticks(1)))


# -- end to end -----------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def catalogue_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, fault_tool.CaseResult]:
    results = fault_tool.run_catalogue(tmp_path_factory.mktemp("faults"), progress=False)
    return {r.case.name: r for r in results}


@pytest.mark.parametrize("name", [c.name for c in fault_tool.CASES])
def test_every_fault_is_detected_logged_and_handled(name: str, catalogue_run: dict[str, fault_tool.CaseResult]) -> None:
    r = catalogue_run[name]
    assert r.passed, f"{name}: {'; '.join(r.problems)}"
    assert r.complete and r.frames_logged >= r.frames_run > 0


def test_the_doc_is_generated_from_the_run(catalogue_run: dict[str, fault_tool.CaseResult]) -> None:
    text = fault_tool.render_doc(list(catalogue_run.values()))
    assert text.count("\n| `") == len(fault_tool.CASES) and "FAILED" not in text
    assert "traffic bit-identical" in text


@pytest.mark.parametrize("name", [c.name for c in fault_tool.CASES])
def test_fault_runs_replay_bit_exact(name: str, catalogue_run: dict[str, fault_tool.CaseResult]) -> None:
    # The monitors and the SYNC checks are functions of the frames received: replay must repeat them exactly.
    # bus_off of the fsw: what it sent while its controller was off never reached the bus, so the log lacks
    # it; those frames are set aside (by their queue time, inside the logged bus-off window), the rest match.
    mcap = catalogue_run[name].mcap
    r = fswemu("replay", str(mcap), "--json", timeout=300)
    rep = json.loads(r.stdout)
    assert r.returncode == 0 and rep["bit_exact"], rep.get("first_divergence")
    assert (rep["replayed_while_bus_off"] > 0) == (name == "bus_off")


def _digest(mcap: Path) -> list[str]:
    return [d.decode() for _t, _n, d in iter_topic_data(mcap, ["/can/frames"])]


def test_a_fault_run_is_reproducible(tmp_path: Path) -> None:
    inject = (
        'inject=[{kind="noise",at_s=0.5,duration_s=0.3,message="AIR_RATES",sigma=0.2},'
        '{kind="sync_noise",at_s=1.0,duration_s=0.1},{kind="corrupt",at_s=1.2,duration_s=0.1,message="AIR_DATA"}]'
    )
    outs = []
    for i in range(2):
        out = tmp_path / str(i)
        r = fswemu("run", "scenarios/lateral.toml", "--duration", "2", "--set", inject, "--out", str(out), timeout=120)
        assert r.returncode == 0, r.stderr
        outs.append(_digest(out / "run.mcap"))
    assert outs[0] == outs[1] and len(outs[0]) > 500


def _start_run(out: Path, *args: str) -> subprocess.Popen[str]:
    """A lateral run in the background, as a user starts one; returns once it is under way (its run.json
    written, then a second more)."""
    run = start_fswemu("run", "scenarios/lateral.toml", *args, "--out", str(out))
    deadline = time.monotonic() + 20
    while not (out / "run.json").exists() and time.monotonic() < deadline and run.poll() is None:
        time.sleep(0.05)
    time.sleep(1.0)
    return run


def test_fswemu_inject_at_run_time(tmp_path: Path) -> None:
    out = tmp_path / "rt"
    run = _start_run(out, "--mode", "realtime", "--duration", "8")
    try:
        inj = fswemu("inject", str(out), "drop", "--message", "AIR_RATES", "--duration", "0.2", timeout=30)
        assert inj.returncode == 0, inj.stderr
        assert "handed to the hub" in inj.stdout
        bad = fswemu("inject", str(out), "drop", "--message", "NO_SUCH", "--duration", "0.2", timeout=30)
        assert bad.returncode == 2 and "NO_SUCH" in bad.stderr
        over = fswemu("inject", str(out), "overrun", "--task", "lateral_law", "--extra-us", "12000", timeout=30)
        assert over.returncode == 0, over.stderr
        assert run.wait(timeout=60) == 0, run.stderr.read() if run.stderr else ""
    finally:
        stop(run)  # only after a failed assertion: the run ends by itself
    names = [json.loads(d)["name"] for _t, _n, d in iter_topic_data(out / "run.mcap", ["/run/events", "/fsw/events"])]
    assert "injected_drop" in names and "fault_armed" in names and "injected_overrun" in names
    # what only the run knows, checked from its directory before anything is sent: its schedule's tasks,
    # its plant's messages, its end (the owner would refuse them too, but only in its log)
    for args, says in (
        (["overrun", "--task", "nope", "--extra-us", "10"], "task = 'nope'"),
        (["stale", "--message", "ROBOT_JOINTS"], "this run's plant does not send ROBOT_JOINTS"),
        (["drop", "--message", "AIR_RATES", "--at", "100"], "--at 100 s is at or after the run's end (8 s)"),
        (["drop", "--message", "AIR_RATES"], "that run has ended (its summary.json is written)"),
        (["drop", "--message", "AIR_RATES", "--timeout", "0"], "--timeout 0: must be more than 0 s"),
    ):
        r = fswemu("inject", str(out), *args, timeout=30)
        assert r.returncode == 2 and says in r.stderr, r.stderr


def test_a_run_time_overrun_in_lockstep_replays_bit_exact(tmp_path: Path) -> None:
    # The extra CPU moves the lockstep output times; replay re-applies it from its /fsw/uplink record.
    out = tmp_path / "ls"
    run = _start_run(out, "--duration", "200", "-q")
    try:
        inj = fswemu(
            "inject",
            str(out),
            "overrun",
            "--task",
            "lateral_law",
            "--extra-us",
            "15000",
            "--duration",
            "0.05",
            timeout=30,
        )
        assert inj.returncode == 0, inj.stderr
        assert run.wait(timeout=120) == 0, run.stderr.read() if run.stderr else ""
    finally:
        stop(run)  # only after a failed assertion: the run ends by itself
    s = json.loads((out / "summary.json").read_text())
    assert s["counters"]["injected_faults"] == 5  # 0.05 s of 10 ms frames
    r = fswemu("replay", str(out / "run.mcap"), "--json", timeout=300)
    rep = json.loads(r.stdout)
    assert r.returncode == 0 and rep["bit_exact"], rep.get("first_divergence")


def test_faults_only_a_case_that_does_not_exist_is_refused(tmp_path: Path) -> None:
    r = fswemu("faults", "--only", "nosuch", "--out", str(tmp_path / "f"), timeout=60)
    assert r.returncode == 2 and "--only nosuch: no such case (cases: drop, corrupt," in r.stderr


def test_a_case_whose_run_leaves_no_summary_fails_saying_why_and_the_others_go_on(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A child that ends without summary.json (killed, refused, an --out it cannot write) used to take the whole
    # catalogue down with it; here the drop case's child refuses its --set and exits 2 before writing anything.
    real = fault_tool._run

    def run(out: Path, sets: tuple[str, ...], mode: str, duration_s: float) -> dict[str, object]:
        return real(out, (*sets, "nosuch.key=1") if out.name == "drop" else sets, mode, duration_s)

    monkeypatch.setattr(fault_tool, "_run", run)
    results = {r.case.name: r for r in fault_tool.run_catalogue(tmp_path, ["drop", "corrupt"], progress=False)}
    drop = results["drop"]
    assert not drop.passed and drop.problems == [
        "the run failed: fswemu run exited with status 2, no summary.json: "
        "fswemu run: --set nosuch.key: unknown section 'nosuch'"
    ]
    assert results["corrupt"].passed, results["corrupt"].problems
    assert "FAILED: the run failed" in fault_tool.render_doc(list(results.values()))


def test_a_failed_clean_run_fails_its_mode_s_cases_and_the_cli_reports_them(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(fault_tool, "SCENARIO", tmp_path / "gone.toml")  # every child refuses it, writing nothing
    a = argparse.Namespace(doc=None, only=["drop", "plant_stall_realtime"], out=str(tmp_path / "f"), json=True)
    assert fault_tool.cmd_faults(a) == 1
    out = capsys.readouterr()
    rows = {r["name"]: r for r in json.loads(out.out[: out.out.rindex("]") + 1])}
    for name, mode in (("drop", "lockstep"), ("plant_stall_realtime", "realtime")):
        assert not rows[name]["passed"]
        (why,) = rows[name]["problems"]
        assert why.startswith(f"not run: the clean {mode} run to compare with failed: fswemu run exited with status 2")
        assert "gone.toml: scenario file not found" in why
    assert "FAILED: drop, plant_stall_realtime" in out.err


def test_faults_doc_that_cannot_be_written_is_refused_before_the_runs(tmp_path: Path) -> None:
    for doc, says in ((tmp_path / "no" / "faults.md", "no directory"), (tmp_path, "is a directory")):
        r = fswemu("faults", "--doc", str(doc), "--out", str(tmp_path / "f"), timeout=60)
        assert r.returncode == 2 and r.stderr.startswith(f"fswemu faults: --doc {doc}: {says}"), r.stderr
        assert r.stderr.count("\n") == 1 and not (tmp_path / "f").exists()  # one line, and nothing run


def test_ctrl_c_lets_the_case_in_flight_close_its_log_and_keeps_the_cases_done(tmp_path: Path) -> None:
    import os
    import signal

    from conftest import wait_for

    from tools.runlog.reader import read_summary

    out = tmp_path / "f"
    proc = start_fswemu("faults", "--only", "drop", "--only", "corrupt", "--json", "--out", str(out))
    try:
        # the second case's run under way (its run.json is written once its log is open): the first is judged
        wait_for(lambda: (out / "corrupt" / "run.json").exists() or proc.poll() is not None, 240, "case corrupt")
        assert proc.poll() is None, proc.communicate()
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C at the terminal: the whole group, the case's run too
        stdout, err = proc.communicate(timeout=60)
    finally:
        stop(proc)
    assert proc.returncode == 130, err
    last = err.strip().splitlines()[-1]
    assert last.startswith("fswemu faults: interrupted (Ctrl-C) in case corrupt (2/2); 1 case(s) done, "), err
    assert f"their runs are in {out}; its run closed its log and exited with status 130: " in last, last
    assert "Traceback" not in err and "faults detected, logged and handled" not in stdout
    assert [r["name"] for r in json.loads(stdout)] == ["drop"]  # what was judged, as --json gives it
    # the run in flight was let close its log: complete, its summary written; the judged case's run is kept
    assert read_summary(out / "corrupt" / "run.mcap").complete
    assert (out / "corrupt" / "summary.json").exists() and (out / "drop" / "summary.json").exists()
