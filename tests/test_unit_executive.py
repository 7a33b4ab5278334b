"""flight_sw/executive/executive.py Executive, in process, built from the repository's lateral scenario.

``send`` collects packets in a list; inputs are fed through ``ex.inputs.ingest`` with packets
stamped as the hub would; frames are run with ``ex.run_frame`` / ``ex.apply_plan``.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bus.catalogue import Catalogue, load_catalogue
from bus.telemetry import JSON_BODY, REC_EVENT, RecordReader, TelemetryLink
from bus.wire import FLAG_EXTENDED, FRAME_HEADER, PACKET_HEADER, PKT_FRAMES
from flight_sw.apps.lateral.law import control
from flight_sw.config import build_flight_software
from flight_sw.executive.executive import Executive, Injection
from flight_sw.executive.lateness import LatenessPolicy, Plan, plan
from flight_sw.executive.task import EVENT_ERROR, EVENT_INFO, EVENT_WARNING, Output, Task, TaskContext
from tools.scenario import load_scenario

REPO = Path(__file__).resolve().parent.parent
P = 10_000_000  # minor frame, ns
RX = 200_000  # sensor frames delivered 0.2 ms into the frame
READY = 500_000  # the frame's inputs are in 0.5 ms into the frame

CAT: Catalogue = load_catalogue()
RESOLVED = load_scenario(REPO / "scenarios" / "lateral.toml").resolved
# The synthetic frames here repeat their payloads: the shipped stuck-sensor monitor would refuse them.
RESOLVED["monitor"] = {k: v for k, v in RESOLVED.get("monitor", {}).items() if k != "frozen_frames"}
# These tests check the law u_c = G z on the values the bus carried; the default feed-through
# handling ("solve") is checked on its own below.
RESOLVED["lateral_law"]["feedthrough"] = "delay"


class CaptureLink(TelemetryLink):
    """A TelemetryLink(None) that keeps what it would have sent, so events can be read back."""

    def __init__(self) -> None:
        super().__init__(None)
        self.sent = bytearray()

    def flush(self) -> None:
        self.sent += self._buf
        self._buf.clear()

    def events(self) -> list[dict[str, Any]]:
        self.flush()
        rr = RecordReader()
        rr.feed(bytes(self.sent))
        out = []
        for rec in rr:
            if rec[0] == REC_EVENT:
                _rtype, t_ns = JSON_BODY.unpack_from(rec, 0)
                ev = json.loads(rec[JSON_BODY.size :])
                ev["t_ns"] = t_ns
                out.append(ev)
        return out


class Rig:
    def __init__(
        self,
        injections: Sequence[Injection] = (),
        tasks: dict[str, Task] | None = None,
        **config: Any,
    ) -> None:
        self.fsw = build_flight_software(RESOLVED, CAT)
        self.sent: list[list[tuple[int, int, int, bytes]]] = []
        self.link = CaptureLink()
        cfg = dataclasses.replace(self.fsw.config, **config)
        self.ex = Executive(
            self.fsw.schedule,
            {**self.fsw.tasks, **(tasks or {})},
            CAT,
            cfg,
            self.sent.append,
            self.link,
            injections=injections,
        )
        self._ctr = 0

    def feed(self, k: int, pilot: tuple[float, float] = (0.0, 0.0), z: Sequence[float] = (0.0, 0.0, 0.0, 0.0)) -> None:
        """The plant's sensor frames of tick k, delivered RX after the tick starts."""
        t = k * P + RX
        c = self._ctr
        self._ctr = (c + 1) & 0xF
        frames = [
            (CAT.message("PILOT_INPUT"), pilot),
            (CAT.message("AIR_RATES"), (z[0], z[1])),
            (CAT.message("AIR_DATA"), (z[2], z[3])),
        ]
        parts = [PACKET_HEADER.pack(PKT_FRAMES, 1, len(frames))]
        for i, (m, vals) in enumerate(frames):
            data = m.encode_c(vals, c)
            parts.append(FRAME_HEADER.pack(t + i * 135_000, k * P, 3 * k + i, m.frame_id, 0, len(data), 1, 0) + data)
        assert self.ex.inputs.ingest(b"".join(parts)) == 3

    def run(self, k: int, start: int = 0, ready: int = READY) -> list[tuple[str, dict[str, float], int]]:
        self.ex.run_frame(k, k * P + start, k * P + ready)
        return decode(self.sent[-1])

    def run_fed(self, frames: range) -> None:
        for k in frames:
            self.feed(k)
            self.run(k)


