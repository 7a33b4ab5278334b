"""``fswemu run``: start hub, flight software and plant as separate processes; log everything.

Sequence: validate the whole scenario (nothing starts on a bad file) -> private run directory
(mode 0700: the bus socket and the telemetry socket live there) -> hub (unless --channel) ->
this process joins the bus as a monitor and listens for telemetry -> flight software -> plant ->
once both are on the bus, a broadcast 'start' (with the realtime epoch) -> log until both have
finished -> summary.json.

Every child gets PR_SET_PDEATHSIG, so none outlives this process; the hub stops when the last
node leaves; the plant stops when the flight software leaves. A child that dies is reported by
name, PID and signal, and the log written so far is closed properly (it stays readable).
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import datetime as _dt
import json
import os
import platform
import selectors
import signal
import socket
import stat
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bus.catalogue import CatalogueError, load_catalogue
from bus.faults import HANDSHAKE_MESSAGES
from bus.node import BusConnectionError, BusNode
from bus.schema import ConfigError
from bus.telemetry import RecordReader
from bus.wire import PACKET_HEADER, PKT_CONTROL, PKT_FRAMES, PKT_NODE, unpack_json
from flight_sw.config import build_flight_software
from sim_plant.process import Plant
from tools.flightfiles import attach_flight_files
from tools.logsink import RunLogger
from tools.scenario import Scenario, load_scenario

PR_SET_PDEATHSIG = 1
NO_PROGRESS_TIMEOUT_S = 60.0
CHILD_GRACE_S = 2.0


HUB_START_TIMEOUT_S = 30.0


class _Terminated(BaseException):
    """SIGTERM or SIGHUP reached the runner: the run stops as on Ctrl-C (the signal's name).

    A BaseException, as KeyboardInterrupt is: the handler raises it wherever the runner happens to be, and an
    ``except Exception`` there (the logger's guard around decoding a MAVLink packet) must not swallow it, or the
    run goes on with the signal ignored from then on (seen in CI: the runner still running 30 s later)."""


def run_warnings(summary: dict[str, Any], bitrate: int) -> list[str]:
    """What a run that ended well still should not pass unremarked (summary.json ``warnings``)."""
    out = []
    bus = summary.get("bus") or {}
    load = bus.get("load_pct")
    if load is not None and load > 100.0:
        waits = [
            (m["latency_us"]["max"], name)
            for name, m in (bus.get("messages") or {}).items()
            if (m.get("latency_us") or {}).get("max") is not None
        ]
        worst = f"; frames waited up to {max(waits)[0] / 1000:g} ms ({max(waits)[1]})" if waits else ""
        out.append(
            f"bus load {load:.1f} %: the bus cannot carry this traffic at {bitrate} bit/s, "
            f"its queues grew for the whole run{worst}; 'fswemu bus analyze' bounds each message"
        )
    link_error = (summary.get("mavlink") or {}).get("error")
    if link_error:  # checked before the start; a port taken since then: the run flew without its ground link
        out.append(f"{link_error}; the run went on without it")
    return out


def _check_channel(channel: str, rates: tuple[int, int]) -> None:
    """Refuse a --channel with no hub behind it, as bad input: nothing started, nothing written."""
    try:
        mode = os.stat(channel).st_mode
    except FileNotFoundError:
        raise ConfigError(
            f"--channel {channel}: no bus there (is a hub running? start one with 'fswemu hub {channel}')"
        ) from None
    except OSError as exc:
        raise ConfigError(f"--channel {channel}: {exc.strerror or exc}") from None
    if not stat.S_ISSOCK(mode):
        raise ConfigError(f"--channel {channel}: not a bus socket (a hub's PATH, as given to 'fswemu hub PATH')")
    try:
        probe = BusNode(channel, "fswemu-run-probe", role="monitor", connect_timeout_s=HUB_START_TIMEOUT_S)
    except BusConnectionError as exc:
        raise ConfigError(f"--channel {channel}: {exc}") from None
    hub_rates = (probe.bitrate, probe.data_bitrate)
    probe.close()
    if hub_rates != rates:
        # the hub's bus model times every frame: a run on another bit rate than its scenario's is another test
        raise ConfigError(
            f"--channel {channel}: that hub runs at {hub_rates[0]} bit/s (data phase {hub_rates[1]}), the scenario's "
            f"[bus] at {rates[0]} (data phase {rates[1]}): start the hub with --bitrate {rates[0]} --data-bitrate "
            f"{rates[1]}, or --set bus.bitrate={hub_rates[0]} --set bus.data_bitrate={hub_rates[1]}"
        )


ACCEL_NOTE_PREFIX = "fswemu: compiled modules not used"  # bus/_accel.py's note on a stale build


class RunError(RuntimeError):
    pass


@dataclass
class RunOptions:
    scenario: Path
    out: Path
    mode: str | None = None
    duration_s: float | None = None
    seed: int | None = None
    sets: list[str] = field(default_factory=list)
    channel: str | None = None
    progress: bool | None = None  # None: on when stderr is a terminal
    pin: bool | None = None  # None: pin the lockstep chain to one core when there are two or more


@dataclass
class Child:
    name: str
    proc: subprocess.Popen[bytes]
    log_path: Path
    pidfd: int = -1
    returncode: int | None = None
    t_exit: float = 0.0

    def describe_exit(self) -> str:
        rc = self.returncode
        if rc is None:
            return "still running"
        if rc < 0:
            try:
                sig = signal.Signals(-rc).name
            except ValueError:
                sig = str(-rc)
            return f"was killed by signal {-rc} ({sig})"
        return f"exited with status {rc}"

    def stderr_tail(self, lines: int = 5) -> str:
        """The process's last words: its stderr's last lines, without the start-up notes (which build ran)
        that say nothing of why it ended."""
        try:
            text = self.log_path.read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        text = [ln for ln in text if not ln.startswith(ACCEL_NOTE_PREFIX)]
        return "\n".join(text[-lines:])


def _preexec(cpus: set[int] | None) -> Any:
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)

    def fn() -> None:
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        if cpus:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, cpus)

    return fn


def _versions() -> dict[str, str]:
    from importlib import metadata

    from bus import _accel

    # which build ran the hot path: the results are the same, the speed is not (bus/_accel.py)
    out = {"python": platform.python_version(), "hot_path": "mypyc" if _accel.active() else "python"}
    for pkg in ("fswemu", "numpy", "scipy", "python-can", "mcap", "pymavlink", "cantools", "zstandard", "msgspec"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def _git_revision(where: Path) -> str:
    try:
        rev = subprocess.run(["git", "-C", str(where), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
        dirty = subprocess.run(
            ["git", "-C", str(where), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=5,
        )
    except (OSError, subprocess.TimeoutExpired):
        return "unknown"
    if rev.returncode != 0:
        return "unknown"
    return rev.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")


class Runner:
    def __init__(self, opts: RunOptions) -> None:
        self.opts = opts
        self.scn: Scenario = load_scenario(
            opts.scenario, opts.sets, mode=opts.mode, duration_s=opts.duration_s, seed=opts.seed
        )
        r = self.scn.resolved
        try:
            self.catalogue = load_catalogue(
                r["bus"]["dbc"], period_overrides_ms=r["bus"]["periods_ms"], offsets_ms=r["bus"].get("offsets_ms")
            )
            self.fsw = build_flight_software(r, self.catalogue)
            from tools.inject import check_scenario_faults

            check_scenario_faults(self.fsw.faults, r, self.catalogue)  # what only the run knows: its plant, its end
            from flight_sw.mavlink.link import check_ground_link

            check_ground_link(self.fsw.tasks.get("mavlink"))  # a port in use, a host that does not resolve: exit 2
            Plant(r, self.catalogue)  # builds every model: validates the plant's sections now, not in a child
        except (ConfigError, CatalogueError) as exc:
            msg = str(exc)
            raise ConfigError(msg if msg.startswith("/") else f"{opts.scenario}: {msg}") from None
        self.children: dict[str, Child] = {}
        self.pre_start_frames = 0  # frames on a shared bus before this run's start: counted, not logged
        self.progress = opts.progress if opts.progress is not None else sys.stderr.isatty()
        self.mode = r["run"]["mode"]

    # -- processes --------------------------------------------------------------------------------
    def _spawn(self, name: str, argv: list[str], cpus: set[int] | None, pass_fds: tuple[int, ...] = ()) -> Child:
        log_path = self.opts.out / f"{name}.log"
        with open(log_path, "wb") as log:
            proc = subprocess.Popen(
                argv,
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=log,
                preexec_fn=_preexec(cpus),
                pass_fds=pass_fds,
                close_fds=True,
            )
        child = Child(name, proc, log_path)
        try:
            child.pidfd = os.pidfd_open(proc.pid)
        except (AttributeError, OSError):
            child.pidfd = -1
        self.children[name] = child
        return child

    def _cpu_plan(self) -> tuple[set[int] | None, set[int] | None, set[int] | None]:
        """(hub and plant, flight software, logger) CPU sets.

        Lockstep: the plant -> hub -> flight software -> hub -> plant chain is strictly sequential,
        and on this class of VM a wake-up across cores costs about twice one on the same core, so
        the whole chain shares one core and the logger gets the other(s) (docs/lockstep.md has the
        measurements). Realtime: the flight software gets a core of its own so that its deadlines
        are not disturbed by the others.
        """
        try:
            cpus = sorted(os.sched_getaffinity(0))
        except AttributeError:
            return None, None, None
        pin = self.opts.pin if self.opts.pin is not None else len(cpus) >= 2
        if not pin or len(cpus) < 2:
            return None, None, None
        first, rest = {cpus[0]}, set(cpus[1:])
        if self.mode == "lockstep":
            return first, first, rest
        return first, rest, first

    def run(self) -> int:
        opts = self.opts
        if opts.channel is not None:
            bus = self.scn.resolved["bus"]
            # before --out gets a log of a run that cannot start
            _check_channel(opts.channel, (int(bus["bitrate"]), int(bus["data_bitrate"])))
        try:
            opts.out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:  # a file in the way, no permission: said before anything starts
            raise ConfigError(f"--out {opts.out}: cannot create the directory ({exc.strerror or exc})") from None
        if not os.access(opts.out, os.W_OK | os.X_OK):
            raise ConfigError(f"--out {opts.out}: the directory is not writable")
        for note in self.scn.notes:
            print(f"fswemu run: note: {note}", file=sys.stderr)
        rundir = Path(tempfile.mkdtemp(prefix="fswemu-"))  # 0700 by construction
        resolved = self.scn.resolved
        config_path = rundir / "scenario.json"
        config_path.write_text(json.dumps(resolved, indent=1))
        (opts.out / "scenario.resolved.json").write_text(json.dumps(resolved, indent=1))
        chain_cpus, fsw_cpus, log_cpus = self._cpu_plan()
        if log_cpus:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, log_cpus)

        channel = opts.channel or str(rundir / "bus.sock")
        mcap_path = opts.out / "run.mcap"
        started = time.perf_counter()
        started_utc = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
        stream = open(mcap_path, "wb")  # noqa: SIM115 - closed in finally after the logger finishes
        logger = RunLogger(
            stream,
            self.catalogue,
            bitrate=resolved["bus"]["bitrate"],
            data_bitrate=resolved["bus"]["data_bitrate"],
            tlog_path=opts.out / "run.tlog",  # the MAVLink ground link's traffic, when there is one
        )
        sel = selectors.DefaultSelector()
        failure: str | None = None
        interrupted = False
        monitor: BusNode | None = None
        tele_listener: socket.socket | None = None
        summary: dict[str, Any] = {}
        stop_signal: list[int] = []

        # The first signal stops the run; every later one (an impatient second Ctrl-C, a `timeout` that signals
        # again, SIGINT and SIGTERM arriving together) is ignored: raised while the log is being closed it would
        # leave it cut short and no summary.json. Closing takes seconds at most (the children's grace).
        closing: list[bool] = []

        def _terminate(signum: int, _frame: Any) -> None:
            # `timeout`, a CI cancel, systemd: stop as on Ctrl-C, closing the log and writing summary.json
            if closing:
                return
            closing.append(True)
            stop_signal.append(signum)
            raise _Terminated(signal.Signals(signum).name)

        def _interrupt(_signum: int, _frame: Any) -> None:
            if closing:
                return
            closing.append(True)
            raise KeyboardInterrupt

        previous = {sig: signal.signal(sig, _terminate) for sig in (signal.SIGTERM, signal.SIGHUP)}
        previous[signal.SIGINT] = signal.signal(signal.SIGINT, _interrupt)
        try:
            if opts.channel is None:
                r_fd, w_fd = os.pipe()
                self._spawn(
                    "hub",
                    [
                        sys.executable,
                        "-m",
                        "bus.hub",
                        channel,
                        "--exit-when-empty",
                        "--bitrate",
                        str(resolved["bus"]["bitrate"]),
                        "--data-bitrate",
                        str(resolved["bus"]["data_bitrate"]),
                        "--handshake-ids",
                        ",".join(str(self.catalogue.message(m).frame_id) for m in HANDSHAKE_MESSAGES),
                        "--ready-fd",
                        str(w_fd),
                    ],
                    chain_cpus,
                    pass_fds=(w_fd,),
                )
                os.close(w_fd)
                # generous: on a loaded machine (a test suite and a compiler beside it) the hub's start-up,
                # imports and the compiled-build check, has been seen to take over 10 s
                ready = _read_with_timeout(r_fd, HUB_START_TIMEOUT_S)
                os.close(r_fd)
                if b"ready" not in ready:
                    why = self.children["hub"].stderr_tail() or f"not ready within {HUB_START_TIMEOUT_S:g} s"
                    raise RunError(f"the bus hub did not start: {why}")
            try:
                monitor = BusNode(channel, "logger", role="monitor")
            except BusConnectionError as exc:
                raise RunError(str(exc)) from None
            busy = sorted(n for n in monitor.nodes.values() if n in ("fsw", "plant"))
            if busy:
                # one run per bus: a second one would take the first's nodes for its own, and log their traffic
                raise RunError(
                    f"the bus at {channel} already carries a run (its {' and '.join(busy)} are on it): one run "
                    "per bus; wait for it to end, or start another hub"
                )
            monitor.sock.setblocking(False)
            tele_path = str(rundir / "telemetry.sock")
            tele_listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            tele_listener.bind(tele_path)
            os.chmod(tele_path, 0o600)
            tele_listener.listen(8)
            tele_listener.setblocking(False)
            self._log_header(logger, channel, started_utc)
            common = ["--config", str(config_path), "--channel", channel, "--telemetry", tele_path]
            self._spawn("fsw", [sys.executable, "-m", "flight_sw", *common], fsw_cpus)
            self._spawn("plant", [sys.executable, "-m", "sim_plant", *common], chain_cpus)
            self._write_run_json(channel, started_utc)
            failure = self._pump(sel, monitor, tele_listener, logger)
            closing.append(True)
        except KeyboardInterrupt:
            failure = "interrupted (Ctrl-C)"
            interrupted = True
        except _Terminated as exc:
            failure = f"terminated by {exc}"
            interrupted = True
        except RunError as exc:
            closing.append(True)
            failure = str(exc)
        finally:
            closing.append(True)  # whatever ended the run: the log is closed whole from here
            self._stop_children(grace=CHILD_GRACE_S)
            if monitor is not None:
                self._drain_monitor(monitor, logger)
            with contextlib.suppress(Exception):
                sel.close()
            if tele_listener is not None:
                tele_listener.close()
            wall = time.perf_counter() - started
            summary = self._summary(logger, failure, wall)
            summary["warnings"] = run_warnings(summary, int(resolved["bus"]["bitrate"]))
            summary["notes"] = list(self.scn.notes)
            logger.finish(summary)
            stream.close()
            with contextlib.suppress(OSError):
                for p in rundir.iterdir():
                    p.unlink()
                rundir.rmdir()
            self._app_reports(summary, mcap_path)
            (opts.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        try:  # still ignoring later signals: the last lines are said whole, and the exit status is the first's
            if self.progress:
                # the last progress update may be up to 0.5 s old: end the line on the run's real figures
                sys.stderr.write(f"\r{_done_line(summary, mcap_path)}\n" if not failure else "\n")
            if failure:
                print(f"fswemu run: FAILED: {failure}", file=sys.stderr)
                print(
                    f"fswemu run: the log so far is in {mcap_path} (closed properly; 'fswemu info' reads it)",
                    file=sys.stderr,
                )
                return 128 + stop_signal[0] if stop_signal else 130 if interrupted else 1
            for w in summary["warnings"]:
                print(f"fswemu run: warning: {w}", file=sys.stderr)
            if summary.get("stopped_by_ground"):
                # not a failure, but not the scenario's end either: say so even without a terminal
                print(f"fswemu run: {summary.get('end')}; the log is complete: {mcap_path}", file=sys.stderr)
            return 0
        finally:
            for sig, handler in previous.items():
                if handler is not None:  # None: a handler Python did not install, left as it is
                    signal.signal(sig, handler)

    def _app_reports(self, summary: dict[str, Any], mcap_path: Path) -> None:
        """Figures computed from the closed log (summary.json only; ``fswemu info`` recomputes them)."""
        r = self.scn.resolved
        if "robot" in r.get("plant", {}).get("models", []):
            from tools.robot_report import run_report

            try:
                summary["robot"] = run_report(mcap_path, r)
            except (ValueError, OSError) as exc:
                summary["robot"] = {"error": str(exc)}

    def _log_header(self, logger: RunLogger, channel: str, started_utc: str) -> None:
        r = self.scn.resolved
        root = Path(__file__).resolve().parent.parent
        logger.metadata(
            "run",
            {
                "scenario": r["scenario"]["name"],
                "scenario_file": r["scenario"]["file"],
                "seed": str(r["run"]["seed"]),
                "mode": r["run"]["mode"],
                "duration_s": str(r["run"]["duration_s"]),
                "tick_ns": str(r["run"]["tick_ns"]),
                "channel": channel,
                "started_utc": started_utc,
                "git_revision": _git_revision(root),
                "versions": _versions(),
                "host": platform.node(),
                "sets": self.opts.sets,
            },
        )
        logger.attach("scenario.toml", self.scn.text.encode(), "application/toml")
        logger.attach("scenario.resolved.json", json.dumps(r, indent=1).encode(), "application/json")
        logger.attach("catalogue.dbc", self.catalogue.text, "text/plain")
        attach_flight_files(logger.attach, self.fsw)  # the schedule, gains and missions: what a replay flies

    def _write_run_json(self, channel: str, started_utc: str) -> None:
        r = self.scn.resolved
        info = {
            "pids": {name: c.proc.pid for name, c in self.children.items()},
            "runner_pid": os.getpid(),
            "channel": channel,
            "scenario": r["scenario"]["file"],
            "scenario_name": r["scenario"]["name"],
            "seed": r["run"]["seed"],
            "mode": r["run"]["mode"],
            "duration_s": r["run"]["duration_s"],
            "started_utc": started_utc,
            "out": str(self.opts.out.resolve()),
        }
        if "hub" not in info["pids"]:
            info["pids"]["hub"] = None
        (self.opts.out / "run.json").write_text(json.dumps(info, indent=2) + "\n")

    # -- the event loop ----------------------------------------------------------------------------
    def _pump(
        self, sel: selectors.BaseSelector, monitor: BusNode, listener: socket.socket, logger: RunLogger
    ) -> str | None:
        sel.register(monitor.sock, selectors.EVENT_READ, ("bus", None))
        sel.register(listener, selectors.EVENT_READ, ("accept", None))
        for c in self.children.values():
            if c.pidfd >= 0:
                sel.register(c.pidfd, selectors.EVENT_READ, ("exit", c))
        readers: dict[int, tuple[socket.socket, RecordReader, list[str]]] = {}
        joined: set[str] = set()
        started = False
        bus_open = True
        last_activity = time.monotonic()
        next_progress = 0.0
        n_ticks = self.scn.resolved["run"]["n_ticks"]
        tick_ns = self.scn.resolved["run"]["tick_ns"]
        wall0 = time.perf_counter()
        failure: str | None = None
        while True:
            for key, _ev in sel.select(timeout=0.25):
                kind, obj = key.data
                if kind == "bus":
                    while True:
                        try:
                            pkt = monitor.sock.recv(65536)
                        except BlockingIOError:
                            break
                        except OSError:
                            pkt = b""
                        if not pkt:
                            sel.unregister(monitor.sock)
                            bus_open = False
                            break
                        last_activity = time.monotonic()
                        self._on_monitor_packet(pkt, logger, joined, started)
                elif kind == "accept":
                    try:
                        conn, _ = listener.accept()
                    except BlockingIOError:
                        continue
                    conn.setblocking(False)
                    readers[conn.fileno()] = (conn, RecordReader(), ["?"])
                    sel.register(conn, selectors.EVENT_READ, ("tele", conn.fileno()))
                elif kind == "tele":
                    conn, reader, src = readers[obj]
                    try:
                        data = conn.recv(1 << 20)
                    except BlockingIOError:
                        continue
                    except OSError:
                        data = b""
                    if data:
                        last_activity = time.monotonic()
                        reader.feed(data)
                        for rec in reader:
                            src[0] = logger.on_record(src[0], rec)
                    else:
                        sel.unregister(conn)
                        conn.close()
                        del readers[obj]
                elif kind == "exit":
                    c = obj
                    sel.unregister(c.pidfd)
                    os.close(c.pidfd)
                    c.pidfd = -1
                    c.returncode = c.proc.wait()
                    c.t_exit = time.monotonic()
                    logger.run_event(
                        2 if c.returncode == 0 else 4,
                        f"{c.name}_exit",
                        f"{c.name} (pid {c.proc.pid}) {c.describe_exit()}",
                    )
                    if c.returncode != 0 and failure is None:
                        t_s = logger.latest_t_ns / 1e9
                        tail = c.stderr_tail()
                        failure = (
                            f"{self._label(c.name)} (pid {c.proc.pid}) {c.describe_exit()} at sim time "
                            f"{t_s:.3f} s" + (f": {tail.splitlines()[-1]}" if tail else "")
                        )
            if not started and {"fsw", "plant"} <= joined:
                epoch = time.monotonic_ns() + 200_000_000  # realtime t = 0: 200 ms from now, both are waiting
                monitor.sock.setblocking(True)
                self._arm_bus_faults(monitor)
                monitor.control("broadcast", message={"op": "start", "epoch_ns": epoch}, id="start")
                self._await_start(monitor, logger, joined)
                monitor.sock.setblocking(False)
                started = True
                if self.pre_start_frames:
                    logger.run_event(
                        3,  # a warning: the log lacks frames that were on its bus
                        "frames_before_start",
                        f"{self.pre_start_frames} frames on the bus before the run started (another client's, "
                        "stamped in the bus's earlier time) are not in this log",
                        t_ns=0,
                    )
            alive = [c for c in self.children.values() if c.returncode is None and c.name != "hub"]
            if not alive:
                # Both ends done: read what is still in flight (telemetry until EOF, bus until the hub leaves).
                if not readers and (not bus_open or self.opts.channel is not None):
                    return failure
                if time.monotonic() - max(c.t_exit for c in self.children.values() if c.name != "hub") > 10:
                    return failure or "telemetry did not drain within 10 s"
            elif failure is not None and any(
                time.monotonic() - c.t_exit > CHILD_GRACE_S for c in self.children.values() if c.returncode is not None
            ):
                return failure
            if time.monotonic() - last_activity > NO_PROGRESS_TIMEOUT_S:
                return failure or f"no progress for {NO_PROGRESS_TIMEOUT_S:g} s (processes hung?)"
            for c in self.children.values():
                if c.pidfd < 0 and c.returncode is None:
                    rc = c.proc.poll()  # no pidfd on this kernel: poll instead
                    if rc is not None:
                        c.returncode = rc
                        c.t_exit = time.monotonic()
            if self.progress and time.perf_counter() >= next_progress:
                next_progress = time.perf_counter() + 0.5
                sim = logger.latest_t_ns / 1e9
                wall = time.perf_counter() - wall0
                total = n_ticks * tick_ns / 1e9
                rtf = sim / wall if wall > 0 else 0.0
                sys.stderr.write(f"\r  sim {sim:8.2f} / {total:.2f} s   {rtf:8.1f}x real time   ")
                sys.stderr.flush()

    def _await_start(self, monitor: BusNode, logger: RunLogger, joined: set[str]) -> None:
        """Read up to the hub's answer to the start: it sends every frame it had for us before it, so what comes
        first is from before the run (another client's, in the bus's earlier time) and is counted, not logged."""
        while True:
            pkt = monitor.recv_packet()
            if not pkt:
                raise RunError("the bus hub closed the connection at the start")
            note = self._on_monitor_packet(pkt, logger, joined, started=False)
            if note is not None and note.get("id") == "start":
                return

    def _on_monitor_packet(
        self, pkt: bytes, logger: RunLogger, joined: set[str], started: bool
    ) -> dict[str, Any] | None:
        """One packet from the hub to the runner's monitor: logged (frames once the run has started; before,
        another client's, counted), and a CONTROL packet returned (a fault's notice is logged too)."""
        if pkt[0] == PKT_FRAMES:
            if started:
                logger.on_bus_frames(pkt)
            else:  # another client's, on the bus before this run: not the run's traffic
                self.pre_start_frames += PACKET_HEADER.unpack_from(pkt)[2]
        elif pkt[0] == PKT_NODE:
            info = unpack_json(pkt)
            logger.on_node_event(info)
            if info.get("event") == "joined":
                joined.add(str(info.get("name")))
        elif pkt[0] == PKT_CONTROL:
            note = unpack_json(pkt)
            if note.get("op") == "fault":
                logger.on_fault_notice(note)
            return note
        return None

    def _arm_bus_faults(self, monitor: BusNode) -> None:
        """The scenario's bus faults go to the hub before the start: it applies them at their sim times."""
        for f in self.fsw.faults:
            if f.owner != "hub":
                continue
            req: dict[str, Any] = {"fault": f.as_dict(), "id": "arm"}
            # A hub the user started (--channel) knows only the built-in catalogue's handshake: name this run's.
            req["handshake_ids"] = [self.catalogue.message(m).frame_id for m in HANDSHAKE_MESSAGES]
            msg = f.params.get("message")
            if msg is not None:
                spec = self.catalogue.message(str(msg))
                req.update(can_id=spec.frame_id, extended=spec.is_extended)
            monitor.control("inject", **req)
            while True:  # the reply says whether the hub took it (frames may arrive first: keep them)
                pkt = monitor.recv_packet()
                if not pkt:
                    raise RunError("the bus hub closed the connection while faults were armed")
                if pkt[0] == PKT_CONTROL:
                    reply = unpack_json(pkt)
                    if reply.get("id") == "arm":
                        if not reply.get("ok"):
                            raise RunError(f"the bus hub refused {f.describe()}: {reply.get('error')}")
                        break

    def _label(self, name: str) -> str:
        return {"fsw": "the flight software", "plant": "the plant", "hub": "the bus hub"}.get(name, name)

    def _stop_children(self, grace: float) -> None:
        deadline = time.monotonic() + grace
        for c in self.children.values():
            if c.returncode is not None:
                continue
            remaining = max(0.0, deadline - time.monotonic())
            try:
                c.returncode = c.proc.wait(timeout=remaining)
            except subprocess.TimeoutExpired:
                c.proc.terminate()
                try:
                    c.returncode = c.proc.wait(timeout=1.0)
                except subprocess.TimeoutExpired:
                    c.proc.kill()
                    c.returncode = c.proc.wait()
            if c.pidfd >= 0:
                os.close(c.pidfd)
                c.pidfd = -1

    def _drain_monitor(self, monitor: BusNode, logger: RunLogger) -> None:
        """Take what the hub still has for us (a foreign hub: ask it to flush first), then leave."""
        sock = monitor.sock
        if self.opts.channel is not None:
            with contextlib.suppress(OSError):
                sock.setblocking(True)
                monitor.control("flush", id="final")
        sock.settimeout(1.0)
        while True:
            try:
                pkt = sock.recv(65536)
            except (TimeoutError, OSError):
                break
            if not pkt:
                break
            if pkt[0] == PKT_FRAMES:
                logger.on_bus_frames(pkt)
            elif pkt[0] == PKT_CONTROL and unpack_json(pkt).get("id") == "final":
                break
        monitor.close()

    def _summary(self, logger: RunLogger, failure: str | None, wall: float) -> dict[str, Any]:
        r = self.scn.resolved
        s = logger.stats.summary()
        counters = dict(logger.stats.counters)
        for t, ts in logger.stats.tasks.items():
            s["tasks"][t]["overruns"] = ts.overruns
        fsw_final = logger.fsw_final
        plant_final = logger.plant_final
        log_ns = int(fsw_final.get("logging_ns", 0)) + int(plant_final.get("logging_ns", 0))
        frames = s["frames"]
        summary: dict[str, Any] = {
            "status": "failed" if failure else "ok",
            "error": failure,
            "scenario": r["scenario"]["name"],
            "scenario_file": r["scenario"]["file"],
            "mode": r["run"]["mode"],
            "seed": r["run"]["seed"],
            "pids": {name: c.proc.pid for name, c in self.children.items()},
            "exit": {name: c.returncode for name, c in self.children.items()},
            "frames": frames,
            "sim_time_s": s["sim_time_s"],
            "wall_s": round(wall, 3),
            "fsw_wall_s": fsw_final.get("wall_s"),
            "realtime_factor": round(s["sim_time_s"] / wall, 2) if wall > 0 else None,
            "counters": counters,
            "executive": {
                "cost_model": logger.fsw_hello.get("cost_model"),
                "cpu_scale": logger.fsw_hello.get("cpu_scale"),
                "lateness_policy": logger.fsw_hello.get("lateness_policy"),
            },
            "tasks": s["tasks"],
            "frame_start_lateness_us": s["frame_start_lateness_us"],
            "input_latency_us": s["input_latency_us"],
            "frame_utilisation_pct": s["frame_utilisation_pct"],
            "target_frame_utilisation_pct": s["target_frame_utilisation_pct"],
            "bus": s["bus"],
            "events": s["events"],
            "logging": {
                "us_per_frame": round(log_ns / frames / 1000, 3) if frames else None,
                "fsw_us_per_frame": round(int(fsw_final.get("logging_ns", 0)) / frames / 1000, 3) if frames else None,
                "plant_us_per_frame": round(int(plant_final.get("logging_ns", 0)) / frames / 1000, 3)
                if frames else None,
                "mcap_messages": logger.w.message_count,
            },
        }
        if "hub" not in summary["pids"]:
            summary["pids"]["hub"] = None
        if logger.results:
            summary["results"] = logger.results
            if "launch_vehicle" in logger.results:
                summary["orbit"] = logger.results["launch_vehicle"]
        task_results = fsw_final.get("task_results")
        if task_results:
            summary["task_results"] = task_results
        summary["end"] = fsw_final.get("end")  # how the flight software's run ended, in its words
        if "mavlink" in fsw_final:
            summary["mavlink"] = {
                **fsw_final["mavlink"],
                "logged_packets": logger.mavlink_packets,
                "tlog": str(logger.tlog_path) if any(logger.mavlink_packets.values()) else None,
                "ground_commands": logger.uplink,
            }
        if fsw_final.get("stopped_by_ground"):
            summary["stopped_by_ground"] = True
        return summary


def _done_line(summary: dict[str, Any], mcap_path: Path) -> str:
    """What a finished run ends its progress line with on a terminal (scripts read summary.json)."""
    sim = float(summary.get("sim_time_s") or 0.0)
    rtf = summary.get("realtime_factor")
    task_overruns = sum(int(t.get("overruns", 0)) for t in summary.get("tasks", {}).values())
    frame_overruns = int(summary.get("counters", {}).get("frame_overruns", 0))
    pace = f"{rtf:.1f}x real time" if isinstance(rtf, (int, float)) else "real time n/a"
    return (
        f"  sim {sim:8.2f} s done, {pace}: {summary.get('frames', 0)} minor frames, "
        f"{task_overruns} task overrun(s), {frame_overruns} frame overrun(s); log {mcap_path}   "
    )


def _read_with_timeout(fd: int, timeout: float) -> bytes:
    sel = selectors.DefaultSelector()
    sel.register(fd, selectors.EVENT_READ)
    try:
        if sel.select(timeout):
            return os.read(fd, 64)
        return b""
    finally:
        sel.close()


def run(opts: RunOptions) -> int:
    return Runner(opts).run()
