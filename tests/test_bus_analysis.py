"""CAN worst-case response-time analysis (bus/analysis.py) and ``fswemu bus analyze`` (tools/bus_analyze.py).

Hand-worked example, a test of the analysis on random sets against a simulation of arbitration,
and the analysis of robot.toml and lateral.toml against what the emulated bus measures.
"""

from __future__ import annotations

import json
import random
import time
from collections.abc import Sequence
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
from conftest import SCENARIOS, fswemu, load_json

from bus.analysis import ErrorModel, MessageTiming, analyse_bus, bit_time_ns, bus_load
from bus.timing import frame_duration_ns
from flight_sw.executive.task import Output
from tools.bus_analyze import _decimation, analyze_scenario, main_bus_analyze, scenario_catalogue
from tools.scenario import load_scenario

C = 135_000  # one 8-byte standard frame at 1 Mbit/s, worst-case stuffed (bus/timing.py), ns


def _abc(deadline_c: float | None = None) -> list[MessageTiming]:
    d = 0 if deadline_c is None else round(deadline_c * C)
    return [
        MessageTiming("A", 0x10, round(2.5 * C)),
        MessageTiming("B", 0x20, round(3.5 * C), deadline_ns=d),
        MessageTiming("C", 0x30, round(3.5 * C), deadline_ns=d),
    ]


def test_hand_worked_three_messages() -> None:
    """Davis et al. (2007) section 3's example: A (highest), B, C, all C = 1; T_A = 2.5, T_B = T_C = 3.5.

    In units of C (135 µs here), tau_bit = 1/135:

    A: B_A = 1 (a frame of B or C may just have started). No higher priority, so w_A(0) = 1 and
       R_A = 1 + 1 = 2. Busy period t = 1 + ceil(t/2.5) = 2, so Q_A = ceil(2/2.5) = 1.
    B: B_B = 1 (C). w_B(0) = 1 + ceil((w + tau)/2.5): 1 -> 2 -> 2, R_B(0) = 2 + 1 = 3.
       Busy period t = 1 + ceil(t/2.5) + ceil(t/3.5): 1 -> 3 -> 4 -> 5 -> 5, so Q_B = ceil(5/3.5) = 2.
       w_B(1) = 1 + 1 + ceil((w + tau)/2.5): 2 -> 3 -> 4 -> 4, R_B(1) = 4 - 3.5 + 1 = 1.5. R_B = 3.
    C: B_C = 0 (lowest). w_C(0) = ceil((w + tau)/2.5) + ceil((w + tau)/3.5): 0 -> 2 -> 2, R_C(0) = 3.
       That is all the original (single-instance) analysis looks at: R_C = w_C + C_C = 2 + 1 = 3.
       Busy period t = ceil(t/2.5) + 2 ceil(t/3.5): 1 -> 3 -> 4 -> 6 -> 7 -> 7, so Q_C = ceil(7/3.5) = 2.
       w_C(1) = 1 + ceil((w + tau)/2.5) + ceil((w + tau)/3.5): 1 -> 3 -> 4 -> 5 -> 6 -> 6 (at w = 5,
       ceil(5.007/2.5) = 3: tau_bit counts A's release at 5 exactly), R_C(1) = 6 - 3.5 + 1 = 3.5.
       R_C = 3.5: the second instance, queued at 3.5, waits behind A's third frame (released at 5.0
       just as B's second frame ends) and ends at 7.
    """
    res = analyse_bus(_abc())
    assert bit_time_ns(1_000_000) == 1000
    a, b, c = (res.result(n) for n in "ABC")
    assert (a.blocking_ns, b.blocking_ns, c.blocking_ns) == (C, C, 0)
    assert (a.wcrt_ns, b.wcrt_ns, c.wcrt_ns) == (2 * C, 3 * C, round(3.5 * C))
    assert (a.instances, b.instances, c.instances) == (1, 2, 2)
    assert c.busy_period_ns == 7 * C and c.worst_instance == 1
    assert res.schedulable  # R_C = D_C = T_C exactly
    original = analyse_bus(_abc(), single_instance=True)
    assert original.result("C").wcrt_ns == 3 * C
    assert [r.wcrt_ns for r in original.results][:2] == [2 * C, 3 * C]
    # With D = 3.25 the original analysis accepts C and the revised analysis rejects it.
    assert analyse_bus(_abc(3.25), single_instance=True).schedulable
    late = analyse_bus(_abc(3.25))
    assert not late.result("C").schedulable and late.result("B").schedulable
    # And the arbitration itself, simulated from the critical instant, does give 3.5.
    assert _simulate(_abc(), 20 * C)["C"] == round(3.5 * C)