def decode(pkt: list[tuple[int, int, int, bytes]]) -> list[tuple[str, dict[str, float], int]]:
    out = []
    for tq, can_id, flags, data in pkt:
        m = CAT.lookup(can_id, bool(flags & FLAG_EXTENDED))
        assert m is not None, hex(can_id)
        assert len(data) == m.length
        out.append((m.name, m.decode_dict(data), tq))
    return out


def names(pkt: list[tuple[str, dict[str, float], int]]) -> list[str]:
    return [n for n, _v, _t in pkt]


def get(pkt: list[tuple[str, dict[str, float], int]], name: str) -> dict[str, float]:
    (v,) = [v for n, v, _t in pkt if n == name]
    return v


HK = ["FSW_HK_FRAMES", "FSW_HK_ERRORS", "FSW_HK_TIMING"]


# -- outputs ------------------------------------------------------------------------------------------


def test_outputs_every_frame_and_housekeeping_in_frame_50() -> None:
    rig = Rig()
    for k in range(101):
        rig.feed(k)
        pkt = rig.run(k)
        assert len(rig.sent) == k + 1  # one packet per frame
        expected = ["ACCEL_CMD", "ATT_REF", *(HK if k in (50,) else []), "FRAME_DONE"]
        assert names(pkt) == expected, k
        done = get(pkt, "FRAME_DONE")
        assert done["tick"] == k
        assert done["n_frames"] == len(pkt) - 1
        assert done["status"] == 0
    c = rig.ex.counters
    assert c.slots_processed == 101
    assert c.frames_sent == 101 * 3 + 3
    assert rig.ex.next_frame == 101


def test_housekeeping_values() -> None:
    rig = Rig()
    for k in range(51):
        rig.feed(k)
        if k == 7:  # one frame of an unknown ID
            head = PACKET_HEADER.pack(PKT_FRAMES, 1, 1)
            rig.ex.inputs.ingest(head + FRAME_HEADER.pack(k * P, k * P, 0, 0x3AB, 0, 8, 1, 0) + bytes(8))
        pkt = rig.run(k, start=2_000_000 if k == 20 else 0, ready=2_500_000 if k == 20 else READY)
    hk_frames, hk_errors, hk_timing = (get(pkt, n) for n in HK)
    assert hk_frames["slots_processed"] == 50  # frames 0..49 completed when frame 50's housekeeping ran
    assert hk_frames["frame_overruns"] == 0 and hk_frames["skipped_slots"] == 0
    assert hk_errors["malformed_frames"] == 1
    assert hk_errors["stale_inputs"] == 0 and hk_errors["lost_frames"] == 0 and hk_errors["budget_overruns"] == 0
    assert hk_timing["peak_lateness_us"] == 2000
    assert hk_timing["safe_mode"] == 0 and hk_timing["multi_slot_catchups"] == 0


def test_rolling_counters_per_message() -> None:
    rig = Rig()
    ctrs: dict[str, list[int]] = {}
    for k in range(151):
        rig.feed(k)
        for name, vals, _tq in rig.run(k):
            ctrs.setdefault(name, []).append(int(vals["counter"]))
    for name in ("ACCEL_CMD", "ATT_REF", "FRAME_DONE"):
        assert ctrs[name] == [k % 16 for k in range(151)], name
    for name in HK:
        assert ctrs[name] == [0, 1], name


