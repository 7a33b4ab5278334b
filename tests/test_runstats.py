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
    assert t["budget_us"] == 5.0  # the last activation's
    assert t["budget_range_us"] == [5.0, 1000.0]
    assert t["overruns"] == 1


def test_a_task_with_one_budget_has_no_range() -> None:
    s = RunStats()
    s.add_activation("law", 4_000, 4_000, 5_000, 0)
    s.add_activation("law", 4_000, 4_000, 5_000, 0)
    assert "budget_range_us" not in s.summary()["tasks"]["law"]
