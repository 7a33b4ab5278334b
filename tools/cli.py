"""The ``fswemu`` command line."""

from __future__ import annotations

import argparse
import errno
import math
import os
import signal
import sys
from collections.abc import Callable
from pathlib import Path

from bus.schema import ConfigError

EPILOG = """\
examples:
  fswemu run scenarios/lateral.toml --out runs/lat            20 s software-in-the-loop, lockstep
  fswemu run scenarios/lateral.toml --out runs/rt --mode realtime --duration 10
  fswemu run scenarios/lateral.toml --out runs/x --set lateral_law.max_age_ms=40
  fswemu hub /tmp/bus.sock & fswemu run scenarios/lateral.toml --out runs/y --channel /tmp/bus.sock
  fswemu run scenarios/launch.toml --out runs/launch           VLS ascent, PA + PSG (~677 s simulated)
  fswemu mc scenarios/launch_mc.toml --runs 200 --out runs/mc  Monte Carlo, three guidance modes
  fswemu info runs/lat/run.mcap
  fswemu bench --json
"""


DESIGN_LATERAL_EPILOG = """\
MODEL.json: A, B, M, N (lists of rows); eigenvalues (a number, or [re, im] for each member of a
complex pair, listed as adjacent conjugates); desired_eigenvectors (one column per eigenvalue,
rows = states; entries a number, [re, im] or null for "not weighted"); optional
reference_elements ([row, column] pairs; default: the entries equal to 1) and Qg.

examples:
  fswemu design lateral --sweep                   Table 1 next to the note's
  fswemu design lateral --sweep --json --plot fig1.png
  fswemu design lateral --rho-g 0.05 --out gains/my_design.json
  fswemu design lateral --rho-g 0.05 --sampled    the sampled loop at 25..500 Hz
  fswemu design lateral --identify runs/lat/run.mcap
"""


def _workers(text: str) -> int:
    """--workers N: a count of processes, so at least one (argparse says so in one line)."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"{n}: at least one worker")
    return n


def _path(text: str) -> str:
    """A path option: an empty one (an unset shell variable) would mean the current directory, or a default file."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path")
    return text


def _bit_rate(low: int, high: int) -> Callable[[str], int]:
    """--bitrate N: bit/s in the range the scenario's [bus] accepts (argparse says so in one line)."""

    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number of bit/s") from None
        if not low <= n <= high:
            raise argparse.ArgumentTypeError(f"{n}: must be {low:,} to {high:,} bit/s")
        return n

    return parse