def test_lateral_law_output_is_pilot_plus_gain_times_measurement() -> None:
    rig = Rig()
    G = rig.fsw.tasks["lateral_law"].gains.G  # type: ignore[attr-defined]
    z = (0.01, -0.02, 0.03, 0.005)
    rig.feed(0, pilot=(0.5, -0.25), z=z)
    acc = get(rig.run(0), "ACCEL_CMD")
    zq = tuple(round(v / 1e-4) * 1e-4 for v in z)  # what the bus carried
    uc = control(G, zq)
    assert acc["a_roll"] == pytest.approx(0.5 + uc[0], abs=1e-4)
    assert acc["a_yaw"] == pytest.approx(-0.25 + uc[1], abs=1e-4)
    assert acc["aug_active"] == 1 and acc["saturated"] == 0


def test_saturation_is_reported() -> None:
    rig = Rig()
    rig.feed(0, pilot=(3.2, -3.2))
    acc = get(rig.run(0), "ACCEL_CMD")
    assert acc["a_roll"] == pytest.approx(3.0) and acc["a_yaw"] == pytest.approx(-3.0)
    assert acc["saturated"] == 3


def test_runs_with_a_plain_telemetry_link_that_drops_everything() -> None:
    fsw = build_flight_software(RESOLVED, CAT)
    sent: list[list[tuple[int, int, int, bytes]]] = []
    link = TelemetryLink(None)
    ex = Executive(fsw.schedule, fsw.tasks, CAT, fsw.config, sent.append, link)
    for k in range(120):
        ex.run_frame(k, k * P, k * P + READY)
    ex.finish(120 * P)
    assert len(sent) == 120 and not link.enabled
    assert len(link.buffer) == 0  # finish() flushed (and dropped) every record
    assert ex.counters.slots_processed == 120


# -- timing of outputs ---------------------------------------------------------------------------------


def test_outputs_queued_at_ready_time() -> None:
    rig = Rig()
    rig.feed(0)
    rig.ex.run_frame(0, 0, READY)
    assert {tq for tq, *_ in rig.sent[-1]} == {READY}


def test_outputs_queued_at_start_when_the_cpu_is_later_than_the_inputs() -> None:
    rig = Rig()
    rig.feed(0)
    rig.ex.run_frame(0, 3_000_000, 1_000_000)
    assert {tq for tq, *_ in rig.sent[-1]} == {3_000_000}


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 9_000_000), st.integers(0, 9_000_000), st.integers(0, 1000))
def test_outputs_never_before_ready(start: int, ready: int, k: int) -> None:
    rig = Rig()
    rig.ex.run_frame(k, k * P + start, k * P + ready)
    pkt = rig.sent[-1]
    assert pkt, "a frame always sends at least FRAME_DONE"
    for tq, *_ in pkt:
        assert tq >= k * P + ready
        assert tq >= k * P + start
    assert decode(pkt)[-1][0] == "FRAME_DONE"
    assert max(tq for tq, *_ in pkt) == pkt[-1][0]  # FRAME_DONE is last, also in time


# -- freshness ---------------------------------------------------------------------------------------


def test_stale_inputs_disengage_and_fresh_inputs_re_engage() -> None:
    rig = Rig()
    aug: list[int] = []
    for k in range(20):
        if not 10 <= k < 15:  # the plant goes quiet for frames 10..14
            rig.feed(k)
        aug.append(int(get(rig.run(k), "ACCEL_CMD")["aug_active"]))
    # Last data at 90.2 ms; max_age 25 ms: frame 12 (inputs read at 120.5 ms) is the first stale one.
    assert aug == [1] * 12 + [0] * 3 + [1] * 5
    assert rig.ex.counters.stale_inputs == 3  # lateral_law is the only task with bus inputs
    evs = [e for e in rig.link.events() if e["name"].startswith("augmentation")]
    assert [(e["name"], e["level"], e["task"]) for e in evs] == [
        ("augmentation_disengaged", EVENT_WARNING, "lateral_law"),
        ("augmentation_engaged", EVENT_INFO, "lateral_law"),
    ]
    assert evs[0]["t_ns"] == 12 * P and evs[1]["t_ns"] == 15 * P


def test_never_received_inputs_are_stale() -> None:
    rig = Rig()
    for k in range(3):
        acc = get(rig.run(k), "ACCEL_CMD")
        assert acc["aug_active"] == 0 and acc["a_roll"] == 0.0 and acc["a_yaw"] == 0.0
    assert rig.ex.counters.stale_inputs == 3


