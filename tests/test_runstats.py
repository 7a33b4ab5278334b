"""summary.json's task statistics (tools/runstats.py)."""

from __future__ import annotations

from tools.runstats import RunStats


def test_a_task_with_two_budgets_reports_their_range_and_counts_overruns_by_flag() -> None:
    # A task in two activities (or a budget changed from the ground): each activation carries its own budget,
    # and the executive's overrun flag was set against it.
    s = RunStats()
    s.add_activation("law", 4_000, 4_000, 5_000, 0)
    s.add_activation("law", 6_000, 6_000, 1_000_000, 0)
    s.add_activation("law", 7_000, 7_000, 5_000, 0x01)
    t = s.summary()["tasks"]["law"]
    # the largest, as `fswemu budget` reports it (it was the last activation's, 5: two answers for one run)
    assert t["budget_us"] == 1000.0
    assert t["budget_last_us"] == 5.0  # in force at the end
    assert t["budget_range_us"] == [5.0, 1000.0]
    assert t["overruns"] == 1


def test_a_task_with_one_budget_has_no_range() -> None:
    s = RunStats()
    s.add_activation("law", 4_000, 4_000, 5_000, 0)
    s.add_activation("law", 4_000, 4_000, 5_000, 0)
    t = s.summary()["tasks"]["law"]
    assert "budget_range_us" not in t and "budget_last_us" not in t and t["budget_us"] == 5.0


def test_a_budget_of_zero_is_part_of_the_range() -> None:
    # The schedule allows budget_us = 0; the first record's 0 was taken for "no budget seen yet" and lost.
    s = RunStats()
    s.add_activation("law", 4_000, 4_000, 0, 0)
    s.add_activation("law", 4_000, 4_000, 5_000, 0)
    assert s.summary()["tasks"]["law"]["budget_range_us"] == [0.0, 5.0]


def test_a_task_that_never_ran_reports_its_schedule_budget() -> None:
    # The logger sets the schedule's budget from the flight software's hello (tools/logsink.py).
    s = RunStats()
    s.task("housekeeping").budget_ns = 300_000
    assert s.summary()["tasks"]["housekeeping"]["budget_us"] == 300.0
