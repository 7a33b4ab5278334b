"""How much CPU the host took from this virtual machine ("steal", from /proc/stat).

On a shared VM the same code runs slower when the host is busy: a benchmark or a campaign that
reports its steal share tells host contention from a change in the code. None where /proc/stat
has no steal column (not Linux, or not virtualised).
"""

from __future__ import annotations

from pathlib import Path

STAT = Path("/proc/stat")


def snapshot() -> tuple[int, int] | None:
    """(all CPU jiffies, stolen jiffies) so far, summed over the CPUs."""
    try:
        first = STAT.read_text().split("\n", 1)[0].split()
    except OSError:
        return None
    if len(first) < 9 or first[0] != "cpu":
        return None
    vals = [int(v) for v in first[1:9]]  # user nice system idle iowait irq softirq steal
    return sum(vals), vals[7]


def steal_pct(before: tuple[int, int] | None, after: tuple[int, int] | None) -> float | None:
    """Percent of the VM's CPU time the host took between two snapshots."""
    if before is None or after is None or after[0] <= before[0]:
        return None
    return round(100.0 * (after[1] - before[1]) / (after[0] - before[0]), 1)