def test_stale_pilot_input_is_stick_centred() -> None:
    rig = Rig()
    rig.feed(0, pilot=(1.0, 1.0))
    assert get(rig.run(0), "ACCEL_CMD")["a_roll"] == pytest.approx(1.0)
    for k in (1, 2, 3):
        acc = get(rig.run(k), "ACCEL_CMD")
    assert acc["a_roll"] == 0.0 and acc["a_yaw"] == 0.0


# -- faults ------------------------------------------------------------------------------------------


def test_injected_overrun_gives_exactly_three_budget_overruns() -> None:
    inj = Injection("overrun", "lateral_law", frozenset({3, 5, 7}), 3_000_000)
    rig = Rig(injections=[inj])
    for k in range(51):
        rig.feed(k)
        rig.run(k)
    ex = rig.ex
    assert ex.task_overruns["lateral_law"] == 3
    assert ex.task_overruns["attitude_ref"] == 0 and ex.task_overruns["housekeeping"] == 0
    assert ex.counters.budget_overruns == 3
    assert ex.counters.injected_faults == 3
    assert get(decode(rig.sent[50]), "FSW_HK_ERRORS")["budget_overruns"] == 3
    evs = [e for e in rig.link.events() if e["name"] == "injected_overrun"]
    assert [e["frame"] for e in evs] == [3, 5, 7]
    assert all(e["task"] == "lateral_law" and "3000 µs" in e["text"] for e in evs)


def test_injection_validation() -> None:
    with pytest.raises(ValueError, match="'crash'"):
        Rig(injections=[Injection("crash", "lateral_law", frozenset({1}), 1)])
    with pytest.raises(ValueError, match="'nobody'"):
        Rig(injections=[Injection("overrun", "nobody", frozenset({1}), 1)])


class Quiet(Task):
    name = "attitude_ref"
    outputs = (Output("ATT_REF"),)

    def step(self, ctx: TaskContext) -> Sequence[Sequence[float] | None]:
        return None if ctx.frame == 1 else ((0.1, 0.2, 0.3),)  # type: ignore[return-value]


def test_a_task_returning_none_sends_nothing_that_frame() -> None:
    rig = Rig(tasks={"attitude_ref": Quiet()})
    pkts = []
    for k in range(3):
        rig.feed(k)
        pkts.append(rig.run(k))
    assert [names(p) for p in pkts] == [
        ["ACCEL_CMD", "ATT_REF", "FRAME_DONE"],
        ["ACCEL_CMD", "FRAME_DONE"],
        ["ACCEL_CMD", "ATT_REF", "FRAME_DONE"],
    ]
    assert not [e for e in rig.link.events() if e["name"] == "task_exception"]


class Flaky(Task):
    name = "attitude_ref"
    outputs = (Output("ATT_REF"),)

    def step(self, ctx: TaskContext) -> Sequence[Sequence[float] | None]:
        if ctx.frame in (2, 4):
            raise RuntimeError(f"boom in {ctx.frame}")
        return ((0.1, 0.2, 0.3),)


def test_task_that_raises_is_an_event_and_the_executive_continues() -> None:
    rig = Rig(tasks={"attitude_ref": Flaky()})
    pkts = []
    for k in range(6):
        rig.feed(k)
        pkts.append(rig.run(k))
    assert [names(p) for p in pkts] == [
        ["ACCEL_CMD", "ATT_REF", "FRAME_DONE"],
        ["ACCEL_CMD", "ATT_REF", "FRAME_DONE"],
        ["ACCEL_CMD", "FRAME_DONE"],
        ["ACCEL_CMD", "ATT_REF", "FRAME_DONE"],
        ["ACCEL_CMD", "FRAME_DONE"],
        ["ACCEL_CMD", "ATT_REF", "FRAME_DONE"],
    ]
    assert get(pkts[2], "FRAME_DONE")["n_frames"] == 1
    assert get(pkts[3], "ATT_REF")["theta_r"] == pytest.approx(0.1, abs=1e-5)
    # No frame was lost from ATT_REF's rolling counter: none was sent in frames 2 and 4.
    assert [int(get(p, "ATT_REF")["counter"]) for p in pkts if "ATT_REF" in names(p)] == [0, 1, 2, 3]
    evs = [e for e in rig.link.events() if e["name"] == "task_exception"]
    assert [(e["frame"], e["task"], e["level"]) for e in evs] == [
        (2, "attitude_ref", EVENT_ERROR),
        (4, "attitude_ref", EVENT_ERROR),
    ]
    assert "RuntimeError: boom in 2" in evs[0]["text"]
    assert rig.ex.counters.slots_processed == 6