def _weight(text: str) -> float:
    """A design weight: a finite number >= 0 (nan or inf would silently give the direct solution)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"{text}: a weight must be a finite number >= 0")
    return v


def _cmd_run(a: argparse.Namespace) -> int:
    from tools.run import RunOptions, run

    rc = run(
        RunOptions(
            scenario=Path(a.scenario),
            out=Path(a.out),
            mode=a.mode,
            duration_s=a.duration,
            seed=a.seed,
            sets=a.set or [],
            channel=a.channel,
            progress=False if a.quiet else None,
            pin=None if a.pin == "auto" else a.pin == "on",
        )
    )
    # The run is over (its log closed, its exit status decided by the first signal): a Ctrl-C pressed again now
    # has nothing left to stop, and would only turn that status into a death by SIGINT while Python exits
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    return rc


def _cmd_hub(a: argparse.Namespace) -> int:
    from bus.hub import HubError, run_hub

    def ready() -> None:
        print(f"fswemu hub: serving {a.path} at {a.bitrate} bit/s (Ctrl-C to stop)", file=sys.stderr, flush=True)

    if a.data_bitrate < a.bitrate:
        print(
            f"fswemu hub: --data-bitrate {a.data_bitrate} is below --bitrate {a.bitrate}: a CAN FD frame switches to "
            "its data rate, which is at least the nominal one",
            file=sys.stderr,
        )
        return 2

    try:
        return run_hub(
            a.path, bitrate=a.bitrate, data_bitrate=a.data_bitrate, exit_when_empty=a.exit_when_empty, on_ready=ready
        )
    except HubError as exc:
        print(f"fswemu hub: {exc}", file=sys.stderr)
        return 2


def _cmd_bridge(a: argparse.Namespace) -> int:
    from bus.bridge import BridgeError, run_bridge
    from bus.node import BusConnectionError

    kwargs = {"bitrate": a.bitrate} if a.bitrate else {}
    try:
        return run_bridge(a.path, a.interface, a.can_channel, **kwargs)
    except BusConnectionError as exc:
        print(f"fswemu bridge: {exc}", file=sys.stderr)
        return 2
    except BridgeError as exc:  # it ran, then one side failed: not a start-up error
        print(f"fswemu bridge: stopped: {exc}", file=sys.stderr)
        return 1
    except Exception as exc:  # python-can raises interface-specific errors; the user needs the reason
        print(f"fswemu bridge: cannot open {a.interface} channel {a.can_channel}: {exc}", file=sys.stderr)
        return 2


def _cmd_design_lateral(a: argparse.Namespace) -> int:
    from tools.design_lateral import main_design_lateral

    return main_design_lateral(
        a.model, a.rho_e, a.rho_g, a.rho_r, a.sweep, a.json, a.plot, a.out, a.identify, a.sampled
    )


def _cmd_design_launch(a: argparse.Namespace) -> int:
    from tools.design_launch import main_design_launch

    return main_design_launch(
        Path(a.scenario) if a.scenario else None,
        Path(a.out) if a.out else None,
        verify=a.verify,
        quiet=a.quiet,
    )


def _cmd_design_robot(a: argparse.Namespace) -> int:
    from tools.design_robot import main_design_robot

    return main_design_robot(a.json)


def _cmd_mc(a: argparse.Namespace) -> int:
    from tools.mc import main_mc

    modes = None
    if a.guidance:
        modes = [m.strip() for g in a.guidance for m in g.split(",") if m.strip()]
    return main_mc(
        Path(a.scenario) if a.scenario else None,
        out=Path(a.out) if a.out else None,
        runs=a.runs,
        modes=modes,
        workers=a.workers,
        executor=a.executor,
        seed=a.seed,
        sets=a.set or [],
        error_budget_only=a.error_budget,
        rerun_dir=Path(a.rerun) if a.rerun else None,
        case=a.case,
        quiet=a.quiet,
    )


def _cmd_info(a: argparse.Namespace) -> int:
    from tools.info import info

    return info(Path(a.mcap), as_json=a.json)


def _cmd_robot_table(a: argparse.Namespace) -> int:
    from bus.schema import ConfigError
    from tools.robot_report import cpu_workers, main_robot_table

    try:
        return main_robot_table(
            a.scenario, a.out, a.set or [], a.workers or cpu_workers(), a.settle, a.json
        )
    except (ConfigError, ValueError) as exc:
        print(f"fswemu robot-table: {exc}", file=sys.stderr)
        return 2


def _cmd_bus_analyze(a: argparse.Namespace) -> int:
    from tools.bus_analyze import main_bus_analyze

    return main_bus_analyze(
        a.scenario,
        as_json=a.json,
        sets=a.set or [],
        fd=a.fd,
        bitrate=a.bitrate,
        data_bitrate=a.data_bitrate,
        period_scale=a.period_scale,
        error_rate=a.error_rate,
        error_burst=a.error_burst,
    )


def _cmd_replay(a: argparse.Namespace) -> int:
    from tools.replay import main_replay

    return main_replay(a.mcap, a.set or [], a.out, a.json)


def _cmd_export(a: argparse.Namespace) -> int:
    from tools.export import main_export

    # Neither flag: the output's suffix says (a .parquet file of CSV text would surprise every reader)
    parquet = a.parquet or (not a.csv and Path(a.out).suffix.lower() in (".parquet", ".pq"))
    return main_export(a.mcap, a.topic, a.out, "parquet" if parquet else "csv")


def _cmd_diff(a: argparse.Namespace) -> int:
    from tools.diff import main_diff

    return main_diff(a.run_a, a.run_b, a.html, a.json)


def _cmd_review(a: argparse.Namespace) -> int:
    from tools.review import main_review

    return main_review(a.mcap, a.html, a.limits, a.json)


def _cmd_budget(a: argparse.Namespace) -> int:
    from tools.budget import main_budget

    return main_budget(a.mcap, a.limits, a.junit, a.json, a.png)


def _cmd_salvage(a: argparse.Namespace) -> int:
    from tools.runlog.salvage import main_salvage

    return main_salvage(a.src, a.dst)


def _cmd_bench(a: argparse.Namespace) -> int:
    from tools.bench import BenchUsageError, bench

    # --only takes a name a time (repeatable) or a comma-separated list
    only = [n.strip() for arg in a.only for n in arg.split(",") if n.strip()] if a.only else None
    if a.only and not only:  # `--only ""` (an empty variable in a script) must not mean "everything"
        print("fswemu bench: --only names no benchmark; `fswemu bench --help` lists them", file=sys.stderr)
        return 2
    try:
        return bench(as_json=a.json, quick=a.quick, only=only)
    except BenchUsageError as exc:
        print(f"fswemu bench: {exc}", file=sys.stderr)
        return 2


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="fswemu",
        description="Onboard flight-software emulator: a fixed-rate cyclic executive against a separate plant "
        "process over a user-space virtual CAN bus, everything logged to MCAP.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = ap.add_subparsers(dest="cmd", metavar="COMMAND")
    sub.required = True

    r = sub.add_parser(
        "run",
        help="run a scenario (hub, flight software and plant as separate processes)",
        description="Run a scenario. Writes DIR/run.json at start, DIR/run.mcap, and DIR/summary.json "
        "at the end. Exit status: 0 ok, 1 the run failed (a process died or stalled), 2 bad input.",
    )
    r.add_argument("scenario", help="scenario TOML file (e.g. scenarios/lateral.toml)")
    r.add_argument("--out", required=True, type=_path, metavar="DIR", help="output directory (created if needed)")
    r.add_argument("--mode", choices=("lockstep", "realtime"), help="override [scenario] mode")
    r.add_argument("--duration", type=float, metavar="S", help="override [scenario] duration_s (simulated seconds)")
    r.add_argument("--seed", type=int, metavar="N", help="override [scenario] seed")
    r.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override any scenario key by dotted path, e.g. lateral_law.max_age_ms=30 (repeatable)",
    )
    r.add_argument("--channel", metavar="PATH", help="join the hub at PATH instead of starting one")
    r.add_argument(
        "--pin",
        choices=("auto", "on", "off"),
        default="auto",
        help="CPU pinning: lockstep puts plant, hub and flight software on one core and the logger on "
        "another (auto: when there are two or more cores)",
    )
    r.add_argument("-q", "--quiet", action="store_true", help="no progress line")
    r.set_defaults(fn=_cmd_run)

    h = sub.add_parser(
        "hub",
        help="run a bus hub alone",
        description="Serve a user-space CAN bus on a Unix socket. "
        "Attach with fswemu run --channel PATH, python -m can.logger -i fswemu -c PATH, or cantools.",
    )
    h.add_argument("path", help="socket path to create (mode 0600)")
    h.add_argument(
        "--bitrate", type=_bit_rate(10_000, 1_000_000), default=1_000_000, help="nominal bit rate (default 1 Mbit/s)"
    )
    h.add_argument(
        "--data-bitrate",
        type=_bit_rate(10_000, 16_000_000),
        default=2_000_000,
        help="CAN FD data-phase bit rate (default 2 Mbit/s)",
    )
    h.add_argument("--exit-when-empty", action="store_true", help="stop when the last node has left")
    h.set_defaults(fn=_cmd_hub)

    g = sub.add_parser(
        "bridge",
        help="copy frames between a hub and a python-can bus (e.g. SocketCAN vcan0)",
        description="Join the hub at PATH and copy every frame to and from a python-can bus, so that "
        "tools or real controllers on SocketCAN (vcan0, can0) or a USB adapter share the emulated bus. "
        "Realtime only: the other side has no simulation time.",
    )
    g.add_argument("path", help="hub socket")
    g.add_argument("--interface", default="socketcan", help="python-can interface (default socketcan)")
    g.add_argument("--can-channel", default="vcan0", help="channel on that interface (default vcan0)")
    g.add_argument(
        "--bitrate",
        type=_bit_rate(10_000, 1_000_000),
        default=0,
        help="nominal bit rate, for interfaces that set it (default: leave the interface's own)",
    )
    g.set_defaults(fn=_cmd_bridge)

    d = sub.add_parser("design", help="control-law design tools")
    dsub = d.add_subparsers(dest="what", metavar="LAW")
    dsub.required = True
    dl = dsub.add_parser(
        "lateral",
        help="gain-weighted eigenspace assignment (the lateral-directional law)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Design G for u_c = G z by gain-weighted eigenspace assignment: the l desired eigenvalues are "
        "placed exactly; rho_g/rho_e trades eigenvector error J_e against gain magnitude J_g.",
        epilog=DESIGN_LATERAL_EPILOG,
    )
    dl.add_argument("model", nargs="?", help="MODEL.json (default: the note's example aircraft)")
    dl.add_argument("--rho-e", type=_weight, help="weight of the eigenvector error (default 1)")
    dl.add_argument("--rho-g", type=_weight, help="weight of the gain magnitude (default 0: the direct solution)")
    dl.add_argument(
        "--rho-r",
        type=_weight,
        help="weight of the eigenvector reference constraint (default 100 * max(rho_e, rho_g), as in the note)",
    )
    dl.add_argument(
        "--sweep", action="store_true", help="the note's ten weightings (Table 1); not with --rho-e/-g/-r or --out"
    )
    dl.add_argument("--json", action="store_true", help="machine-readable output")
    dl.add_argument(
        "--plot",
        metavar="FIG",
        help="draw Fig. 1 (J_g against J_e over the sweep); the extension is the format (.png, .pdf, .svg, ...)",
    )
    dl.add_argument(
        "--out",
        type=_path,
        metavar="GAINS",
        help="write a new gains file for the lateral_law task (never over an existing file)",
    )
    dl.add_argument(
        "--sampled",
        action="store_true",
        help="also the sampled loop's eigenvalues at 25..500 Hz for both feed-through handlings, of the design "
        "(with --sweep: its first); with --json one document {\"design\" or \"designs\", \"sampled\"}",
    )
    dl.add_argument(
        "--identify",
        metavar="RUN.mcap",
        help="identify dutch roll, roll and spiral modes from a run's /plant/aircraft/truth (alone, or with --json)",
    )
    dl.set_defaults(fn=_cmd_design_lateral)
    dn = dsub.add_parser(
        "launch",
        help="the nominal VLS ascent and the guidance's mission file",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Design the nominal open-loop ascent by shooting (real flight software and plant, in "
        "process, guidance mode none): pitch-over rate, 3rd-stage rate, program azimuth and 4th-stage timing "
        "until the orbit is the target, then calibrate the guidance equations on it and write the mission file.",
        epilog="examples:\n  fswemu design launch --verify\n  fswemu design launch --out /tmp/mission.toml",
    )
    dn.add_argument("--scenario", type=_path, help="launch scenario (default: scenarios/launch.toml)")
    dn.add_argument(
        "--out", type=_path, help="mission file to write (default: flight_sw/apps/guidance/vls_mission.toml)"
    )
    dn.add_argument("--verify", action="store_true", help="then fly the nominal vehicle with PA and PA+PSG")
    dn.add_argument("-q", "--quiet", action="store_true", help="no iteration log")
    dn.set_defaults(fn=_cmd_design_launch)
    dr = dsub.add_parser(
        "robot",
        help="the flexible robot's closed-loop poles against the note's, its modes and the input shapers",
        description="Linearise the two-link flexible robot (sim_plant/robot/robot.toml) under the note's PD law, "
        "print its twelve closed-loop poles next to the note's, the modes, and the ZV, ZVD and EI shapers for the "
        "two lowest lightly damped pairs (multi-mode).",
    )
    dr.add_argument("--json", action="store_true", help='{"poles", "paper_poles", "modes", "shapers", ...}')
    dr.set_defaults(fn=_cmd_design_robot)

    m = sub.add_parser(
        "mc",
        help="Monte Carlo campaign of a launch scenario (guidance modes side by side)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Fly N dispersed cases of SCENARIO in each guidance mode (same seeds across modes) through "
        "the in-process transport, on local workers or a dask cluster. Writes DIR/cases.csv, DIR/summary.json, "
        "DIR/dispersion.png (with --error-budget instead DIR/error_budget.csv, .png and .json, and the campaign's "
        "files left as they were). Rows are kept in DIR/cases.partial.csv (error_budget.partial.csv) as they "
        "finish, so a campaign stopped early keeps what it flew.",
        epilog="examples:\n"
        "  fswemu mc scenarios/launch_mc.toml --runs 200 --out runs/mc\n"
        "  fswemu mc scenarios/launch_mc.toml --runs 50 --guidance pa+psg --workers 2 --out runs/mc_psg\n"
        "  fswemu mc scenarios/launch_mc.toml --error-budget --out runs/budget\n"
        "  fswemu mc --rerun runs/mc --case 17\n"
        "  fswemu mc scenarios/launch_mc.toml --runs 1000 --executor dask://127.0.0.1:8786 --out runs/big",
    )
    m.add_argument(
        "scenario", nargs="?", type=_path, help="scenario with an [mc] section (e.g. scenarios/launch_mc.toml)"
    )
    m.add_argument("--runs", type=int, help="cases per guidance mode (default: [mc] runs, else 200)")
    m.add_argument(
        "--guidance",
        action="append",
        metavar="none|pa|pa+psg",
        help="guidance mode(s), repeatable or comma-separated (default: [mc] guidance, else all three)",
    )
    m.add_argument("--workers", type=_workers, help="local worker processes (default: the CPUs available)")
    m.add_argument("--executor", metavar="dask://HOST:PORT", help="run the cases on a dask.distributed scheduler")
    m.add_argument("--seed", type=int, help="campaign seed (default: [mc] seed, else 1)")
    m.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario value (repeatable)")
    m.add_argument("--out", type=_path, metavar="DIR", help="output directory")
    m.add_argument("--error-budget", action="store_true", help="each dispersion alone at +/-3 sigma, per mode")
    m.add_argument("--rerun", type=_path, metavar="DIR", help="re-fly one case of the campaign in DIR (with --case)")
    m.add_argument("--case", type=int, help="the case to re-run")
    m.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    m.set_defaults(fn=_cmd_mc)

    rt = sub.add_parser(
        "robot-table",
        help="the flexible robot flown with both laws and every shaper: tracking error and residual vibration",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Fly SCENARIO (a [robot] scenario) with law pd and fblin, each with shaper none, zv, zvd and "
        "ei, and zvd and ei designed for frequencies 20 % low and high, in-process (the frames of fswemu run). "
        "Writes DIR/summary.json (robot_table), DIR/robot_table.txt and DIR/tip_path.png (tip path against the "
        "command). Definitions: docs/robot.md.",
        epilog="example:\n  fswemu robot-table scenarios/robot.toml --out runs/robot_table\n"
        "  fswemu info runs/robot_table/summary.json",
    )
    rt.add_argument("scenario", help="robot scenario (e.g. scenarios/robot.toml)")
    rt.add_argument("--out", required=True, type=_path, metavar="DIR", help="output directory (not a fswemu run's)")
    rt.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override a scenario value (repeatable; not robot.law, robot.shaper, robot.mode_error: the rows set them)",
    )
    rt.add_argument("--workers", type=_workers, help="worker processes (default: the CPUs available)")
    rt.add_argument(
        "--settle",
        type=float,
        default=1.8,
        metavar="S",
        help="residual window starts S after each motion ends (0 <= S < the scenario's dwell_s)",
    )
    rt.add_argument("--json", action="store_true", help="print summary.json instead of the table")
    rt.set_defaults(fn=_cmd_robot_table)

    rp = sub.add_parser(
        "replay",
        help="re-run the flight software alone on a recorded run's input frames and compare its outputs",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Feed the plant frames recorded in RUN.mcap (as the hub delivered them) to the flight software "
        "built from the run's own scenario, schedule and catalogue (no plant, no hub), and compare every frame it "
        "sends with the recorded ones: bit-exact, or the first divergence (tick, time, message, signal, both "
        "values) and a count of differing frames per message. With --set it is a what-if on the same inputs. "
        "Exit 0 bit-exact, 1 not, 2 on error. Lockstep and realtime logs.",
        epilog="examples:\n  fswemu replay runs/lateral/run.mcap\n"
        "  fswemu replay runs/lateral/run.mcap --set lateral_law.design=0.05 --json",
    )
    rp.add_argument("mcap", help="run.mcap (a salvaged crash log replays up to its end)")
    rp.add_argument("--set", action="append", metavar="KEY=VALUE", help="what-if: override a scenario value")
    rp.add_argument("--out", type=_path, metavar="DIR", help="write the replay's log DIR/run.mcap and DIR/replay.json")
    rp.add_argument("--json", action="store_true", help='{"bit_exact", "frames_compared", "first_divergence", ...}')
    rp.set_defaults(fn=_cmd_replay)

    ex = sub.add_parser(
        "export",
        help="one topic of a run.mcap as a CSV or Parquet table",
        description="A row per message, a column per key (vectors as NAME_0, NAME_1, ...; nested objects a.b), "
        "log_time_ns first, in time order. Crashed logs export up to their end.",
        epilog="example: fswemu export runs/robot/run.mcap --topic /plant/robot/truth --parquet truth.parquet",
    )
    ex.add_argument("mcap", help="run.mcap")
    ex.add_argument("--topic", required=True, help="e.g. /plant/robot/truth, /fsw/timing, /can/ACCEL_CMD")
    fmt = ex.add_mutually_exclusive_group()
    fmt.add_argument("--csv", action="store_true", help="CSV (the default, except for an OUT ending .parquet or .pq)")
    fmt.add_argument("--parquet", action="store_true", help="Parquet (pyarrow, zstd; the default for OUT.parquet)")
    ex.add_argument("out", help="output file")
    ex.set_defaults(fn=_cmd_export)

    df = sub.add_parser(
        "diff",
        help="two runs side by side: configuration, parameters, timing, key signals",
        description="Configuration (the resolved scenarios) and parameter (the tasks' recorded configuration) "
        "differences, timing statistics and differing counters side by side, and the key signals of every plant "
        "model overlaid with their largest difference. --html writes one self-contained report with the plots.",
        epilog="example: fswemu diff runs/rho0/run.mcap runs/rho005/run.mcap --html diff.html",
    )
    df.add_argument("run_a", help="RUN_A.mcap")
    df.add_argument("run_b", help="RUN_B.mcap")
    df.add_argument("--html", metavar="REPORT.html", help="self-contained HTML report with the plots embedded")
    df.add_argument("--json", action="store_true", help="the comparison as JSON")
    df.set_defaults(fn=_cmd_diff)

    rv = sub.add_parser(
        "review",
        help="anomaly review of a run: event timeline, limit checks, per-app plots, HTML report",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="A timeline of every warning or worse (stale data, fallbacks, deadline misses, skipped slots, "
        "safe mode, faults, process exits) and of the timing records' overruns and skips, limit checks on signals "
        "from a limits file, per-app plots (launch, lateral, robot), the bus load over time and the first anomaly "
        "in its context, in one self-contained HTML file; a short summary on the terminal. Exit 0 when every "
        "limit holds, 1 when one is violated or the run failed, 2 on bad input.",
        epilog="example: fswemu review runs/all/run.mcap --limits docs/review_limits.toml --html review.html",
    )
    rv.add_argument("mcap", help="run.mcap (crashed logs too)")
    rv.add_argument("--html", metavar="REPORT.html", help="self-contained HTML report")
    rv.add_argument("--limits", metavar="LIMITS.toml", help='[limits."MODEL.SIGNAL"] max / min / max_abs / after_s')
    rv.add_argument("--json", action="store_true", help="the review as JSON")
    rv.set_defaults(fn=_cmd_review)

    ba = sub.add_parser("bus", help="CAN bus tools: response-time analysis")
    bsub = ba.add_subparsers(dest="what", metavar="TOOL")
    bsub.required = True
    an = bsub.add_parser(
        "analyze",
        help="CAN load and worst-case response time of every message (Tindell, revised by Davis et al. 2007)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="The messages a scenario puts on the bus (SYNC and FRAME_DONE every minor frame, the plant "
        "models' sensors, the scheduled tasks' outputs) at their periods, with worst-case bit stuffing, queuing "
        "jitter and blocking; deadline = period unless the catalogue sets one. Also the exact per-tick timing of "
        "the lockstep traffic. Exit 0 when every message meets its deadline, 1 when one does not, 2 on bad input.",
        epilog="examples:\n  fswemu bus analyze --scenario scenarios/all.toml\n"
        "  fswemu bus analyze --scenario scenarios/robot.toml --period-scale 0.5          # the robot at 1 kHz\n"
        "  fswemu bus analyze --scenario scenarios/robot.toml --period-scale 0.5 --fd --data-bitrate 5000000",
    )
    an.add_argument("--scenario", type=_path, help="scenario (default: every periodic message of the catalogue)")
    an.add_argument("--json", action="store_true", help='{"messages": {NAME: {"period_ms", "wcrt_us", ...}}, ...}')
    an.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario value (repeatable)")
    an.add_argument("--fd", action="store_true", help="every data frame as CAN FD with bit-rate switching")
    an.add_argument("--bitrate", type=int, help="nominal bit rate (default: the scenario's [bus] bitrate)")
    an.add_argument("--data-bitrate", type=int, help="CAN FD data-phase bit rate (default: [bus] data_bitrate)")
    an.add_argument(
        "--period-scale", type=float, default=1.0, metavar="X", help="every period and the minor frame times X"
    )
    an.add_argument("--error-rate", type=float, metavar="PER_S", help="error model: errors per second")
    an.add_argument("--error-burst", type=int, default=0, metavar="N", help="error model: errors in one burst")
    an.set_defaults(fn=_cmd_bus_analyze)

    bg = sub.add_parser(
        "budget",
        help="timing-budget verdict of a run: every task, minor frame, rate group and CAN message against its limit",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Per task: activations, execution time min/mean/p99/p99.9/max (wall and CPU; and the emulated "
        "onboard computer's with executive.cpu_scale), budget, margin, overruns. Per minor frame: utilisation "
        "histogram, the worst frame and what ran in it. Per rate group: slips. Per CAN message: latency queued to "
        "delivered against its analysed worst-case response time. Each limit is a verdict: exit 0 when all pass, "
        "1 when one fails, 2 on bad input. Limits default to the schedule's budgets (docs/budget.md).",
        epilog="example:\n  fswemu run scenarios/all.toml --duration 60 --out runs/all\n"
        "  fswemu budget runs/all/run.mcap --limits limits.toml --junit budget.xml --png runs/all/budget",
    )
    bg.add_argument("mcap", help="run.mcap")
    bg.add_argument("--limits", metavar="LIMITS.toml", help="[tasks.NAME], [messages.NAME], [frame] limits")
    bg.add_argument("--junit", metavar="FILE", help="write the verdicts as JUnit XML (a testcase per limit)")
    bg.add_argument("--json", action="store_true", help="the whole report as JSON")
    bg.add_argument("--png", metavar="DIR", help="utilisation per slot and execution-time histograms")
    bg.set_defaults(fn=_cmd_budget)

    i = sub.add_parser(
        "info",
        help="topics, counts, duration and timing summary of a run.mcap",
        description="Topics and message counts, simulated duration, how the run ended (and its warnings), the "
        "timing summary per task and minor frame, bus load and counters, of a run.mcap; a crashed (unfinished) "
        "log too. Exit 2 when the file is not a fswemu run log, or is damaged anywhere.",
    )
    i.add_argument("mcap", help="run.mcap (or a robot-table summary.json: prints its table)")
    i.add_argument("--json", action="store_true", help="machine-readable output")
    i.set_defaults(fn=_cmd_info)

    s = sub.add_parser(
        "salvage",
        help="rebuild a complete MCAP from a crashed (truncated) log",
        description="Copy every whole record of a crashed run's log (no footer, a chunk cut short) into a "
        "complete, indexed MCAP that every reader opens; says how many messages it kept and what it dropped. "
        "DST may be a symlink (written through); it is never SRC. Exit status: 0 everything the source holds was "
        "recovered (a finished log, or one a crash cut short); 1 the source was damaged and the output lacks some of "
        "it (the report says which chunks, messages per topic, log-time span); 2 nothing written.",
    )
    s.add_argument("src", help="damaged .mcap")
    s.add_argument("dst", help="repaired .mcap to write")
    s.set_defaults(fn=_cmd_salvage)

    from tools.faults import add_parser as add_faults
    from tools.inject import add_parser as add_inject

    add_inject(sub)
    add_faults(sub)

    from tools.bench import BENCHMARKS

    b = sub.add_parser(
        "bench",
        help="benchmarks, measured side by side in one run",
        description="Speed figures measured side by side in one run, with their targets (docs/performance.md).",
        epilog="benchmarks (--only NAME):\n" + "\n".join(f"  {k:<9} {v}" for k, v in BENCHMARKS.items()),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    b.add_argument("--json", action="store_true", help="print the results as JSON")
    b.add_argument("--quick", action="store_true", help="shorter runs (noisier figures)")
    b.add_argument(
        "--only", action="append", metavar="NAME", help="run only these benchmarks (repeatable, or NAME,NAME,...)"
    )
    b.set_defaults(fn=_cmd_bench)

    from tools.accel import add_parser as add_accel
    from tools.fuzz import add_parser as add_fuzz

    add_fuzz(sub)
    add_accel(sub)
    return ap


_WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS, errno.EIO})


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    a = ap.parse_args(argv)
    try:
        return int(a.fn(a))
    except ConfigError as exc:
        print(f"fswemu {a.cmd}: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `fswemu budget RUN | head`: the reader has all it wanted
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # so the exit's flush cannot raise again
        return 141  # 128 + SIGPIPE, what a shell expects of a pipeline's writer
    except OSError as exc:
        if exc.filename is None and exc.errno in _WRITE_ERRNOS:
            # a write that failed after the open (a full disk, /dev/full): the file is not in the exception,
            # but what happened is plain
            print(f"fswemu {a.cmd}: cannot write the output: {exc.strerror or exc}", file=sys.stderr)
            return 2
        if exc.filename is None:
            raise  # not a file the user named: the system's or ours, and its traceback is the report
        # An output directory that cannot be made, a file that cannot be read: which, and why, in one line
        print(f"fswemu {a.cmd}: {exc.filename}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
