"""Timing assertions for users' tests: run a scenario as ``fswemu run`` does, then assert on its budget.

    from tools.testing import run_scenario

    def test_guidance_fits_on_the_target(tmp_path):
        run = run_scenario("scenarios/all.toml", out=tmp_path / "run", duration_s=20,
                           sets=["executive.cpu_scale=5"])
        run.assert_budget("guidance", p99_us=8000, margin_pct=10)
        run.assert_budget("robot_joint", overruns=0)
        run.assert_frame(utilisation_pct=90)
        run.assert_message("ROBOT_QREF", latency_us=1000)

The run is the real thing: hub, plant and flight-software processes started by ``fswemu run`` in a process
group of its own, killed (and the test failed) after ``timeout_s``. The numbers are those of ``fswemu
budget`` (tools/budget.py): the emulated onboard computer's when ``executive.cpu_scale`` /
``executive.cost_model`` emulate one, else this host's thread CPU time (lockstep) or wall time (realtime).
Assertion messages give the value, the limit and the run directory.

It lives in ``tools`` rather than ``flight_sw`` because it starts processes and reads logs: the flight
software's package stays free of I/O layers above it.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tools.budget import load_run, report

REPO = Path(__file__).resolve().parent.parent


@dataclass
class Run:
    out: Path
    summary: dict[str, Any]
    budget: dict[str, Any]  # tools.budget.report(...) of the run's log

    @property
    def mcap(self) -> Path:
        return self.out / "run.mcap"

    def task(self, name: str) -> dict[str, Any]:
        tasks = self.budget["tasks"]
        if name not in tasks:
            raise AssertionError(f"{self.out}: no task {name!r} in the run (tasks: {', '.join(tasks)})")
        return dict(tasks[name])

    def assert_budget(
        self,
        task: str,
        *,
        p99_us: float | None = None,
        max_us: float | None = None,
        margin_pct: float | None = None,
        overruns: int | None = None,
    ) -> None:
        """Each given limit must hold for ``task`` (on the budget report's clock)."""
        t = self.task(task)
        if not t["activations"]:
            raise AssertionError(f"{task} ({self.out}): no activations in the run, so no time to check")
        key = {"target": "target_us", "cpu": "cpu_us", "wall": "wall_us"}[self.budget["clock"]]
        stats = t[key]
        fails = []
        if p99_us is not None and not stats["p99"] <= p99_us:
            fails.append(f"p99 {stats['p99']} µs > {p99_us} µs")
        if max_us is not None and not stats["max"] <= max_us:
            fails.append(f"max {stats['max']} µs > {max_us} µs")
        if margin_pct is not None and not (t["margin_pct"] is not None and t["margin_pct"] >= margin_pct):
            fails.append(f"margin {t['margin_pct']} % < {margin_pct} % (budget {t['budget_us']} µs)")
        if overruns is not None and not t["overruns"] <= overruns:
            fails.append(f"{t['overruns']} overruns > {overruns}")
        if fails:
            raise AssertionError(f"{task} ({self.budget['clock']} time, {self.out}): " + "; ".join(fails))

    def assert_frame(self, *, utilisation_pct: float) -> None:
        u = self.budget["frame"]["utilisation_pct"]["max"]
        if u is None or u > utilisation_pct:
            worst = self.budget["frame"].get("worst", {})
            raise AssertionError(
                f"minor-frame utilisation {u} % > {utilisation_pct} % ({self.out}; worst frame {worst.get('frame')}: "
                f"{', '.join(a['task'] for a in worst.get('activations', []))})"
            )

    def assert_message(self, name: str, *, latency_us: float) -> None:
        m = self.budget["messages"].get(name)
        if m is None:
            raise AssertionError(f"{self.out}: message {name!r} was not on the bus")
        v = m["latency_us"].get("max")
        if v is None or v > latency_us:
            raise AssertionError(f"{name}: latency max {v} µs > {latency_us} µs ({self.out})")


def run_scenario(
    scenario: str | Path,
    *,
    out: str | Path,
    duration_s: float | None = None,
    sets: list[str] | tuple[str, ...] = (),
    mode: str | None = None,
    seed: int | None = None,
    timeout_s: float = 600.0,
) -> Run:
    """``fswemu run SCENARIO --out OUT`` (in its own process group, bounded), then its budget report.

    Relative paths are the caller's (its working directory), as for any function; the run itself starts in
    the repository. A relative ``scenario`` not found there is taken from the repository (``scenarios/all.toml``).
    """
    out = Path(out).resolve()
    scenario = Path(scenario)
    if not scenario.is_absolute():
        scenario = scenario.resolve() if scenario.exists() or not (REPO / scenario).exists() else REPO / scenario
    argv = [sys.executable, "-m", "tools.cli", "run", str(scenario), "--out", str(out), "-q"]
    if duration_s is not None:
        argv += ["--duration", str(duration_s)]
    if mode is not None:
        argv += ["--mode", mode]
    if seed is not None:
        argv += ["--seed", str(seed)]
    for s in sets:
        argv += ["--set", s]
    proc = subprocess.Popen(
        argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    try:
        _stdout, stderr = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        raise AssertionError(f"fswemu run {scenario} did not finish within {timeout_s} s (killed)") from None
    if proc.returncode != 0:
        raise AssertionError(f"fswemu run {scenario} failed (exit {proc.returncode}):\n{stderr.strip()[-2000:]}")
    summary = json.loads((out / "summary.json").read_text())
    return Run(out, summary, report(load_run(out / "run.mcap"), {}))