# -- lateness ----------------------------------------------------------------------------------------


def test_apply_plan_with_skipped_frames() -> None:
    rig = Rig(policy=LatenessPolicy("skip"))
    rig.run_fed(range(2))
    p = plan(rig.ex.config.policy, 2, 5)
    assert list(p.skipped) == [2, 3, 4]
    rig.feed(5)
    rig.ex.apply_plan(p, 5 * P + 100_000, 5 * P + READY)
    sent = [decode(x) for x in rig.sent[2:]]
    assert [names(x) for x in sent] == [["FRAME_DONE"]] * 3 + [["ACCEL_CMD", "ATT_REF", "FRAME_DONE"]]
    for k, pkt in zip((2, 3, 4), sent, strict=False):
        done = get(pkt, "FRAME_DONE")
        assert done["tick"] == k
        assert int(done["status"]) & 0x02
        assert done["n_frames"] == 0
        assert pkt[0][2] >= 5 * P + 100_000  # a completion is never sent before the CPU gave the frame up
    assert int(get(sent[3], "FRAME_DONE")["status"]) & 0x02 == 0
    assert [int(get(x, "FRAME_DONE")["counter"]) for x in sent] == [2, 3, 4, 5]
    c = rig.ex.counters
    assert c.skip_events == 1 and c.skipped_slots == 3
    assert c.slots_processed == 3
    assert rig.ex.next_frame == 6
    (ev,) = [e for e in rig.link.events() if e["name"] == "slots_skipped"]
    assert ev["level"] == EVENT_WARNING and "2..4" in ev["text"] and "'skip'" in ev["text"]
    for k in range(6, 51):
        rig.feed(k)
        pkt = rig.run(k)
    assert get(pkt, "FSW_HK_FRAMES")["skipped_slots"] == 3


def test_apply_plan_catch_up() -> None:
    rig = Rig()
    rig.feed(0)
    p = plan(rig.ex.config.policy, 0, 2)
    rig.ex.apply_plan(p, 2 * P + 100_000, 2 * P + READY)
    assert [get(decode(x), "FRAME_DONE")["tick"] for x in rig.sent] == [0, 1, 2]
    c = rig.ex.counters
    assert c.multi_slot_catchups == 1 and c.skip_events == 0 and c.slots_processed == 3
    assert c.peak_lateness_ns == 2 * P + 100_000
    assert rig.ex.next_frame == 3


def test_safe_mode_runs_only_essential_activities() -> None:
    rig = Rig(policy=LatenessPolicy("safe_mode"))
    rig.run_fed(range(2))
    p = plan(rig.ex.config.policy, 2, 3)
    assert p.enter_safe_mode
    rig.feed(3)
    rig.ex.apply_plan(p, 3 * P + 100_000, 3 * P + READY)
    assert rig.ex.safe_mode
    c = rig.ex.counters
    assert c.safe_mode == 1 and c.safe_mode_entries == 1
    after = decode(rig.sent[-1])
    assert names(after) == ["ACCEL_CMD", "FRAME_DONE"]  # attitude_ref is not essential
    assert int(get(after, "FRAME_DONE")["status"]) & 0x04
    for k in range(4, 51):
        rig.feed(k)
        pkt = rig.run(k)
        assert "ATT_REF" not in names(pkt)
        assert int(get(pkt, "FRAME_DONE")["status"]) & 0x04
    assert names(pkt) == ["ACCEL_CMD", *HK, "FRAME_DONE"]  # housekeeping is essential
    assert get(pkt, "FSW_HK_TIMING")["safe_mode"] == 1
    assert rig.ex.safe_mode  # latched: safe_mode_exit_after = 0
    (ev,) = [e for e in rig.link.events() if e["name"] == "safe_mode"]
    assert ev["level"] == EVENT_ERROR
    # A second late wake-up does not enter safe mode again.
    rig.ex.apply_plan(plan(rig.ex.config.policy, 51, 52), 52 * P, 52 * P + READY)
    assert rig.ex.counters.safe_mode_entries == 1


