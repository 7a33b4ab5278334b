"""``fswemu faults``: fly every fault of the catalogue once and write what the flight software did.

Each case is a short run of scenarios/lateral.toml (the aircraft: 100 Hz law, noisy air data) with one
``[[inject]]`` entry, started exactly as a user would (``fswemu run``). For each the tool checks, from the
run's own records, that the fault was *detected* (its counters rose), *logged* (its events are in the
MCAP), *handled* (the documented response's evidence is there) and that the log is complete (valid
footer and index, one /fsw/frame record per minor frame run). ``--doc`` writes docs/faults.md from
the results; tests/test_faults.py runs the same cases.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bus.faults import OWNER

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "scenarios" / "lateral.toml"
DURATION_S = 3.0
RUN_TIMEOUT_S = 300.0  # a 3 s case takes a few seconds: this is a hung run
INTERRUPT_GRACE_S = 10.0  # after Ctrl-C, for the case's run to close its log (it takes well under a second)


@dataclass(frozen=True)
class FaultCase:
    name: str  # the kind, or kind + variant
    fault: dict[str, Any]
    what: str  # what is broken, in words
    counters: tuple[str, ...]  # counters that must rise
    events: tuple[str, ...]  # events that must be logged (besides injected_<kind>)
    response: str  # the documented flight-software response
    evidence: tuple[str, ...] = ()  # events that show the response happened
    sets: tuple[str, ...] = ()
    mode: str = "lockstep"
    fallback: str = "hold last good, then degrade"
    run_ok: bool = True  # the run ends normally
    same_traffic: bool = False  # the bus traffic must be bit-identical to the clean run's


HOLD = "hold last good; past the 25 ms freshness limit lateral_law disengages the augmentation (u_c = 0, pilot direct)"
CASES: tuple[FaultCase, ...] = (
    FaultCase(
        "drop",
        {"kind": "drop", "at_s": 1.0, "duration_s": 0.2, "message": "AIR_RATES"},
        "AIR_RATES frames never reach the wire for 0.2 s",
        ("barrier_misses", "lost_frames", "stale_inputs"),
        ("barrier_miss", "lost_frames"),
        HOLD + "; re-engages when fresh data returns",
        ("augmentation_disengaged", "augmentation_engaged"),
    ),
    FaultCase(
        "corrupt",
        {"kind": "corrupt", "at_s": 1.0, "duration_s": 0.05, "message": "AIR_DATA", "attempts": 2},
        "every AIR_DATA frame fails its CRC twice (two error frames), then the retransmission gets through",
        ("bus_errors",),
        ("bus_error",),
        "error frames counted; the data arrives (late, by the retransmissions) and is used",
        fallback="none needed (retransmitted)",
    ),
    FaultCase(
        "delay",
        {"kind": "delay", "at_s": 1.0, "duration_s": 0.1, "message": "AIR_RATES", "delay_ms": 30.0},
        "AIR_RATES frames arrive 30 ms late for 0.1 s",
        ("barrier_misses", "stale_inputs"),
        ("barrier_miss",),
        "the frame runs on the last values (lockstep barrier miss); " + HOLD,
        ("augmentation_disengaged",),
    ),
    FaultCase(
        "babble",
        {"kind": "babble", "at_s": 1.0, "duration_s": 0.05},
        "a babbling node floods the wire with ID 0x000 frames for 50 ms",
        ("unknown_id_frames", "malformed_frames"),
        ("unknown_id",),
        "babble frames ignored (unknown ID, counted, events rate-limited); the traffic behind the burst "
        "arrives late and the frames in the burst run on it",
        fallback="ignore the babble",
    ),
    FaultCase(
        "bus_off",
        {"kind": "bus_off", "at_s": 1.0, "duration_s": 0.3, "node": "fsw"},
        "the flight computer's CAN controller is bus-off for 0.3 s",
        ("bus_off_events",),
        ("bus_off", "bus_restarted"),
        "the executive knows its outputs are not on the bus (event, counter); the plant's actuators hold "
        "the last command until the controller restarts",
        fallback="plant holds the last command",
    ),
    FaultCase(
        "stale",
        {"kind": "stale", "at_s": 1.0, "duration_s": 0.2, "message": "AIR_RATES"},
        "the rate sensor re-sends its last frame, rolling counter and all, for 0.2 s",
        ("duplicate_frames", "stale_inputs"),
        ("duplicate_frame",),
        "repeated counters are refused; " + HOLD,
        ("augmentation_disengaged", "augmentation_engaged"),
    ),
    FaultCase(
        "stuck",
        {"kind": "stuck", "at_s": 1.0, "duration_s": 0.2, "message": "AIR_DATA"},
        "the air-data sensor's values freeze for 0.2 s (its counter still advances)",
        ("frozen_inputs", "stale_inputs"),
        ("input_frozen",),
        "after 5 unchanged payloads ([monitor] frozen_frames) the frames are refused; " + HOLD,
        ("augmentation_disengaged",),
    ),
    FaultCase(
        "bias",
        {"kind": "bias", "at_s": 1.0, "duration_s": 0.2, "message": "AIR_RATES", "signal": "p", "bias": 3.0},
        "a 3 rad/s bias on the roll rate p for 0.2 s",
        ("out_of_range_inputs", "stale_inputs"),
        ("input_out_of_range",),
        "p outside its plausibility range [-2, 2] rad/s: refused; " + HOLD + ". A bias inside the range "
        "is not detectable from one sensor (see the note below the table)",
        ("augmentation_disengaged",),
    ),
    FaultCase(
        "noise",
        {"kind": "noise", "at_s": 1.0, "duration_s": 0.2, "message": "AIR_RATES", "sigma": 0.5},
        "0.5 rad/s of extra white noise on both rates for 0.2 s",
        ("step_rejects",),
        ("input_step",),
        "a sample that jumps more than its step limit ([monitor] max_step) is refused unless the next one "
        "confirms it; " + HOLD,
        fallback="hold last good (per sample)",
    ),
    FaultCase(
        "nan",
        {"kind": "nan", "at_s": 1.0, "duration_s": 0.1, "message": "AIR_DATA", "signal": "a_y"},
        "the lateral accelerometer computes NaN for 0.1 s (sent as the field's not-available pattern)",
        ("invalid_inputs", "stale_inputs"),
        ("input_invalid",),
        "a value at full scale is refused (saturated or not available); " + HOLD,
        ("augmentation_disengaged",),
    ),
    FaultCase(
        "overrun",
        {"kind": "overrun", "at_s": 1.0, "duration_s": 0.02, "task": "lateral_law", "extra_us": 15000.0},
        "lateral_law burns 15 ms of extra CPU in two frames (10 ms minor frame)",
        ("budget_overruns", "frame_overruns", "injected_faults"),
        ("injected_overrun",),
        "budget and frame overruns counted; the lateness policy (catch_up) runs the late frames back to back",
        fallback="catch up (or skip, safe mode: executive.lateness_policy)",
    ),
    FaultCase(
        "sync_lost",
        {"kind": "sync_lost", "at_s": 1.0, "duration_s": 0.05},
        "five SYNC frames never go out",
        ("lost_frames", "skipped_slots"),
        ("sync_lost", "slots_skipped"),
        "the ticks without SYNC are given up explicitly (FRAME_DONE 'skipped', so the plant never waits) and "
        "the executive runs on from the next SYNC",
        fallback="give the frames up",
    ),
    FaultCase(
        "sync_noise",
        {"kind": "sync_noise", "at_s": 1.0, "duration_s": 0.05},
        "five SYNC frames carry a wrong tick number (random offset within +-1000)",
        ("sync_rejected", "skipped_slots"),
        ("sync_implausible",),
        "a SYNC behind the next frame, or more than [monitor] max_sync_gap ahead, is not believed unless the "
        "next SYNC follows it; the frames it stood for are given up as lost",
        fallback="refuse the SYNC, give the frame up",
    ),
    FaultCase(
        "plant_crash",
        {"kind": "plant_crash", "at_s": 1.5},
        "the plant process dies at 1.5 s",
        ("master_lost",),
        ("plant_lost",),
        "no time master: the executive ends the run (exit 3) and fswemu run reports the failure; everything "
        "recorded up to the crash is in the log",
        run_ok=False,
        fallback="end the run",
    ),
    FaultCase(
        "plant_stall",
        {"kind": "plant_stall", "at_s": 1.5, "duration_s": 1.2},
        "the plant stops for 1.2 s of wall time at 1.5 s (lockstep)",
        ("master_stalls",),
        ("plant_stalled", "plant_resumed"),
        "simulated time waits with the plant: the stall watchdog ([monitor] stall_warn_s) reports it, and "
        "the run's bus traffic is bit-identical to a run without the stall",
        sets=("monitor.stall_warn_s=0.5",),
        same_traffic=True,
        fallback="wait (simulated time stops)",
    ),
    FaultCase(
        "plant_stall_realtime",
        {"kind": "plant_stall", "at_s": 1.0, "duration_s": 0.5},
        "the plant stops for 0.5 s at 1 s, in realtime mode",
        ("sync_timeouts", "stale_inputs"),
        ("sync_timeout", "sync_resumed"),
        "the executive keeps its own clock: no SYNC for 50 ms ([monitor] sync_timeout_ms) is a SYNC timeout; " + HOLD,
        ("augmentation_disengaged",),
        mode="realtime",
    ),
)


@dataclass
class CaseResult:
    case: FaultCase
    status: str  # the run's status (summary.json)
    counters: dict[str, int]  # the counters that rose against the clean run
    events: dict[str, float]  # event name -> first time, s (every source)
    complete: bool
    frames_logged: int
    frames_run: int
    same_traffic: bool | None = None
    problems: list[str] = field(default_factory=list)
    wall_s: float = 0.0
    mcap: Path = Path()

    @property
    def passed(self) -> bool:
        return not self.problems


class RunFailed(Exception):
    """A case's run left no summary.json to judge it by (killed, refused, its --out not writable): why, in one line."""