def _simulate(msgs: Sequence[MessageTiming], horizon: int, bitrate: int = 1_000_000) -> dict[str, int]:
    """Non-pre-emptive priority arbitration, every message released at 0, T, 2T, ...: worst response each.

    A frame released at the instant the bus goes free takes part in that arbitration (the tau_bit term).
    """
    frame = {m.name: m.frame_ns(bitrate, 2_000_000) for m in msgs}
    nxt = {m.name: 0 for m in msgs}  # next release
    pending: list[tuple[int, int, str]] = []  # (rank, release, name)
    worst = dict.fromkeys(frame, 0)
    t = 0
    rank = {m.name: m.rank for m in msgs}
    period = {m.name: m.period_ns for m in msgs}
    while t < horizon:
        for n in nxt:
            while nxt[n] <= t:
                pending.append((rank[n], nxt[n], n))
                nxt[n] += period[n]
        if not pending:
            t = min(nxt.values())
            continue
        pending.sort()
        _r, rel, n = pending.pop(0)
        t += frame[n]
        worst[n] = max(worst[n], t - rel)
    return worst


def test_analysis_bounds_simulated_arbitration() -> None:
    """Random sets, released together (the critical instant without jitter): no simulated response above R."""
    rng = random.Random(7)
    for _ in range(40):
        n = rng.randint(2, 6)
        ids = rng.sample(range(1, 0x7FF), n)
        msgs = [
            MessageTiming(f"m{i}", cid, rng.choice((4, 6, 8, 12)) * C // 2, length=rng.choice((0, 2, 8)))
            for i, cid in enumerate(ids)
        ]
        res = analyse_bus(msgs)
        if bus_load(msgs) >= 1:
            assert not res.schedulable
            continue
        sim = _simulate(msgs, 48 * C)
        for r in res.results:
            assert r.wcrt_ns is not None
            assert sim[r.name] <= r.wcrt_ns, (r, msgs)


def test_load_is_sum_of_c_over_t() -> None:
    msgs = [
        MessageTiming("a", 0x10, 2_000_000),
        MessageTiming("b", 0x20, 10_000_000, length=2),
        MessageTiming("c", 0x30, 2_000_000, copies=2, load_period_ns=1_000_000_000, extended=True),
        MessageTiming("d", 0x40, 5_000_000, fd=True, brs=True, length=8),
    ]
    expect = (
        frame_duration_ns(8) / 2e6
        + frame_duration_ns(2) / 10e6
        + 2 * frame_duration_ns(8, extended=True) / 1e9
        + frame_duration_ns(8, fd=True, brs=True) / 5e6
    )
    res = analyse_bus(msgs)
    assert res.load == pytest.approx(expect, rel=1e-12)
    assert bus_load(msgs) == pytest.approx(expect, rel=1e-12)
    assert sum(r.load for r in res.results) == pytest.approx(expect, rel=1e-12)


def test_priority_copies_offset_and_fd() -> None:
    # Standard before extended at the same base ID; the extended frame is lower priority.
    std, ext = MessageTiming("std", 0x123, 10 * C), MessageTiming("ext", 0x123 << 18, 10 * C, extended=True)
    res = analyse_bus([ext, std])
    assert [r.name for r in res.results] == ["std", "ext"]
    with pytest.raises(ValueError, match="same arbitration priority"):
        analyse_bus([std, MessageTiming("dup", 0x123, 10 * C)])
    # Two copies: the second waits for the first; an offset adds to R and nothing else.
    two = analyse_bus([MessageTiming("x", 0x10, 10 * C, copies=2)]).results[0]
    assert two.wcrt_ns == 2 * C and two.c_ns == 2 * C
    shifted = analyse_bus([MessageTiming("x", 0x10, 10 * C, offset_ns=7_000)]).results[0]
    assert shifted.wcrt_ns == 7_000 + C
    # CAN FD with BRS: shorter frames, shorter R.
    fd = analyse_bus([MessageTiming(m.name, m.can_id, m.period_ns, fd=True, brs=True) for m in _abc()])
    r_fd, r_classic = fd.result("C").wcrt_ns, analyse_bus(_abc()).result("C").wcrt_ns
    assert r_fd is not None and r_classic is not None and r_fd < r_classic


def test_error_model_monotone() -> None:
    msgs = [MessageTiming("A", 0x10, 10 * C), MessageTiming("B", 0x20, 20 * C), MessageTiming("C", 0x30, 40 * C)]
    free = analyse_bus(msgs).result("C").wcrt_ns
    assert free == 3 * C  # (B's and) A's frame before it
    rs: list[int | None] = [free]
    for t_error in (1000 * C, 100 * C, 30 * C, 10 * C, 5 * C, 2 * C, C):
        rs.append(analyse_bus(msgs, errors=ErrorModel(t_error)).result("C").wcrt_ns)
    bounded = [r for r in rs if r is not None]
    assert bounded == sorted(bounded) and bounded[-1] > bounded[0]  # R grows with the error rate
    assert rs[-1] is None and rs.index(None) == len(bounded)  # until the level is over 100 %, and stays so
    # One error: an error frame (31 bits) and the longest frame of hep(m) again.
    one = analyse_bus([MessageTiming("A", 0x10, 100 * C)], errors=ErrorModel(1_000 * C))
    assert one.results[0].wcrt_ns == C + 31_000 + C and one.results[0].errors_ns == 31_000 + C
    # A burst on top only adds.
    burst = analyse_bus(msgs, errors=ErrorModel(30 * C, n_burst=2)).result("C").wcrt_ns
    assert burst is not None and rs[3] is not None and burst > rs[3]
    with pytest.raises(ValueError):
        ErrorModel(0)


def test_unschedulable_detection_terminates() -> None:
    t0 = time.perf_counter()
    # Over 100 %: reported at once, for the levels that are over.
    over = analyse_bus([MessageTiming(f"m{i}", 0x10 + i, 3 * C) for i in range(4)])
    assert not over.schedulable
    assert over.results[3].wcrt_ns is None and "utilisation" in over.results[3].reason
    assert over.results[0].schedulable  # the highest level is only 33 % loaded
    # Exactly 100 %: no finite busy period either.
    full = analyse_bus([MessageTiming("a", 0x10, 2 * C), MessageTiming("b", 0x20, 2 * C)])
    assert not full.result("b").schedulable and full.result("b").wcrt_ns is None
    # Just under 100 % with a long busy period: the cap stops it, and says so.
    # A busy period of four instances (44 C) with the cap at one period (11.1 C): the analysis gives up and
    # says so (unschedulable means "not shown schedulable" there); with the default cap it completes.
    near = [MessageTiming("hi", 0x10, round(8 * C / 0.9), copies=8), MessageTiming("lo", 0x20, round(C / 0.09))]
    capped = analyse_bus(near, cap_factor=1).result("lo")
    assert not capped.schedulable and "gave up" in capped.reason and capped.wcrt_ns is None
    full_run = analyse_bus(near).result("lo")
    assert full_run.schedulable and full_run.instances == 4 and full_run.busy_period_ns == 44 * C
    # A large jitter is fine (the response includes it) and still ends.
    jit = analyse_bus([MessageTiming("j", 0x10, 2 * C, jitter_ns=5 * C), MessageTiming("k", 0x20, 4 * C)])
    assert jit.result("j").wcrt_ns == 5 * C + C + C  # J + blocking + C
    assert time.perf_counter() - t0 < 5.0


# -- the scenarios -------------------------------------------------------------------------------------


def _analysis(scenario: Path, sets: Sequence[str] = (), **options: Any) -> dict[str, Any]:
    resolved = load_scenario(scenario, list(sets)).resolved
    return analyze_scenario(resolved, scenario_catalogue(resolved), **options)


@pytest.mark.parametrize("name", ["robot", "lateral"])
def test_measured_latency_within_analysis(name: str, tmp_path: Path) -> None:
    """Every latency the hub measures is within the analysed R; the analysed load is the measured load.

    Load: within 2 % relative (|measured - analysed| <= 0.02 x analysed). They agree to the rounding of
    summary.json: the measured busy time is the same worst-case-stuffed durations over the run's
    minor frames, and over a whole number of housekeeping periods the counts are the analysed rates.
    The lockstep timing (each tick on an idle bus) is exact for the ideal cost model: it is checked
    as a bound too, and it must fit in the tick (else the hub's packet order breaks the bound).
    """
    out = tmp_path / "run"
    r = fswemu("run", str(SCENARIOS / f"{name}.toml"), "--duration", "3", "--out", str(out), "-q", timeout=240)
    assert r.returncode == 0, r.stderr
    summary = load_json(out / "summary.json")
    a = _analysis(SCENARIOS / f"{name}.toml", ["scenario.duration_s=3"])
    assert a["hub_order_ok"] is True and a["lockstep"]["fits"]
    measured = summary["bus"]["messages"]
    assert measured, "no bus traffic measured"
    span_s = summary["sim_time_s"]
    for msg, m in measured.items():
        assert msg in a["messages"], f"{msg} is on the bus but not in the analysed message set"
        an = a["messages"][msg]
        lat = m["latency_us"]["max"]
        assert lat <= an["wcrt_us"], (msg, lat, an)
        assert lat <= an["lockstep_latency_us"], (msg, lat, an)
        # No more frames than the analysed rate allows (the message set's periods are not optimistic).
        assert m["frames"] <= span_s / (an["period_ms"] / 1000) + 1, (msg, m["frames"], an["period_ms"])
    assert summary["bus"]["load_pct"] == pytest.approx(a["load_pct"], rel=0.02)


def test_robot_at_1khz_saturates_classic_can() -> None:
    """The robot at 1 kHz (every period halved): 114 % of 1 Mbit/s; CAN FD at 5 Mbit/s brings it under 50 %."""
    classic = _analysis(SCENARIOS / "robot.toml", period_scale=0.5)
    assert classic["load_pct"] > 100 and not classic["schedulable"]
    assert classic["messages"]["FRAME_DONE"]["wcrt_us"] is None  # no finite busy period
    assert classic["lockstep"]["fits"] is False and classic["hub_order_ok"] is False
    fd2 = _analysis(SCENARIOS / "robot.toml", period_scale=0.5, fd=True, data_bitrate=2_000_000)
    fd5 = _analysis(SCENARIOS / "robot.toml", period_scale=0.5, fd=True, data_bitrate=5_000_000)
    assert classic["load_pct"] > fd2["load_pct"] > fd5["load_pct"]
    assert fd5["load_pct"] < 50 and fd5["lockstep"]["fits"]
    assert all(m["fd"] for m in fd5["messages"].values())
    base = _analysis(SCENARIOS / "robot.toml", breakdown=True)
    # The breakdown scale: schedulable at it, not a little below it.
    s = base["breakdown"]["period_scale"]
    assert _analysis(SCENARIOS / "robot.toml", period_scale=s)["schedulable"]
    assert not _analysis(SCENARIOS / "robot.toml", period_scale=s * 0.99)["schedulable"]


def test_cli_entry_exit_status_and_json(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    assert main_bus_analyze(str(SCENARIOS / "lateral.toml"), as_json=True) == 0
    d = json.loads(capsys.readouterr().out)
    for key in ("messages", "load_pct", "bitrate", "schedulable"):
        assert key in d
    for m in d["messages"].values():
        for key in (
            "period_ms",
            "wcrt_us",
            "deadline_us",
            "c_us",
            "jitter_us",
            "blocking_us",
            "load_pct",
            "schedulable",
        ):
            assert key in m
    assert d["bitrate"] == 1_000_000 and d["messages"]["SYNC"]["period_ms"] == 10
    assert d["ready_bounded"] is True and d["ready_us"] == 675
    # a bus too slow for its traffic: no bound on when the inputs are in, said as such (it printed "0 µs")
    assert main_bus_analyze(str(SCENARIOS / "lateral.toml"), as_json=True, bitrate=10_000) == 1
    slow = json.loads(capsys.readouterr().out)
    assert slow["ready_bounded"] is False and slow["ready_us"] is None
    assert main_bus_analyze(str(SCENARIOS / "robot.toml"), as_json=False, period_scale=0.5) == 1
    assert "MISS" in capsys.readouterr().out
    assert main_bus_analyze(None, as_json=True) in (0, 1)
    assert json.loads(capsys.readouterr().out)["scenario"] is None
    # Bad input: exit 2 and one line naming the file or the key.
    missing = tmp_path / "nope.toml"
    assert main_bus_analyze(str(missing)) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "nope.toml" in err
    assert main_bus_analyze(str(SCENARIOS / "lateral.toml"), sets=["bus.bitrat=5"]) == 2
    assert "bitrat" in capsys.readouterr().err
    assert main_bus_analyze(str(SCENARIOS / "lateral.toml"), bitrate=2_000_000) == 2
    assert "--bitrate" in capsys.readouterr().err
    assert main_bus_analyze(str(SCENARIOS / "lateral.toml"), error_rate=-1.0) == 2
    assert "--error-rate" in capsys.readouterr().err


# -- periods, the breakdown search, injected overruns, where the analysis bounds nothing ----------------------

HZ1000 = """\
minor_frame_hz = 1000
major_frame_s = 1.0
[[activity]]
task = "lateral_law"
rate_hz = 1000
budget_us = 100
[[activity]]
task = "attitude_ref"
divisor = 2
budget_us = 100
[[activity]]
task = "housekeeping"
slot = 3
budget_us = 100
"""


def test_a_task_faster_than_the_catalogue_period_is_analysed_at_its_rate(tmp_path: Path) -> None:
    # lateral_law at 1 kHz sends ACCEL_CMD every 1 ms: analysed at the catalogue's 10 ms, the load was 33.79 %
    # where the run measures 51.34 %
    sched = tmp_path / "hz1000.toml"
    sched.write_text(HZ1000)
    a = _analysis(SCENARIOS / "lateral.toml", [f"executive.schedule={sched}"])
    assert a["messages"]["ACCEL_CMD"]["period_ms"] == 1.0
    assert a["load_pct"] == pytest.approx(51.34, abs=0.01)
    # an output sent every n-th activation keeps the catalogue period while n activations span it ...
    robot = _analysis(SCENARIOS / "robot.toml")
    assert robot["messages"]["ROBOT_DRIVE"]["period_ms"] == 100.0
    # ... and is analysed at n activations where the task is set to send more often
    fast = _analysis(SCENARIOS / "robot.toml", ["robot.drive_every=5"])
    assert fast["messages"]["ROBOT_DRIVE"]["period_ms"] == 10.0


def _declaring(monkeypatch: pytest.MonkeyPatch, task: str, outputs: tuple[Output, ...]) -> None:
    """Builds of the flight software from now on give ``task`` these declared outputs."""
    import flight_sw.config

    build = flight_sw.config.build_flight_software

    def patched(resolved: dict[str, Any], catalogue: Any) -> Any:
        fsw = build(resolved, catalogue)
        fsw.tasks[task].outputs = outputs
        return fsw

    monkeypatch.setattr(flight_sw.config, "build_flight_software", patched)


def test_the_period_of_a_decimated_output_is_what_the_task_declares(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The analysis read decimation from a table keyed by message name (ROBOT_DRIVE: the task's drive_every), so
    # an output declared sent every n-th activation was analysed at every one, and ROBOT_DRIVE by the table
    # whatever the task declared. Now the built task's Output.every is the one source.
    sched = tmp_path / "hz1000.toml"
    sched.write_text(HZ1000)
    _declaring(monkeypatch, "lateral_law", (Output("ACCEL_CMD", every=4),))
    a = _analysis(SCENARIOS / "lateral.toml", [f"executive.schedule={sched}"])
    assert a["messages"]["ACCEL_CMD"]["period_ms"] == 4.0  # 4 activations 1 ms apart, under the catalogue's 10
    monkeypatch.undo()
    robot = tuple(Output(m) for m in ("ROBOT_QREF", "ROBOT_QDREF", "ROBOT_TFF", "ROBOT_GAINS", "ROBOT_DRIVE"))
    _declaring(monkeypatch, "robot_joint", robot)  # ROBOT_DRIVE declared sent at every activation
    assert _analysis(SCENARIOS / "robot.toml")["messages"]["ROBOT_DRIVE"]["period_ms"] == 2.0


def test_a_message_of_several_outputs_is_as_frequent_as_their_activations_together() -> None:
    def fsw(*outputs: tuple[Output, ...]) -> Any:
        return SimpleNamespace(tasks={f"t{i}": SimpleNamespace(outputs=o) for i, o in enumerate(outputs)})

    assert _decimation(fsw((Output("A", every=5), Output("B"))), "A") == 5
    assert _decimation(fsw((Output("B"),)), "A") == 1
    # two senders 5 activations apart each may send one activation apart together
    assert _decimation(fsw((Output("A", every=5),), (Output("A", every=5),)), "A") == 1


@pytest.mark.parametrize("every", [0, -1, True, 2.0])
def test_an_output_sent_every_n_needs_a_whole_n_of_at_least_1(every: Any) -> None:
    with pytest.raises(ValueError, match=r"output ACCEL_CMD: every = .* must be a whole number >= 1"):
        Output("ACCEL_CMD", every=every)


def test_the_breakdown_scale_does_not_depend_on_where_the_search_starts() -> None:
    # from --period-scale 1e9 the search was floored at 1e9 / 2**30 = 0.93: it gave 0.93138, the truth 0.2025
    base = _analysis(SCENARIOS / "lateral.toml", breakdown=True)["breakdown"]["period_scale"]
    high = _analysis(SCENARIOS / "lateral.toml", period_scale=1e9, breakdown=True)["breakdown"]["period_scale"]
    assert base == pytest.approx(0.2025, rel=1e-3) and high == pytest.approx(base, rel=1e-3)


def test_an_overrun_injected_after_the_end_delays_nothing() -> None:
    # 1 ms extra in each of 50 frames from 0.9 s: a 1 s run holds 10 of them, yet all 50 were summed
    def wcrt(duration_s: float, lasting_s: float) -> float:
        inject = f'inject=[{{kind="overrun", task="lateral_law", at_s=0.9, duration_s={lasting_s}, extra_us=1000}}]'
        a = _analysis(SCENARIOS / "lateral.toml", [f"scenario.duration_s={duration_s}", inject])
        return float(a["messages"]["ACCEL_CMD"]["wcrt_us"])

    assert wcrt(1, 0.5) == wcrt(1, 0.1)  # the 10 frames inside the run
    assert wcrt(2, 0.5) - wcrt(1, 0.5) == pytest.approx(40_000)  # the 40 more a longer run holds


def test_the_analysis_says_where_its_wcrt_bounds_nothing() -> None:
    lockstep = _analysis(SCENARIOS / "lateral.toml")
    assert all(m["no_bound"] is None for m in lockstep["messages"].values())
    realtime = _analysis(SCENARIOS / "lateral.toml", ["scenario.mode=realtime"])
    assert all("realtime" in m["no_bound"] for m in realtime["messages"].values())
    # 50x slower, all.toml's CPU is loaded beyond its minor frames: no queuing bound, for any frame
    slow = _analysis(SCENARIOS / "all.toml", ["executive.cpu_scale=50"])
    assert all(m["no_bound"] for m in slow["messages"].values())
    assert slow["messages"]["ACCEL_CMD"]["no_bound"] == slow["messages"]["ACCEL_CMD"]["reason"]


def test_a_message_queued_while_the_previous_tick_is_still_on_the_wire_has_no_bound(
    capsys: pytest.CaptureFixture[str],
) -> None:
    # lateral at a 1 kHz minor frame: the tick with the 10 ms sensors and ACCEL_CMD ends at 1,350 µs, so the next
    # tick's SYNC, ATT_REF and FRAME_DONE wait behind its leftover whatever their IDs (the hub's packet order).
    # SYNC's R = 270 µs was reported as a bound; the sensors, queued on a tick the bus is idle at, keep theirs.
    sets = [f"executive.schedule={json.dumps(str(SCENARIOS.parent / 'schedules' / 'bench_1khz.toml'))}"]
    a = _analysis(SCENARIOS / "lateral.toml", sets)
    assert a["lockstep"]["fits"] is False
    m = a["messages"]
    for name in ("SYNC", "ATT_REF", "FRAME_DONE"):
        assert m[name]["no_bound"] and "does not fit in the 1000 µs minor frame" in m[name]["no_bound"], name
    for name in ("PILOT_INPUT", "AIR_RATES", "AIR_DATA", "ACCEL_CMD"):
        assert m[name]["no_bound"] is None, name
    main_bus_analyze(str(SCENARIOS / "lateral.toml"), sets=sets)
    out = capsys.readouterr().out
    assert "no bound: SYNC, ATT_REF, FRAME_DONE: lockstep: a tick's traffic" in out
    assert next(ln for ln in out.splitlines() if ln.startswith("SYNC ")).endswith("no bound")