def test_safe_mode_exit_after_on_time_frames() -> None:
    rig = Rig(policy=LatenessPolicy("safe_mode"), safe_mode_exit_after=3)
    rig.run_fed(range(2))
    rig.feed(3)
    rig.ex.apply_plan(plan(rig.ex.config.policy, 2, 3), 3 * P + 100_000, 3 * P + READY)
    pkts = [decode(rig.sent[-1])]
    for k in range(4, 8):
        rig.feed(k)
        pkts.append(rig.run(k))
    assert [names(p) for p in pkts] == [["ACCEL_CMD", "FRAME_DONE"]] * 3 + [["ACCEL_CMD", "ATT_REF", "FRAME_DONE"]] * 2
    assert not rig.ex.safe_mode and rig.ex.counters.safe_mode == 0
    assert [e["name"] for e in rig.link.events() if e["name"].startswith("safe_mode")] == [
        "safe_mode",
        "safe_mode_exit",
    ]


def test_explicit_plan_object() -> None:
    rig = Rig()
    rig.ex.apply_plan(Plan(range(4, 5), range(0, 4)), 4 * P, 4 * P + READY)
    assert [get(decode(x), "FRAME_DONE")["tick"] for x in rig.sent] == [0, 1, 2, 3, 4]
    assert rig.ex.counters.skipped_slots == 4 and not rig.ex.safe_mode


def test_solve_feedthrough_is_the_algebraic_loop_solved() -> None:
    """u_c = (I - G N)^-1 G (z + N (u_p - u_prev)): the continuous law u_c = G (M x + N u) at the sample."""
    import numpy as np

    from flight_sw.apps.lateral.task import LateralLawTask
    from flight_sw.executive.task import TaskContext

    t = LateralLawTask.from_config({"design": 0.05, "feedthrough": "solve"}, REPO / "scenarios")
    G, N = np.array(t.gains.G), np.array(t.gains.N)
    z = np.array([0.01, -0.02, 0.03, 0.005])
    up = np.array([0.5, -0.25])
    out = t.step(TaskContext(values=(*z, *up), fresh=(True,) * 6))[0]
    uc = np.linalg.solve(np.eye(2) - G @ N, G @ (z + N @ (up - 0.0)))
    assert out[0] == pytest.approx(up[0] + uc[0], rel=1e-12) and out[1] == pytest.approx(up[1] + uc[1], rel=1e-12)
    # Self-consistent: the u it commands satisfies u_c = G (z_without_u + N u).
    u = np.array(out[:2])
    assert np.allclose(u - up, G @ (z + N @ u))
    # Second activation: the held command u_prev is taken out of the measurement.
    z2 = z + N @ u
    out2 = t.step(TaskContext(values=(*z2, *up), fresh=(True,) * 6))[0]
    assert np.allclose(out2[:2], out[:2])


# -- resumable activities (a job sliced across minor frames, deadline = the next release) ------------


class SlicedJob(Task):
    """Each release starts a job of ``need`` slices; the last slice sends ATT_REF(job, slices, 0)."""

    name = "sliced"
    outputs = (Output("ATT_REF"),)

    def __init__(self, need: int) -> None:
        self.need = need
        self.job = 0
        self.left = 0
        self.seen: list[tuple[int, int, bool]] = []  # (frame, slice, deadline_missed)

    def step(self, ctx: TaskContext) -> Sequence[Sequence[float] | None]:
        self.seen.append((ctx.frame, ctx.slice, ctx.deadline_missed))
        if ctx.slice == 0:
            self.job += 1
            self.left = self.need
        self.left -= 1
        if self.left > 0:
            ctx.more = True
            return (None,)
        return ((float(self.job), float(ctx.slice), 0.0),)


