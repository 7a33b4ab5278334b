"""flight_sw/executive/schedule.py: the repository's table, and every validation error's message."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bus.schema import ConfigError
from flight_sw.apps.registry import TASK_NAMES
from flight_sw.executive.schedule import Activity, Schedule, load_schedule, parse_schedule

REPO = Path(__file__).resolve().parent.parent
LATERAL = REPO / "schedules" / "lateral.toml"
P = Path("tables/sched.toml")


def parse(activities: list[dict[str, Any]], **top: Any) -> Schedule:
    raw: dict[str, Any] = {"minor_frame_hz": 100, "major_frame_s": 1.0, **top, "activity": activities}
    return parse_schedule(raw, P, "", TASK_NAMES)


def error(activities: list[dict[str, Any]], **top: Any) -> str:
    with pytest.raises(ConfigError) as ei:
        parse(activities, **top)
    msg = str(ei.value)
    assert str(P) in msg, msg
    return msg


LAW = {"task": "lateral_law", "rate_hz": 100, "budget_us": 1000}
ATT = {"task": "attitude_ref", "rate_hz": 100, "budget_us": 500}


# -- the repository's table ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def lateral() -> Schedule:
    return load_schedule(LATERAL, TASK_NAMES)


def test_lateral_table_shape(lateral: Schedule) -> None:
    assert lateral.minor_frame_hz == 100
    assert lateral.minor_period_ns == 10_000_000
    assert lateral.major_frame_ns == 1_000_000_000
    assert lateral.slots_per_major == 100
    assert lateral.hyperperiod == 100
    assert lateral.tasks == ("lateral_law", "attitude_ref", "housekeeping", "mavlink")
    assert lateral.path == LATERAL
    assert "housekeeping" in lateral.text


def test_lateral_housekeeping_once_per_major_frame_in_slot_50(lateral: Schedule) -> None:
    frames_with_hk = [k for k in range(lateral.hyperperiod) if any(a.task == "housekeeping" for a in lateral.frame(k))]
    assert frames_with_hk == [50]
    assert [a.task for a in lateral.frame(50)] == ["lateral_law", "attitude_ref", "housekeeping"]
    # frame() wraps over the hyperperiod.
    assert lateral.frame(150) == lateral.frame(50)
    assert lateral.frame(1050) == lateral.frame(50)


def test_lateral_law_and_attitude_every_frame_in_table_order(lateral: Schedule) -> None:
    for k in range(lateral.hyperperiod):
        names = [a.task for a in lateral.frame(k)]
        assert names[:2] == ["lateral_law", "attitude_ref"], k


def test_lateral_periods_budgets_and_essential(lateral: Schedule) -> None:
    assert lateral.task_period_ns("lateral_law") == 10_000_000
    assert lateral.task_period_ns("attitude_ref") == 10_000_000
    assert lateral.task_period_ns("housekeeping") == 1_000_000_000
    assert lateral.budget_ns("lateral_law") == 1_000_000
    assert lateral.budget_ns("attitude_ref") == 500_000
    assert lateral.budget_ns("housekeeping") == 1_000_000
    assert lateral.task_period_ns("mavlink") == 100_000_000  # the ground link's telemetry, 10 Hz
    ess = {a.task: a.essential for a in lateral.activities}
    assert ess == {"lateral_law": True, "attitude_ref": False, "housekeeping": True, "mavlink": False}
    with pytest.raises(KeyError):
        lateral.task_period_ns("nope")


# -- placements ----------------------------------------------------------------------------------


def test_divisor_with_offset() -> None:
    s = parse([{"task": "lateral_law", "divisor": 4, "offset": 1, "budget_us": 10}])
    assert [k for k in range(100) if s.frame(k)] == list(range(1, 100, 4))
    assert s.task_period_ns("lateral_law") == 40_000_000


def test_rate_hz_becomes_a_divisor() -> None:
    s = parse([{"task": "lateral_law", "rate_hz": 25, "offset": 3, "budget_us": 10}])
    (a,) = s.activities
    assert (a.period_frames, a.phase) == (4, 3)


def test_slot_with_frequency_and_remainder() -> None:
    s = parse([LAW, {"task": "housekeeping", "slot": 10, "frequency": 2, "remainder": 1, "budget_us": 10}])
    assert s.hyperperiod == 200
    assert [k for k in range(200) if any(a.task == "housekeeping" for a in s.frame(k))] == [110]
    assert s.task_period_ns("housekeeping") == 2_000_000_000
    assert s.task_period_ns("lateral_law") == 10_000_000


def test_mean_period_of_a_task_placed_twice() -> None:
    s = parse(
        [
            {"task": "housekeeping", "slot": 0, "budget_us": 10},
            {"task": "housekeeping", "slot": 25, "budget_us": 30},
        ]
    )
    assert s.task_period_ns("housekeeping") == 500_000_000
    assert s.budget_ns("housekeeping") == 30_000
    assert s.tasks == ("housekeeping",)


def test_disabled_activity_is_left_out() -> None:
    s = parse([LAW, {**ATT, "budget_us": 9500, "enabled": False}])
    assert s.tasks == ("lateral_law",)


def test_budget_us_to_ns() -> None:
    s = parse([{**LAW, "budget_us": 0.5}])
    assert s.budget_ns("lateral_law") == 500


def test_budget_exactly_the_minor_frame_is_allowed() -> None:
    s = parse([{**LAW, "budget_us": 6000}, {**ATT, "budget_us": 4000}])
    assert sum(a.budget_ns for a in s.frame(0)) == 10_000_000


def test_activity_runs_in() -> None:
    a = Activity("x", 0, 4, 1, 0, False)
    assert [k for k in range(10) if a.runs_in(k)] == [1, 5, 9]
    assert a.label == "activity[0] (x)"


@settings(max_examples=100, deadline=None)
@given(st.sampled_from([1, 2, 4, 5, 10, 20, 25, 50, 100]), st.data())
def test_divisor_placement_property(d: int, data: st.DataObject) -> None:
    off = data.draw(st.integers(0, d - 1))
    s = parse([{"task": "lateral_law", "divisor": d, "offset": off, "budget_us": 1}])
    runs = [k for k in range(s.hyperperiod) if s.frame(k)]
    assert runs == list(range(off, s.hyperperiod, d))
    assert s.task_period_ns("lateral_law") == d * 10_000_000


# -- errors: each names the file, the entry and the value --------------------------------------------


@pytest.mark.parametrize("rate", [30, 200, 0, -5, 7.5])
def test_non_harmonic_rate(rate: float) -> None:
    msg = error([LAW, {"task": "attitude_ref", "rate_hz": rate, "budget_us": 1}])
    assert "activity[1]" in msg and "'attitude_ref'" in msg
    assert f"rate_hz = {rate:g}" in msg and "not harmonic" in msg and "100 Hz" in msg


def test_divisor_not_dividing_the_major_frame() -> None:
    msg = error([{"task": "lateral_law", "divisor": 3, "budget_us": 1}])
    assert "activity[0]" in msg and "divisor = 3" in msg and "100 minor frames" in msg


def test_rate_that_does_not_divide_the_major_frame() -> None:
    # 100/3 Hz is harmonic (divisor 3) but 3 does not divide 100 slots.
    msg = error([{"task": "lateral_law", "rate_hz": 100 / 3, "budget_us": 1}])
    assert "divisor = 3" in msg


def test_divisor_below_one() -> None:
    msg = error([LAW, {"task": "attitude_ref", "divisor": 0, "budget_us": 1}])
    assert "activity[1]" in msg and "divisor = 0" in msg


@pytest.mark.parametrize("offset", [4, 5, -1])
def test_offset_out_of_range(offset: int) -> None:
    msg = error([{"task": "lateral_law", "divisor": 4, "offset": offset, "budget_us": 1}])
    assert "activity[0]" in msg and f"offset = {offset}" in msg and "0..3" in msg


@pytest.mark.parametrize("slot", [100, 250, -1])
def test_slot_out_of_range(slot: int) -> None:
    msg = error([LAW, {"task": "housekeeping", "slot": slot, "budget_us": 1}])
    assert "activity[1]" in msg and f"slot = {slot}" in msg and "0..99" in msg


def test_frequency_below_one() -> None:
    msg = error([{"task": "housekeeping", "slot": 3, "frequency": 0, "budget_us": 1}])
    assert "activity[0]" in msg and "frequency = 0" in msg


@pytest.mark.parametrize(("freq", "rem"), [(2, 2), (1, 1), (4, -1)])
def test_remainder_out_of_range(freq: int, rem: int) -> None:
    msg = error([{"task": "housekeeping", "slot": 3, "frequency": freq, "remainder": rem, "budget_us": 1}])
    assert "activity[0]" in msg and f"remainder = {rem}" in msg and f"0..{freq - 1}" in msg


def test_frequency_with_a_rate() -> None:
    msg = error([{**LAW, "frequency": 2}])
    assert "activity[0]" in msg and "frequency/remainder go with slot" in msg


def test_remainder_with_a_rate() -> None:
    msg = error([{**LAW, "remainder": 1}])
    assert "activity[0]" in msg and "remainder" in msg


def test_offset_with_a_slot() -> None:
    msg = error([{"task": "housekeeping", "slot": 3, "offset": 2, "budget_us": 1}])
    assert "activity[0]" in msg and "offset goes with a rate" in msg


def test_unknown_task_with_suggestion() -> None:
    msg = error([LAW, {"task": "atitude_ref", "rate_hz": 100, "budget_us": 1}])
    assert "activity[1]" in msg
    assert "unknown task 'atitude_ref'" in msg
    assert "did you mean 'attitude_ref'?" in msg
    assert "known tasks: attitude_ref, guidance, housekeeping, lateral_law" in msg


def test_unknown_task_without_a_close_match() -> None:
    msg = error([{"task": "zzzz", "rate_hz": 100, "budget_us": 1}])
    assert "unknown task 'zzzz'" in msg and "did you mean" not in msg


@pytest.mark.parametrize(
    ("keys", "got"),
    [
        ({"rate_hz": 100, "slot": 3}, "['rate_hz', 'slot']"),
        ({"rate_hz": 100, "divisor": 1}, "['rate_hz', 'divisor']"),
        ({"divisor": 1, "slot": 3}, "['divisor', 'slot']"),
        ({}, "none"),
    ],
)
def test_exactly_one_placement(keys: dict[str, Any], got: str) -> None:
    msg = error([LAW, {"task": "attitude_ref", "budget_us": 1, **keys}])
    assert "activity[1]" in msg and "exactly one of rate_hz, divisor or slot" in msg and f"(got {got})" in msg


def test_budget_sum_above_the_minor_frame() -> None:
    msg = error([{**LAW, "budget_us": 6000}, {**ATT, "budget_us": 5000}])
    assert "minor frame 0 (slot 0)" in msg
    assert "11000 µs" in msg and "lateral_law 6000" in msg and "attitude_ref 5000" in msg
    assert "10000 µs" in msg


def test_budget_sum_names_the_frame_that_overflows() -> None:
    msg = error(
        [
            {**LAW, "budget_us": 4000},
            {**ATT, "budget_us": 4000},
            {"task": "housekeeping", "slot": 50, "budget_us": 3000},
        ]
    )
    assert "minor frame 50 (slot 50)" in msg
    assert "lateral_law 4000, attitude_ref 4000, housekeeping 3000" in msg
    assert "11000 µs" in msg


def test_budget_sum_names_a_resumable_activity_that_may_slice_into_the_frame() -> None:
    guidance = {"task": "guidance", "rate_hz": 1, "offset": 2, "budget_us": 5000, "resumable": True}
    msg = error([{**LAW, "budget_us": 4000}, {**ATT, "budget_us": 3000}, guidance])
    # frame 0: guidance is not released there, but its slice may run there: named, so the parts add up
    assert "minor frame 0 (slot 0): budgets sum to 12000 µs" in msg
    assert "lateral_law 4000, attitude_ref 3000, guidance 5000 as a resumable slice" in msg


def test_budget_sum_against_max_utilisation() -> None:
    msg = error([{**LAW, "budget_us": 3000}, {**ATT, "budget_us": 2500}], max_utilisation_pct=50)
    assert "5500 µs" in msg and "5000 µs" in msg and "50 %" in msg
    parse([{**LAW, "budget_us": 3000}, {**ATT, "budget_us": 2000}], max_utilisation_pct=50)


def test_disabled_activity_does_not_count_against_the_budget() -> None:
    parse([{**LAW, "budget_us": 9000}, {**ATT, "budget_us": 9000, "enabled": False}])


def test_unknown_key_in_an_activity() -> None:
    msg = error([LAW, {"task": "attitude_ref", "rate_hz": 100, "budget": 5}])
    assert "activity[1]" in msg and "(task 'attitude_ref')" in msg
    assert "unknown key 'budget'" in msg and "did you mean 'budget_us'?" in msg


def test_bad_value_type_in_an_activity() -> None:
    msg = error([{**LAW, "budget_us": "lots"}])
    assert "activity[0]" in msg and "budget_us = 'lots' is not a float" in msg


def test_missing_budget() -> None:
    msg = error([{"task": "lateral_law", "rate_hz": 100}])
    assert "activity[0]" in msg and "missing required key 'budget_us'" in msg


@pytest.mark.parametrize("hz", [3, 7, 300])
def test_period_not_a_whole_number_of_ns(hz: int) -> None:
    msg = error([LAW], minor_frame_hz=hz)
    assert f"minor_frame_hz = {hz}" in msg and "whole number of nanoseconds" in msg


def test_major_frame_not_a_whole_number_of_minor_frames() -> None:
    msg = error([LAW], major_frame_s=0.015)
    assert "major_frame_s = 0.015" in msg and "10000000 ns" in msg


def test_no_activities() -> None:
    assert "no [[activity]] entries" in error([])


def test_every_activity_disabled() -> None:
    assert "every activity is disabled" in error([{**LAW, "enabled": False}])


def test_hyperperiod_too_long() -> None:
    msg = error([{"task": "housekeeping", "slot": 0, "frequency": 20_000, "budget_us": 1}])
    assert "2000000 minor frames" in msg


def test_unknown_top_level_key() -> None:
    with pytest.raises(ConfigError, match="unknown key 'minor_frame'"):
        parse_schedule({"minor_frame": 100, "activity": [LAW]}, P, "", TASK_NAMES)


def test_load_missing_file(tmp_path: Path) -> None:
    p = tmp_path / "none.toml"
    with pytest.raises(ConfigError, match="not found") as ei:
        load_schedule(p, TASK_NAMES)
    assert str(p) in str(ei.value)


def test_load_bad_toml(tmp_path: Path) -> None:
    p = tmp_path / "bad.toml"
    p.write_text("minor_frame_hz = = 3\n")
    with pytest.raises(ConfigError, match="not valid TOML") as ei:
        load_schedule(p, TASK_NAMES)
    assert str(p) in str(ei.value)


def test_load_from_file_names_the_file(tmp_path: Path) -> None:
    p = tmp_path / "t.toml"
    p.write_text('minor_frame_hz = 100\n[[activity]]\ntask = "lateral_law"\nrate_hz = 30\nbudget_us = 1\n')
    with pytest.raises(ConfigError) as ei:
        load_schedule(p, TASK_NAMES)
    assert str(ei.value).startswith(f"{p} activity[0]")
    assert "rate_hz = 30" in str(ei.value)