class RunInterrupted(KeyboardInterrupt):
    """Ctrl-C while a run was flying, once that run has ended: ``how`` says how it ended (its log closed or not).

    A KeyboardInterrupt still, so that nothing that handles a case's failure takes it for one."""

    def __init__(self, how: str) -> None:
        super().__init__(how)
        self.how = how


class CatalogueInterrupted(KeyboardInterrupt):
    """Ctrl-C during the catalogue: the cases judged before it (``done``), and where it came (``at``, ``how``)."""

    def __init__(self, done: list[CaseResult], at: str, how: str) -> None:
        super().__init__(at)
        self.done = done
        self.at = at
        self.how = how


def _wait_interrupted(proc: subprocess.Popen[str], out: Path) -> str:
    """After Ctrl-C: the run had the same SIGINT (one process group) and closes its log by itself, so wait for it
    (bounded), killing it only past INTERRUPT_GRACE_S; how it ended, in words."""
    # a second Ctrl-C must not end the wait (and leave the run behind); the wait is bounded in any case
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        try:
            _out, err = proc.communicate(timeout=INTERRUPT_GRACE_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
            return (
                f"its run did not end within {INTERRUPT_GRACE_S:g} s of the interrupt and was killed: "
                f"{out / 'run.mcap'} may be cut short ('fswemu salvage' rebuilds what it holds)"
            )
    finally:
        signal.signal(signal.SIGINT, previous)
    rc = proc.returncode
    if (out / "summary.json").exists():
        return f"its run closed its log and exited with status {rc}: {out / 'run.mcap'}"
    said = _last_line(err)
    return f"its run exited with status {rc} without a summary.json" + (f" ({said})" if said else "")


def _last_line(text: str | None) -> str:
    lines = [ln.strip() for ln in (text or "").splitlines() if ln.strip()]
    return lines[-1] if lines else ""


def _run(out: Path, sets: Sequence[str], mode: str, duration_s: float) -> dict[str, Any]:
    # the child runs in the repository (cwd=ROOT): a relative --out is the caller's, not the repository's
    out = out.absolute()
    if out.exists():
        shutil.rmtree(out)
    cmd = [sys.executable, "-m", "tools.cli", "run", str(SCENARIO), "--duration", str(duration_s), "--out", str(out)]
    cmd += ["--mode", mode]
    for s in sets:
        cmd += ["--set", s]
    # stderr kept: when the run leaves no summary.json, its last line is the only account of why
    # (the runner's children die with it on the timeout's kill: PR_SET_PDEATHSIG). Not subprocess.run: on
    # Ctrl-C it kills the child a quarter of a second later, which can cut short the closing of its log.
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    try:
        _stdout, stderr = proc.communicate(timeout=RUN_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        raise RunFailed(f"fswemu run did not finish within {RUN_TIMEOUT_S:g} s and was killed") from None
    except KeyboardInterrupt:
        raise RunInterrupted(_wait_interrupted(proc, out)) from None
    try:
        summ = json.loads((out / "summary.json").read_text())
    except (OSError, ValueError) as exc:
        rc = proc.returncode
        how = f"was killed by signal {-rc}" if rc is not None and rc < 0 else f"exited with status {rc}"
        said = _last_line(stderr)
        why = "no summary.json" if isinstance(exc, FileNotFoundError) else f"summary.json unreadable ({exc})"
        raise RunFailed(f"fswemu run {how}, {why}" + (f": {said}" if said else "")) from None
    if not isinstance(summ, dict):
        raise RunFailed(f"{out / 'summary.json'}: not a JSON object")
    return summ


def _events(mcap: Path) -> dict[str, float]:
    from tools.runlog.reader import iter_topic_data

    first: dict[str, float] = {}
    for _topic, t_ns, data in iter_topic_data(mcap, ["/fsw/events", "/plant/events", "/run/events"]):
        name = json.loads(data).get("name", "")
        if name not in first:
            first[name] = t_ns / 1e9
    return first


def _traffic_digest(mcap: Path) -> str:
    from tools.runlog.reader import iter_topic_data

    h = hashlib.sha256()
    for _topic, _t, data in iter_topic_data(mcap, ["/can/frames"]):
        d = json.loads(data)
        h.update(f"{d['t_ns']} {d['id']} {d['data']} {d['sender']}\n".encode())
    return h.hexdigest()


def run_case(case: FaultCase, work: Path, baseline: dict[str, Any], base_digest: str | None) -> CaseResult:
    from tools.runlog.reader import iter_topic_data, read_summary

    out = work / case.name
    t0 = time.perf_counter()
    sets = (f"inject=[{_toml_inline(case.fault)}]", *case.sets)
    mcap = out / "run.mcap"
    try:
        summ = _run(out, sets, case.mode, DURATION_S)
    except RunFailed as exc:  # nothing to check it by: a failed case, and on with the others
        return failed_case(case, f"the run failed: {exc}", time.perf_counter() - t0, mcap)
    base = baseline.get("counters", {})
    rose = {
        k: int(v) - int(base.get(k, 0)) for k, v in summ.get("counters", {}).items() if int(v) > int(base.get(k, 0))
    }
    try:
        events = _events(mcap)
        info = read_summary(mcap)
        frames_logged = sum(1 for _ in iter_topic_data(mcap, ["/fsw/frame"]))
    except (OSError, ValueError) as exc:  # no log, or not one to read (the readers' errors are ValueErrors)
        res = failed_case(case, f"its log cannot be read: {exc}", time.perf_counter() - t0, mcap)
        res.status = str(summ.get("status"))
        return res
    frames_run = int(summ.get("frames", 0))
    res = CaseResult(case, str(summ.get("status")), rose, events, info.complete, frames_logged, frames_run)
    res.wall_s = time.perf_counter() - t0
    res.mcap = mcap
    p = res.problems
    for c in case.counters:
        if c not in rose:
            p.append(f"counter {c} did not rise")
    kind = case.fault["kind"]
    for e in (f"injected_{kind}", *case.events, *case.evidence):
        if e not in events:
            p.append(f"no {e} event")
    if not info.complete:
        p.append("the MCAP is not complete (no valid footer/summary)")
    if frames_logged < res.frames_run:
        p.append(f"{res.frames_run} frames run, {frames_logged} in /fsw/frame")
    if case.run_ok != (res.status == "ok"):
        p.append(f"run status {res.status!r}, expected {'ok' if case.run_ok else 'failed'}")
    if case.same_traffic and base_digest is not None:
        res.same_traffic = _traffic_digest(mcap) == base_digest
        if not res.same_traffic:
            p.append("bus traffic differs from the clean run")
    return res


def failed_case(case: FaultCase, why: str, wall_s: float = 0.0, mcap: Path = Path()) -> CaseResult:
    """A case that could not be judged (its run or its clean run left nothing to check): failed, saying why."""
    return CaseResult(case, "not run", {}, {}, False, 0, 0, problems=[why], wall_s=wall_s, mcap=mcap)


def _toml_inline(d: dict[str, Any]) -> str:
    parts = []
    for k, v in d.items():
        parts.append(f"{k}={json.dumps(v)}")
    return "{" + ",".join(parts) + "}"


def run_catalogue(work: Path, only: Sequence[str] = (), progress: bool = True) -> list[CaseResult]:
    work.mkdir(parents=True, exist_ok=True)
    cases = [c for c in CASES if not only or c.name in only or c.fault["kind"] in only]
    baselines: dict[str, tuple[dict[str, Any], str | None] | str] = {}  # a mode's clean run, or why it failed
    results: list[CaseResult] = []
    at = "before the first case"
    started_line = False
    try:
        for i, case in enumerate(cases):
            if case.mode not in baselines:
                at = f"in the clean {case.mode} run, before case {case.name} ({i + 1}/{len(cases)})"
                baselines[case.mode] = _baseline(work, case.mode)
            at = f"in case {case.name} ({i + 1}/{len(cases)})"
            if progress:
                print(f"  [{i + 1}/{len(cases)}] {case.name} ...", end="", file=sys.stderr, flush=True)
                started_line = True
            clean = baselines[case.mode]
            if isinstance(clean, str):  # "rose" means against the clean run: without one, nothing can be judged
                r = failed_case(case, f"not run: the clean {case.mode} run to compare with failed: {clean}")
            else:
                r = run_case(case, work, *clean)
            if progress:
                print(" ok" if r.passed else " FAILED: " + "; ".join(r.problems), file=sys.stderr)
                started_line = False
            results.append(r)
    except KeyboardInterrupt as exc:
        if started_line:
            print(" interrupted", file=sys.stderr)
        how = exc.how if isinstance(exc, RunInterrupted) else ""
        raise CatalogueInterrupted(results, at, how) from None
    return results


def _baseline(work: Path, mode: str) -> tuple[dict[str, Any], str | None] | str:
    """The clean run of ``mode`` (its summary, and its bus traffic's digest in lockstep), or why it failed."""
    out = work / f"clean_{mode}"
    try:
        summ = _run(out, (), mode, DURATION_S)
        return summ, _traffic_digest(out / "run.mcap") if mode == "lockstep" else None
    except RunFailed as exc:
        return str(exc)
    except (OSError, ValueError) as exc:
        return f"its log cannot be read: {exc}"


def render_doc(results: Sequence[CaseResult]) -> str:
    lines = [
        "# Fault injection: the catalogue and the flight software's responses",
        "",
        "Generated by `fswemu faults --doc docs/faults.md` from one run of every fault (the table's numbers are",
        "that run's). Each case is a 3 s run of `scenarios/lateral.toml` with one `[[inject]]` entry, started as",
        "a user would; *detected* lists the counters that rose against a clean run, *logged* the events the",
        "fault produced, *log* whether the MCAP was complete with every minor frame in it. A case whose run",
        "leaves no summary.json (killed, refused, an `--out` it cannot write) fails with the run's exit status",
        "and last line of stderr, and the other cases still run (those of a mode whose clean run failed: not",
        "run, saying so).",
        "",
        "## Writing a fault",
        "",
        "In a scenario (simulation time; the same table for `fswemu inject` flags and the MAVLink command):",
        "",
        "```toml",
        "[[inject]]",
        'kind = "drop"          # see the table',
        "at_s = 1.0             # when it starts (simulation time)",
        "duration_s = 0.2       # how long (0: one occurrence)",
        'message = "AIR_RATES"  # bus and sensor faults',
        "```",
        "",
        "At run time: `fswemu inject OUT_DIR drop --message AIR_RATES --duration 0.2` (OUT_DIR is the run's",
        "`--out`; its run.json names the bus socket, its log the catalogue whose CAN IDs are hit: the DBC its",
        "run.mcap recorded as it started (`catalogue.dbc`), whatever the DBC file says now, an edit since being",
        "noted, not taken; `--dbc` is for a bare socket: with OUT_DIR it must give the run's CAN IDs, refused",
        "naming the first message that differs, and stands in for the run's DBC file only for an older run whose",
        "log holds none, when that file is gone), or",
        "MAVLink `MAV_CMD_USER_1` (docs/mavlink.md). Without `--at` the fault starts at once. Kind-specific keys,",
        "each also an inject flag (`delay_ms` is `--delay-ms`, `frames` is `--frames 300,301`): `attempts`",
        "(corrupt, 1..32), `delay_ms` (delay), `id` (babble; past 0x7FF a 29-bit frame's), `node` (bus_off),",
        "`signal`, `bias`, `sigma` (sensor faults), `task`, `extra_us` (at most 1e6 µs per activation: the extra",
        "CPU is really burnt, and `fswemu run` takes a minute without progress for a hung run), `frames`",
        "(overrun), `spread` (sync_noise, 1..2^31 ticks: SYNC's tick is a 32-bit field). A scenario's faults, and",
        "inject's given OUT_DIR, are checked against what only the run knows, and refused (exit 2) when they",
        "could not happen: the schedule's tasks; the messages its plant sends (SYNC's faults are `sync_lost` and",
        "`sync_noise`); its end (a fault at or after it, or an overrun frame past the last: a `--duration`",
        "shorter than a scenario's faults needs them moved); a plant fault's window must hold a tick of the plant",
        "(a sensor fault's, a send of its message); a babble is at most the hub's burst of 200000 frames (27 s at",
        "1 Mbit/s). Each fault is applied by the component that owns what breaks: the hub (bus), the plant",
        "(sensors, SYNC, itself) or the executive (overrun); the flight software is never told, it has to notice.",
        "The owner logs `injected_<kind>` when the fault begins and `fault_end` after (a one-shot fault or a",
        "`plant_stall` of the plant: at its next tick; a `plant_crash` has none, the plant is gone). A fault",
        "belongs to a run: the hub refuses one when no run is on the bus (it would hit the next run at a time of",
        "the last), or when its owner is not on the bus, or an `--at` already past, and inject given OUT_DIR an",
        "overrun's `--frames` the run has already started (a refusal is exit 2, as for any bad input; exit 1 is",
        "no answer from the hub); the faults still armed when a run ends end with it. Times are bounded (at",
        "most 1e7 s), an ended run's directory is refused by name. The owner makes the same checks on a request",
        "that reaches it any other way (a bare socket, a MAVLink command): the plant refuses a message it does not",
        "send, a window with no tick or send of its message in it, a start at or after the run's end, a fault",
        "identical to one already armed and a second crash; the executive an overrun on a frame that has started",
        "(`--frames`, or an `--at` inside a running frame: the whole request) and one identical to an overrun",
        "already armed; the hub a bus fault identical to one armed (a retried request), and a scenario may not",
        "list the same fault twice. Each refusal of the plant's or the executive's is a `fault_refused` warning,",
        "nothing is armed, and the hub passes the owner's answer back to the requester (`fswemu inject` on a",
        "bare socket: exit 2 with the reason; an owner that does not answer within 1 s: 'handed to ... (it did",
        "not confirm it)'). In lockstep a",
        "`plant_crash`'s `injected_plant_crash` is stamped at the plant's last tick, before the `plant_lost` it",
        "causes.",
        "",
        "Ctrl-C during `fswemu faults` lets the case in flight close its log (its run has the same Ctrl-C; it is",
        "killed only if it takes more than 10 s), keeps the runs and results of the cases done so far (`--json`",
        "prints them; `--doc` is not written, it is the whole catalogue's table) and exits 130 with a line saying",
        "where it stopped.",
        "",
        "## The catalogue",
        "",
        "| fault | owner | what is broken | detected (counter: count) | logged (first event) | fallback | response "
        "| log |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        c = r.case
        det = ", ".join(f"`{k}`: {r.counters[k]}" for k in c.counters if k in r.counters) or "**none**"
        ev = ", ".join(f"`{e}` {r.events[e]:.2f} s" for e in c.events if e in r.events) or "**none**"
        log = "complete" if r.complete and r.frames_logged >= r.frames_run else "**incomplete**"
        if r.same_traffic:
            log += ", traffic bit-identical"
        name = c.name.replace("_realtime", " (realtime)")
        resp = c.response + ("" if r.passed else f" — **FAILED: {'; '.join(r.problems)}**")
        row = f"| `{name}` | {OWNER[c.fault['kind']]} | {c.what} | {det} | {ev} | {c.fallback} | {resp} | {log} |"
        lines.append(row)
    lines += [
        "",
        "## The monitors, and what they cannot see",
        "",
        "The plant's sensor messages pass the input monitors before a task sees them ([monitor] in a scenario;",
        "flight_sw/executive/inputs.py). A refused frame is not taken in: the last good value stays, and the",
        "task's freshness limit turns a lasting fault into its stale-input fallback.",
        "",
        "- `full_scale_invalid` (default on): a value at its field's raw minimum or maximum is saturated or the",
        "  sensor's not-available pattern, which is how a NaN travels in a scaled-integer field. Encoders clamp",
        "  real values to full scale, so a sensor that saturates is refused too: that is deliberate.",
        '- `range = { "MSG.signal" = [lo, hi] }`: plausibility limits.',
        '- `max_step = { "MSG.signal" = d }`: a sample that moves more than d from the last good one is refused,',
        "  unless the next sample confirms it (a real change repeats, a noise spike does not).",
        "- `frozen_frames = { MSG = N }`: N payloads in a row unchanged, counter aside, mark a stuck sensor. Only",
        "  for sensors with noise: a quantised, noise-free signal at rest is legitimately constant, so a scenario",
        "  that turns a sensor's noise off (`--set aircraft.noise=false`, `robot.noise=false`, a zero noise_std)",
        "  flies without this monitor on its messages, and `fswemu run` says so in a note (summary.json `notes`).",
        "- `max_sync_gap`, `stall_warn_s`, `stall_timeout_s` (lockstep) and `sync_timeout_ms` (realtime) set the",
        "  SYNC plausibility window and the watchdogs.",
        "",
        "Not detectable by these monitors, by nature: a bias or a drift that stays inside the plausible range,",
        "and noise below the step limit. One sensor cannot tell them from flight; that needs redundancy (a",
        "second sensor, or an analytic one from a model), which the aircraft of the note does not have. The",
        "bias case above uses a bias that leaves the range, and the review shows the smaller ones in the truth.",
        "",
        "Lockstep handshake: bus faults leave SYNC and FRAME_DONE alone (a real flight computer sends no",
        "FRAME_DONE; SYNC is the plant's to lose with `sync_lost`/`sync_noise`), on any hub: the one `fswemu run`",
        "starts is given its catalogue's IDs, a hub started alone (`fswemu hub`) takes the built-in catalogue's,",
        "and `fswemu inject OUT_DIR` sends its run's. The plant does not wait for an answer to a SYNC it lost or",
        "garbled, and takes any later FRAME_DONE as an answer, so no fault can deadlock the lockstep.",
        "",
        "Replay (`fswemu replay`) reproduces every fault run bit for bit (tests/test_faults.py). For",
        "`bus_off` of the flight software, what it sent while its controller was off never reached the bus:",
        "the replay sets those frames aside (by queue time, inside the bus-off window its events logged) and",
        "counts them (`replayed_while_bus_off`); every other frame matches.",
        "",
        "Limits of the bus model: error frames of a corrupted frame are timed at the front of their instant,",
        "and the babble burst is timed first-come (every frame queued in the window waits for its end: exact",
        "for ID 0x000, pessimistic for a babbler of lower priority). Transmit error counters are not modelled;",
        "bus-off is injected directly.",
        "",
    ]
    return "\n".join(lines)


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "faults",
        help="fly every fault of the catalogue once, check detection, logging and response; write docs/faults.md",
        description="Runs one short lateral run per fault (about a minute in all) and checks that each fault is "
        "detected (counter), logged (event) and handled per its documented response, with a complete log. "
        "Ctrl-C lets the case in flight close its log, keeps the cases done so far and exits 130.",
    )
    p.add_argument("--out", default="runs/faults", help="where the runs go (default runs/faults)")
    p.add_argument("--doc", help="write the generated table here (e.g. docs/faults.md)")
    p.add_argument("--only", action="append", default=[], metavar="NAME", help="only this case (repeatable)")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.set_defaults(fn=cmd_faults)


def cmd_faults(a: argparse.Namespace) -> int:
    if a.doc and a.only:
        print("fswemu faults: --doc writes the whole catalogue's table; leave out --only", file=sys.stderr)
        return 2
    known = {c.name for c in CASES} | {str(c.fault["kind"]) for c in CASES}
    unknown = [n for n in a.only if n not in known]
    if unknown:  # a typo must not pass a CI job on zero cases
        names = ", ".join(c.name for c in CASES)
        print(f"fswemu faults: --only {', '.join(unknown)}: no such case (cases: {names})", file=sys.stderr)
        return 2
    if a.doc:  # checked before the minute of runs, not after: the table would be lost with it
        doc = Path(a.doc)
        if doc.is_dir() or not doc.parent.is_dir():
            why = "is a directory" if doc.is_dir() else f"no directory {doc.parent} to write it in"
            print(f"fswemu faults: --doc {a.doc}: {why}", file=sys.stderr)
            return 2
    work = Path(a.out).absolute()  # relative to where the user is
    try:
        results = run_catalogue(work, a.only)
    except CatalogueInterrupted as stop:
        return _report_interrupted(a, work, stop)
    if a.doc:
        Path(a.doc).write_text(render_doc(results))
    if a.json:
        _print_json(results)
    failed = [r.case.name for r in results if not r.passed]
    print(f"fswemu faults: {len(results) - len(failed)}/{len(results)} faults detected, logged and handled")
    if failed:
        print(f"fswemu faults: FAILED: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


def _print_json(results: Sequence[CaseResult]) -> None:
    rows = [
        {
            "name": r.case.name,
            "passed": r.passed,
            "problems": r.problems,
            "counters": r.counters,
            "events": r.events,
            "complete": r.complete,
        }
        for r in results
    ]
    print(json.dumps(rows, indent=2))


def _report_interrupted(a: argparse.Namespace, work: Path, stop: CatalogueInterrupted) -> int:
    """Ctrl-C: the cases judged so far stand (--json prints them; every run's directory stays in ``work``), the
    table is not written (it is the whole catalogue's), and one line says where it stopped."""
    done = stop.done
    if a.json:
        _print_json(done)
    failed = [r.case.name for r in done if not r.passed]
    judged = f"{len(done)} case(s) done, {len(done) - len(failed)} passed" + (
        f" (FAILED: {', '.join(failed)})" if failed else ""
    )
    parts = [f"fswemu faults: interrupted (Ctrl-C) {stop.at}", judged, f"their runs are in {work}"]
    if stop.how:
        parts.append(stop.how)
    if a.doc:
        parts.append(f"--doc {a.doc} not written")
    print("; ".join(parts), file=sys.stderr)
    return 128 + signal.SIGINT