def sliced_rig(need: int) -> tuple[Executive, SlicedJob, list[list[tuple[int, int, int, bytes]]], CaptureLink]:
    from flight_sw.executive.schedule import parse_schedule

    raw = {
        "minor_frame_hz": 100,
        "major_frame_s": 0.04,
        "activity": [{"task": "sliced", "divisor": 4, "budget_us": 2000, "resumable": True}],
    }
    sched = parse_schedule(raw, Path("sliced.toml"), "", ("sliced",))
    task = SlicedJob(need)
    sent: list[list[tuple[int, int, int, bytes]]] = []
    link = CaptureLink()
    fsw = build_flight_software(RESOLVED, CAT)
    ex = Executive(sched, {"sliced": task}, CAT, fsw.config, sent.append, link)
    return ex, task, sent, link


def test_a_resumable_job_continues_in_the_next_frames_and_sends_when_done() -> None:
    ex, task, sent, _ = sliced_rig(need=3)
    for k in range(8):
        ex.run_frame(k, k * P, k * P)
    # Released in frames 0 and 4; slices 1 and 2 in the two frames after each release; frame 3 and 7 idle.
    assert task.seen == [(0, 0, False), (1, 1, False), (2, 2, False), (4, 0, False), (5, 1, False), (6, 2, False)]
    att = [(k, d) for k, pkt in enumerate(sent) for name, d, _tq in decode(pkt) if name == "ATT_REF"]
    assert [(k, d["theta_r"], d["psi_r"]) for k, d in att] == [(2, 1.0, 2.0), (6, 2.0, 2.0)]
    assert ex.counters.slices == 4 and ex.counters.deadline_misses == 0


def test_an_unfinished_job_at_the_next_release_is_a_deadline_miss() -> None:
    ex, task, sent, link = sliced_rig(need=6)
    for k in range(9):
        ex.run_frame(k, k * P, k * P)
    # Never finishes: slices 0..3, then the release in frame 4 says so and starts again.
    assert task.seen[:5] == [(0, 0, False), (1, 1, False), (2, 2, False), (3, 3, False), (4, 0, True)]
    assert ex.counters.deadline_misses == 2  # frames 4 and 8
    assert not [1 for pkt in sent for name, _d, _tq in decode(pkt) if name == "ATT_REF"]
    ev = [e for e in link.events() if e["name"] == "deadline_missed"]
    assert [e["frame"] for e in ev] == [4, 8] and all(e["task"] == "sliced" for e in ev)


def test_resumable_budgets_count_in_every_frame_of_the_table() -> None:
    from bus.schema import ConfigError
    from flight_sw.executive.schedule import parse_schedule

    raw = {
        "minor_frame_hz": 100,
        "major_frame_s": 0.04,
        "activity": [
            {"task": "a", "divisor": 4, "budget_us": 6000, "resumable": True},
            {"task": "b", "divisor": 4, "offset": 1, "budget_us": 5000},
        ],
    }
    with pytest.raises(ConfigError, match=r"minor frame 1 .*11000 µs"):
        parse_schedule(raw, Path("t.toml"), "", ("a", "b"))
    raw["activity"][0]["resumable"] = False
    parse_schedule(raw, Path("t.toml"), "", ("a", "b"))  # released in frame 0 only: fits


def frame_records(link: CaptureLink) -> list[tuple[Any, ...]]:
    from bus.telemetry import FRAME_BODY, REC_FRAME

    link.flush()
    rr = RecordReader()
    rr.feed(bytes(link.sent))
    return [FRAME_BODY.unpack_from(rec) for rec in rr if rec[0] == REC_FRAME]


def test_more_than_65535_frames_in_one_minor_frame_are_counted_in_its_record() -> None:
    # A babbling node: two full packets of an unknown ID inside one minor frame, 131,070 frames.
    rig = Rig()
    babble_id = 0x7FE
    assert CAT.lookup(babble_id, False) is None
    header = PACKET_HEADER.pack(PKT_FRAMES, 9, 0xFFFF)
    for p in range(2):
        frames = b"".join(FRAME_HEADER.pack(RX, RX, p * 0xFFFF + i, babble_id, 0, 0, 9, 0) for i in range(0xFFFF))
        assert rig.ex.inputs.ingest(header + frames) == 0xFFFF
    rig.run(0)
    rec = frame_records(rig.link)[-1]
    assert rec[1] == 0  # the frame
    assert rec[-1] == 2 * 0xFFFF  # inputs: every frame taken in, none lost to a 16-bit field
    assert rig.ex.counters.unknown_id_frames == 2 * 0xFFFF


def test_a_budget_change_from_the_ground_obeys_the_schedules_max_utilisation(tmp_path: Path) -> None:
    from flight_sw.apps.registry import TASK_NAMES
    from flight_sw.executive.schedule import load_schedule
    from flight_sw.mavlink.params import ParamError, ParamTable

    text = (REPO / "schedules" / "lateral.toml").read_text()
    path = tmp_path / "lateral_80.toml"
    path.write_text(text.replace("major_frame_s = 1.0\n", "major_frame_s = 1.0\nmax_utilisation_pct = 80\n", 1))
    fsw = build_flight_software(RESOLVED, CAT)
    ex = Executive(load_schedule(path, TASK_NAMES), fsw.tasks, CAT, fsw.config, lambda _f: None, TelemetryLink(None))
    # frame 50 holds lateral_law, attitude_ref 500 µs and housekeeping 1000 µs: the limit is 8000 µs, not 10000
    ex.set_budget("lateral_law", 6_500_000)
    with pytest.raises(ValueError, match=r"minor frame 50 would hold 8500 µs of budgets, more than its 8000 µs \(80 %"):
        ex.set_budget("lateral_law", 7_000_000)
    assert ex.budget_ns("lateral_law") == 6_500_000
    # the ground sees the refusal as any other (ParamError: a STATUSTEXT)
    with pytest.raises(ParamError, match="max_utilisation_pct"):
        ParamTable.collect(ex).set("BUD_LATERAL_LAW", 7000)
    assert ex.budget_ns("lateral_law") == 6_500_000


# -- run-time overrun requests ---------------------------------------------------------------------------


def _overrun(rig: Rig, **keys: Any) -> dict[str, Any] | None:
    fault = {"kind": "overrun", "task": "lateral_law", "extra_us": 100, **keys}
    return rig.ex.control({"op": "inject", "fault": fault})


def test_an_overrun_request_on_frames_already_started_is_refused_whole() -> None:
    rig = Rig()
    rig.run_fed(range(5))  # frames 0..4 have run: the executive is at frame 5
    answer = _overrun(rig, frames=[3, 7])
    assert answer is not None and answer["ok"] is False
    assert "frames = minor frame 3, already started (the executive is at frame 5): nothing armed" in answer["error"]
    ev = [e for e in rig.link.events() if e["name"] in ("fault_refused", "fault_armed")]
    assert [(e["name"], e["level"]) for e in ev] == [("fault_refused", EVENT_WARNING)] and "frame 3" in ev[0]["text"]
    # an --at inside a frame that has started: that frame's overrun would never be burnt
    answer = _overrun(rig, at_s=0.045, duration_s=0.02)
    assert answer is not None and "at_s = 0.045 falls in minor frame 4, already started" in answer["error"]
    assert all(not s.inject_ns for s in rig.ex._slots_by_activity.values())
    rig.run_fed(range(5, 8))
    assert rig.ex.counters.injected_faults == 0  # frame 7 was not hit by the refused request


def test_an_identical_overrun_request_is_not_armed_twice() -> None:
    rig = Rig()
    assert _overrun(rig, frames=[3]) == {"op": "inject", "ok": True, "owner": "fsw", "at_s": 0.0}
    answer = _overrun(rig, frames=[3])
    assert answer is not None and answer["ok"] is False and "is already armed on frames 3..3" in answer["error"]
    assert _overrun(rig, frames=[3], extra_us=200) is not None  # another fault: stacked on purpose
    rig.run_fed(range(4))
    assert [e["text"] for e in rig.link.events() if e["name"] == "injected_overrun"] == [
        "injected overrun: lateral_law burned 300 µs extra in frame 3"
    ]
