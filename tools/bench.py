"""``fswemu bench``: speed figures of the SIL spine, measured side by side in one run.

Every figure comes from real processes started the way ``fswemu run`` starts them. Each
throughput is measured ``repeats`` times and the median is reported with the spread, because
these VMs are noisy (identical runs differ by up to 2x); ratios are taken between medians of the
same invocation.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from bus.node import BusNode

REPO = Path(__file__).resolve().parent.parent
LATERAL = REPO / "scenarios" / "lateral.toml"
ROBOT = REPO / "scenarios" / "robot.toml"
ALL = REPO / "scenarios" / "all.toml"
BENCH_1KHZ = REPO / "schedules" / "bench_1khz.toml"
BENCH_1KHZ_MAVLINK = REPO / "schedules" / "bench_1khz_mavlink.toml"

TARGETS = {
    "lockstep_frames_per_s": (">=", 20_000.0),
    "lockstep_to_floor_ratio": (">=", 0.45),
    "hub_frames_per_s": (">=", 200_000.0),
    "logging_us_per_frame": ("<=", 5.0),
    "realtime_lateness_p99_us": ("<=", 150.0),
    "realtime_fifo_lateness_p99_us": ("<=", 50.0),
    "design_point_ms": ("<=", 20.0),
    "design_sweep_s": ("<=", 0.5),
    "mc_speedup_1_to_2_workers": (">=", 1.7),
    "mc_1000_runs_min": ("<=", 30.0),
    "robot_realtime_factor": (">=", 3.0),
    "budget_10min_log_s": ("<=", 10.0),
    "replay_realtime_factor": (">=", 50.0),
    "mavlink_lateness_p99_delta_us": ("<=", 10.0),
}

class BenchUsageError(ValueError):
    """A request the bench cannot take (an unknown benchmark name): said in one line, no traceback."""


# The benchmarks by the name ``--only`` takes, in the order they run, and what each measures.
BENCHMARKS = {
    "ipc": "IPC floor: empty lockstep ping-pong through the hub, and the same in C (no interpreter)",
    "lockstep": "lateral.toml in lockstep, 3 processes, full logging; logging cost on the critical path",
    "hub": "hub forwarding rate",
    "mcap": "MCAP write rate, ours against the stock writer",
    "codec": "generated codec against cantools",
    "design": "lateral eigenstructure design point and sweep",
    "realtime": "realtime 1 kHz frame-start lateness, with and without SCHED_FIFO",
    "mc": "launch Monte Carlo, 1 against 2 workers",
    "robot": "robot.toml in lockstep, real-time factor",
    "budget": "fswemu budget on a 10-minute log",
    "replay": "fswemu replay, real-time factor",
    "mavlink": "realtime lateness with the MAVLink link off and on",
    "accel": "compiled hot path against pure Python",
}


def _cpus() -> list[int]:
    try:
        return sorted(os.sched_getaffinity(0))
    except AttributeError:
        return [0]


def _spawn(argv: list[str], cpus: set[int] | None) -> subprocess.Popen[str]:
    def pre() -> None:
        if cpus:
            os.sched_setaffinity(0, cpus)

    return subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=pre)


def _hub(path: str, cpus: set[int] | None) -> subprocess.Popen[str]:
    hub = _spawn([sys.executable, "-m", "bus.hub", path, "--exit-when-empty"], cpus)
    deadline = time.monotonic() + 10
    while not Path(path).exists():
        if time.monotonic() > deadline or hub.poll() is not None:
            raise RuntimeError(f"bench: the hub did not start: {hub.stderr.read() if hub.stderr else ''}")
        time.sleep(0.01)
    return hub


def _start_when_joined(path: str, names: set[str]) -> None:
    mon = BusNode(path, "bench", role="monitor")
    mon.settimeout(30)
    joined: set[str] = set()
    from bus.wire import PKT_NODE, unpack_json

    try:
        while not names <= joined:
            pkt = mon.recv_packet()
            if pkt and pkt[0] == PKT_NODE:
                info = unpack_json(pkt)
                if info.get("event") == "joined":
                    joined.add(str(info.get("name")))
        mon.control("broadcast", message={"op": "start", "epoch_ns": time.monotonic_ns() + 100_000_000})
    finally:
        mon.close()


def _finish(procs: list[subprocess.Popen[str]], timeout: float = 120) -> list[str]:
    outs = []
    for p in procs:
        try:
            out, err = p.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            out, err = p.communicate()
        if p.returncode != 0:
            raise RuntimeError(f"bench: {p.args!r} failed (status {p.returncode}): {(err or out).strip()[-400:]}")
        outs.append(out)
    return outs


def ipc_floor(n: int) -> float:
    """Empty-work lockstep ping-pong plant -> hub -> FSW -> hub -> plant, pinned as fswemu run pins it."""
    cpu0 = {_cpus()[0]}
    with tempfile.TemporaryDirectory(prefix="fswemu-bench-") as d:
        path = str(Path(d) / "bus.sock")
        hub = _hub(path, cpu0)
        pong = _spawn([sys.executable, "-m", "tools.bench_nodes", "pong", path, str(n)], cpu0)
        ping = _spawn([sys.executable, "-m", "tools.bench_nodes", "ping", path, str(n)], cpu0)
        _start_when_joined(path, {"plant", "fsw"})
        out = _finish([ping, pong, hub])
    return float(json.loads(out[0])["ticks_per_s"])


NATIVE_FLOOR_C = REPO / "tools" / "native" / "ipc_floor.c"


def ipc_floor_native(n: int, repeats: int) -> tuple[list[float], str]:
    """The same ping-pong with no interpreter: plant -> relay -> fsw -> relay -> plant in C, on the CPU
    ``ipc_floor`` uses, with the same packets (one frame each way) over SOCK_SEQPACKET pairs as the
    hub's. What the kernel and this VM cost a tick: the ceiling of any lockstep chain of three
    processes here. (frames/s of each repeat, "") or ([], why not) without a C compiler."""
    from bus.wire import FRAME_HEADER_SIZE, PACKET_HEADER_SIZE

    cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if cc is None:
        return [], "no C compiler (set CC)"
    if not NATIVE_FLOOR_C.is_file():
        return [], f"{NATIVE_FLOOR_C} is not installed"
    packet = PACKET_HEADER_SIZE + FRAME_HEADER_SIZE + 8
    with tempfile.TemporaryDirectory(prefix="fswemu-bench-") as d:
        exe = Path(d) / "ipc_floor"
        r = subprocess.run(
            [cc, "-O2", "-o", str(exe), str(NATIVE_FLOOR_C)], capture_output=True, text=True, timeout=120
        )
        if r.returncode != 0:
            raise RuntimeError(f"bench: {cc} could not build {NATIVE_FLOOR_C.name}: {r.stderr.strip()[-400:]}")
        argv = [str(exe), str(n), str(packet), str(packet), str(_cpus()[0])]
        return [float(json.loads(_finish([_spawn(argv, None)])[0])["ticks_per_s"]) for _ in range(repeats)], ""


def hub_rate(n: int, batch: int = 64) -> float:
    """Frames per second the hub times, stamps and forwards (64-frame packets, one sender, one receiver)."""
    cpus = _cpus()
    hub_cpu = {cpus[0]}
    peers = {cpus[-1]} if len(cpus) > 1 else None
    with tempfile.TemporaryDirectory(prefix="fswemu-bench-") as d:
        path = str(Path(d) / "bus.sock")
        hub = _hub(path, hub_cpu)
        sink = _spawn([sys.executable, "-m", "tools.bench_nodes", "sink", path, str(n)], peers)
        blast = _spawn(
            [sys.executable, "-m", "tools.bench_nodes", "blast", path, str(n), "--frames", str(batch)], peers
        )
        _start_when_joined(path, {"sink", "blast"})
        out = _finish([sink, blast, hub])
    return float(json.loads(out[0])["frames_per_s"])


def _record(args: list[str], out: Path, timeout: float = 600) -> dict[str, Any]:
    """``fswemu run ARGS --out OUT`` as a user runs it; its summary.json."""
    r = subprocess.run(
        [sys.executable, "-m", "tools.cli", "run", *args, "--out", str(out), "-q"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    if r.returncode != 0:
        raise RuntimeError(f"bench: fswemu run {' '.join(args)} failed: {r.stderr.strip()[-400:]}")
    summary: dict[str, Any] = json.loads((out / "summary.json").read_text())
    return summary


def _run(args: list[str]) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="fswemu-bench-") as d:
        return _record(args, Path(d) / "run")


def lockstep(duration_s: float) -> dict[str, float]:
    s = _run([str(LATERAL), "--duration", str(duration_s)])
    frames = s["frames"]
    return {
        "chain": frames / s["fsw_wall_s"],
        "end_to_end": frames / s["wall_s"],
        "logging_us_per_frame": float(s["logging"]["us_per_frame"]),
    }


def realtime(duration_s: float, fifo: bool) -> float | None:
    args = [
        str(LATERAL),
        "--mode",
        "realtime",
        "--duration",
        str(duration_s),
        "--set",
        f"executive.schedule={json.dumps(str(BENCH_1KHZ))}",
    ]
    if fifo:
        args += ["--set", "executive.sched_fifo=true"]
    s = _run(args)
    if fifo and s["events"].get("sched_fifo_refused"):
        return None
    p99 = s["frame_start_lateness_us"]["p99"]
    return None if p99 is None else float(p99)


def codec(n: int = 50_000) -> dict[str, float]:
    """Encode/decode of AIR_RATES: the generated codec against cantools, same values, same process."""
    import cantools

    from bus.catalogue import DEFAULT_DBC, load_catalogue

    spec = load_catalogue().message("AIR_RATES")
    db = cantools.database.load_file(str(DEFAULT_DBC))
    assert isinstance(db, cantools.database.can.Database)
    ref = db.get_message_by_name("AIR_RATES")
    vals = (0.0123, -0.0456, 7)
    as_dict = dict(zip(spec.signal_names, vals, strict=True))
    data = spec.encode(vals)
    assert ref.encode(as_dict) == data  # the comparison is only meaningful if both give the same bits

    def per_call(fn: Callable[[], object]) -> float:
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        return (time.perf_counter() - t0) / n * 1e6

    return {
        "codec_encode_us": per_call(lambda: spec.encode(vals)),
        "codec_decode_us": per_call(lambda: spec.decode(data)),
        "cantools_encode_us": per_call(lambda: ref.encode(as_dict)),
        "cantools_decode_us": per_call(lambda: ref.decode(data)),
    }


def design(repeats: int = 5) -> dict[str, float]:
    """One gain-weighted design point and the ten-point Table 1 sweep, best of ``repeats``."""
    from flight_sw.apps.lateral.eigenspace import design_point, sweep
    from tools.design_lateral import load_model

    prob = load_model(None)[0]
    point, full = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        design_point(prob, 1.0, 0.05)
        point.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        sweep(prob)
        full.append(time.perf_counter() - t0)
    return {"design_point_ms": 1e3 * min(point), "design_sweep_s": min(full)}


def _spin(n: int) -> int:
    """Fixed interpreter work with a working set that fits in L1: the host's ceiling for parallel work."""
    x = 0
    for _ in range(n):
        x += 1
    return x


SPIN_N = 15_000_000  # 0.6-0.7 s of CPU on this VM


def _fly_all(todo: list[Any]) -> tuple[int, list[dict[str, Any]]]:
    """One worker's share: fly these cases in order; (this worker's pid, the rows)."""
    from tools.mc import fly_case

    return os.getpid(), [fly_case(j) for j in todo]


def mc(runs: int, pairs: int, progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Monte Carlo throughput (launch_mc.toml, PA+PSG) on one worker and on two, side by side.

    As in a long campaign, in steady state and with every worker busy to the end: one worker flies
    the ``runs`` cases; two workers each fly the same ``runs`` cases at the same time, so both have
    the same work and neither idles while the other finishes (a short list dealt case by case ends
    with one worker idle for up to a case: 5-6 % of a 16-case list, which a 1,000-run campaign does
    not have). ``mc_2_worker_s`` is the time of the same ``runs`` cases' worth of work on two workers
    (half the time the two took for twice the cases). Each worker first flies a case untimed
    (process start, imports). The pairs alternate (1, 2, 1, 2, ...) so that a change of the host's
    load falls on both; the speed-up is the median of the pairs' ratios. Every worker's rows must be
    identical.

    Each pair also times the same fixed loop twice on one worker and once on each of two workers:
    what two vCPUs of this VM give perfectly parallel work at that moment, to read the Monte Carlo's
    speed-up against.
    """
    import concurrent.futures as cf

    from tools import hostcpu
    from tools.mc import TIMING_COLUMNS, jobs, load_campaign

    c = load_campaign(REPO / "scenarios" / "launch_mc.toml", runs=runs + 1, modes=["pa+psg"])
    todo = jobs(c)
    warm, timed = todo[:1], todo[1:]

    def strip(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
        return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]

    def each_worker(pool: cf.ProcessPoolExecutor, n: int, work: list[Any]) -> list[list[dict[str, Any]]]:
        done = [f.result() for f in [pool.submit(_fly_all, work) for _ in range(n)]]
        if len({pid for pid, _ in done}) != n:
            raise RuntimeError(f"bench: the {n} jobs did not run on {n} different workers")
        return [rows for _, rows in done]

    one_s: list[float] = []
    two_s: list[float] = []
    ceiling: list[float] = []
    stolen = {1: (0, 0), 2: (0, 0)}  # jiffies (all, stolen) summed over every half of that worker count
    reference: list[dict[str, Any]] | None = None
    with cf.ProcessPoolExecutor(max_workers=1) as one, cf.ProcessPoolExecutor(max_workers=2) as two:
        each_worker(one, 1, warm)
        each_worker(two, 2, warm)
        for _ in range(pairs):
            for n, pool, times in ((1, one, one_s), (2, two, two_s)):
                h0, t0 = hostcpu.snapshot(), time.perf_counter()
                shares = each_worker(pool, n, timed)
                times.append((time.perf_counter() - t0) / n)  # the time of one list's worth of work
                h1 = hostcpu.snapshot()
                if h0 is not None and h1 is not None:
                    stolen[n] = (stolen[n][0] + h1[0] - h0[0], stolen[n][1] + h1[1] - h0[1])
                for rows in map(strip, shares):
                    if reference is None:
                        reference = rows
                    elif rows != reference:
                        raise RuntimeError(f"the {n}-worker campaign differs from the first one")
            spun = []
            for pool in (one, two):
                t0 = time.perf_counter()
                list(pool.map(_spin, [SPIN_N, SPIN_N]))
                spun.append(time.perf_counter() - t0)
            ceiling.append(spun[0] / spun[1])
            if progress is not None:
                progress(
                    f"mc: pair {len(ceiling)}/{pairs}: 1 worker {one_s[-1]:.1f} s, 2 workers {two_s[-1]:.1f} s "
                    f"({one_s[-1] / two_s[-1]:.2f}x), fixed loop {ceiling[-1]:.2f}x"
                )
    ratios = [a / b for a, b in zip(one_s, two_s, strict=True)]
    out: dict[str, Any] = {
        "mc_1_worker_s": statistics.median(one_s),
        "mc_2_worker_s": statistics.median(two_s),
        "mc_speedup_1_to_2_workers": statistics.median(ratios),
        "mc_pairs": pairs,
        "mc_speedup_each": [round(r, 3) for r in ratios],
        "mc_cpu_ceiling_1_to_2_workers": statistics.median(ceiling),
    }
    out["mc_speedup_of_ceiling"] = out["mc_speedup_1_to_2_workers"] / out["mc_cpu_ceiling_1_to_2_workers"]
    out["mc_runs_per_core_hour"] = 3600.0 * runs / out["mc_1_worker_s"]
    out["mc_1000_runs_min"] = 1000.0 * out["mc_2_worker_s"] / runs / 60.0
    # the host's share of this VM's CPU while each count ran: a slow figure with a high steal is the host's
    out["mc_host_steal_pct_1_worker"] = hostcpu.steal_pct((0, 0), stolen[1])
    out["mc_host_steal_pct_2_workers"] = hostcpu.steal_pct((0, 0), stolen[2])
    return out


_ACCEL_MC = """
import json, sys, time
from pathlib import Path
from tools.mc import fly_case, jobs, load_campaign
from bus import _accel
c = load_campaign(Path(sys.argv[1]), runs=int(sys.argv[2]) + 1, modes=["pa+psg"])
todo = jobs(c)
fly_case(todo[0])  # imports and first-use costs, as in a long campaign's worker
t0 = time.perf_counter()
rows = [fly_case(j) for j in todo[1:]]
dt = time.perf_counter() - t0
for r in rows:
    r.pop("wall_s"), r.pop("cpu_s")
print(json.dumps({"s": dt, "compiled": _accel.active(), "rows": rows}, sort_keys=True))
"""


def _with_pure(pure: bool, fn: Callable[[], Any]) -> Any:
    old = os.environ.get("FSWEMU_PURE")
    os.environ["FSWEMU_PURE"] = "1" if pure else "0"
    try:
        return fn()
    finally:
        if old is None:
            del os.environ["FSWEMU_PURE"]
        else:
            os.environ["FSWEMU_PURE"] = old


def accel(cases: int, pairs: int, lockstep_s: float) -> dict[str, Any]:
    """The compiled hot path against pure Python, side by side: the same Monte Carlo cases (one
    process each way, alternating) and the same lockstep lateral.toml run; the rows must agree."""
    from bus import _accel

    fresh, why = _accel.check()
    if not fresh:
        return {"accel_available": False, "why": why}
    mc_s: dict[bool, list[float]] = {True: [], False: []}
    rows: dict[bool, Any] = {}
    for _ in range(pairs):
        for pure in (True, False):
            env = dict(os.environ, FSWEMU_PURE="1" if pure else "0")
            p = subprocess.run(
                [sys.executable, "-c", _ACCEL_MC, str(REPO / "scenarios" / "launch_mc.toml"), str(cases)],
                cwd=REPO, env=env, capture_output=True, text=True, timeout=1800,
            )  # fmt: skip
            if p.returncode != 0:
                raise RuntimeError(f"bench accel: the Monte Carlo child failed: {p.stderr.strip()[-600:]}")
            out = json.loads(p.stdout)
            if out["compiled"] == pure:
                raise RuntimeError(f"FSWEMU_PURE={int(pure)} did not select the {'pure' if pure else 'compiled'} build")
            mc_s[pure].append(out["s"] / cases)
            if rows.setdefault(pure, out["rows"]) != out["rows"]:
                raise RuntimeError("the same Monte Carlo cases gave different rows on a second run")
    if rows[True] != rows[False]:
        raise RuntimeError("the compiled hot path gave other Monte Carlo rows than pure Python")
    ls: dict[bool, list[float]] = {True: [], False: []}
    for _ in range(pairs):
        for pure in (True, False):
            ls[pure].append(_with_pure(pure, lambda: lockstep(lockstep_s))["chain"])
    return {
        "accel_available": True,
        "accel_mc_case_s_pure": statistics.median(mc_s[True]),
        "accel_mc_case_s_compiled": statistics.median(mc_s[False]),
        "accel_mc_speedup": statistics.median(mc_s[True]) / statistics.median(mc_s[False]),
        "accel_lockstep_frames_per_s_pure": statistics.median(ls[True]),
        "accel_lockstep_frames_per_s_compiled": statistics.median(ls[False]),
        "accel_lockstep_speedup": statistics.median(ls[False]) / statistics.median(ls[True]),
    }


def robot(duration_s: float | None) -> dict[str, float]:
    """The 500 Hz robot scenario in lockstep with 3 processes and full logging: simulated over wall seconds.

    ``realtime_factor`` counts the whole run, from starting the processes to the closed log; ``chain`` only
    the flight software's loop (what a longer run tends to)."""
    s = _run([str(ROBOT)] + ([] if duration_s is None else ["--duration", str(duration_s)]))
    sim = float(s["sim_time_s"])
    return {"end_to_end": sim / float(s["wall_s"]), "chain": sim / float(s["fsw_wall_s"])}


def budget_speed(duration_s: float, log: str | None = None) -> dict[str, float]:
    """``fswemu budget`` on an all.toml log of ``duration_s`` (recorded first; ~0.6 s of wall per simulated s):
    the wall time of the whole command, as a user waits for it, scaled to 10 simulated minutes."""
    with tempfile.TemporaryDirectory(prefix="fswemu-bench-") as d:
        mcap = Path(log) if log else Path(d) / "run" / "run.mcap"
        if not log:
            _record([str(ALL), "--duration", str(duration_s)], mcap.parent, timeout=3600)
        t0 = time.perf_counter()
        b = subprocess.run(
            [sys.executable, "-m", "tools.cli", "budget", str(mcap), "--json"],
            cwd=REPO, capture_output=True, text=True, timeout=600,
        )
        wall = time.perf_counter() - t0
        if b.returncode not in (0, 1):
            raise RuntimeError(f"bench: fswemu budget failed: {b.stderr.strip()[-400:]}")
        size = mcap.stat().st_size
    return {"wall_s": wall, "sim_s": duration_s, "mcap_mb": size / 1e6, "per_10min_s": wall * 600.0 / duration_s}


def replay_speed(duration_s: float) -> dict[str, float]:
    """``fswemu replay`` of a lateral.toml log of ``duration_s``: simulated seconds per wall second of the whole
    command (start-up included, as a user waits for it) and of the replay itself (in process)."""
    from tools import replay as rp

    with tempfile.TemporaryDirectory(prefix="fswemu-bench-") as d:
        out = Path(d) / "run"
        _record([str(LATERAL), "--duration", str(duration_s)], out)
        t0 = time.perf_counter()
        b = subprocess.run(
            [sys.executable, "-m", "tools.cli", "replay", str(out / "run.mcap")],
            cwd=REPO, capture_output=True, text=True, timeout=600,
        )
        wall = time.perf_counter() - t0
        if b.returncode != 0:
            raise RuntimeError(f"bench: replay not bit-exact or failed: {b.stdout[-300:]} {b.stderr[-300:]}")
        t1 = time.perf_counter()
        rec = rp.load_recorded(out / "run.mcap")
        sent, _ = rp.replay(rec)
        rp.compare(rec, sent)
        inproc = time.perf_counter() - t1
    return {"end_to_end": duration_s / wall, "in_process": duration_s / inproc}


class _GroundStation:
    """A UDP socket that takes in what the link sends (so that the packets are really received), counting."""

    def __init__(self) -> None:
        import socket
        import threading

        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.port = int(self.sock.getsockname()[1])
        self.packets = 0
        self._stop = False
        self._thread = threading.Thread(target=self._rx, daemon=True)
        self._thread.start()

    def _rx(self) -> None:
        cpus = _cpus()
        if len(cpus) > 1:
            # off the flight software's core (fswemu run gives it one of its own in realtime), as a ground
            # station process would be
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, {cpus[0]})
        while not self._stop:
            try:
                self.sock.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            self.packets += 1

    def close(self) -> None:
        self._stop = True
        self._thread.join(2.0)
        self.sock.close()


def mavlink(duration_s: float, repeats: int, schedule: Path | None = None) -> dict[str, Any]:
    """Realtime lateral.toml with the ground link off and on (streaming at its default rates to a listening
    socket), run in turns: frame-start lateness p50/p99 of each (medians over the runs), the p99 delta, and
    the link's own time after each frame (its post-frame hook, wall)."""
    gs = _GroundStation()
    base = [str(LATERAL), "--mode", "realtime", "--duration", str(duration_s)]
    if schedule is not None:
        base += ["--set", f"executive.schedule={json.dumps(str(schedule))}"]
    off: list[dict[str, Any]] = []
    on: list[dict[str, Any]] = []
    try:
        for i in range(repeats):
            # alternate the order, so that a drift of the machine does not favour one side
            for enabled in ((False, True) if i % 2 == 0 else (True, False)):
                args = [*base, "--set", f"mavlink.enabled={'true' if enabled else 'false'}"]
                if enabled:
                    args += ["--set", f'mavlink.url="udpout:127.0.0.1:{gs.port}"']
                (on if enabled else off).append(_run(args))
    finally:
        gs.close()

    def med(runs: list[dict[str, Any]], key: str) -> float:
        return float(statistics.median(float(r["frame_start_lateness_us"][key]) for r in runs))

    post = [r["mavlink"]["post_frame_us"] for r in on]
    res: dict[str, Any] = {
        "off_p50_us": med(off, "p50"),
        "off_p99_us": med(off, "p99"),
        "on_p50_us": med(on, "p50"),
        "on_p99_us": med(on, "p99"),
        "post_frame_mean_us": float(statistics.median(p["mean"] for p in post)),
        "post_frame_p99_us": float(statistics.median(p["p99"] for p in post)),
        "post_frame_max_us": float(max(p["max"] for p in post)),
        "packets_sent": sum(int(r["mavlink"]["tx_packets"]) for r in on),
        "datagrams_received": gs.packets,
        "datagrams_sent": sum(int(r["mavlink"]["tx_datagrams"]) for r in on),
        "deferred_frames": sum(int(r["mavlink"]["deferred_frames"]) for r in on),
        "runs": repeats,
        "off_p99_each_us": [r["frame_start_lateness_us"]["p99"] for r in off],
        "on_p99_each_us": [r["frame_start_lateness_us"]["p99"] for r in on],
    }
    res["delta_p99_us"] = res["on_p99_us"] - res["off_p99_us"]
    return res


def _progress_line(text: str) -> None:
    """A long benchmark's step, on a terminal (the figures themselves go to stdout)."""
    print(text, file=sys.stderr, flush=True)


def _median(fn: Callable[[], float], repeats: int) -> tuple[float, list[float]]:
    vals = [fn() for _ in range(repeats)]
    return statistics.median(vals), vals


def bench(*, as_json: bool = False, quick: bool = False, only: list[str] | None = None) -> int:
    reps = 1 if quick else 3
    unknown = sorted(set(only or ()) - set(BENCHMARKS))
    if unknown:
        raise BenchUsageError(f"unknown benchmark {', '.join(unknown)}; choose from {', '.join(BENCHMARKS)}")
    want = set(only or BENCHMARKS)
    from bus import _accel

    hot = "mypyc" if _accel.active() else "python"
    machine = {"cpus": len(_cpus()), "python": sys.version.split()[0], "hot_path": hot}
    res: dict[str, Any] = {"machine": machine, "repeats": reps}
    say_build = f"hot path: {machine['hot_path']} ({_accel.status()['why']}; fswemu accel)"
    spread: dict[str, list[float]] = {}

    def say(text: str) -> None:
        if not as_json:
            print(text, flush=True)

    say(say_build)
    if "ipc" in want:
        res["ipc_floor_frames_per_s"], spread["ipc_floor_frames_per_s"] = _median(
            lambda: ipc_floor(5_000 if quick else 20_000), reps
        )
        say(f"IPC floor (empty lockstep ping-pong, 3 processes): {res['ipc_floor_frames_per_s']:,.0f} frames/s")
        native, why = ipc_floor_native(20_000 if quick else 100_000, reps)
        if not native:
            res["ipc_floor_native_frames_per_s"] = None
            say(f"the same in C: not measured, {why}")
        else:
            spread["ipc_floor_native_frames_per_s"] = native
            res["ipc_floor_native_frames_per_s"] = statistics.median(native)
            tick_us = 1e6 / res["ipc_floor_native_frames_per_s"]
            say(
                f"the same in C (kernel and VM only): {res['ipc_floor_native_frames_per_s']:,.0f} frames/s, "
                f"{tick_us:.1f} µs a tick (the Python nodes and hub reach "
                f"{res['ipc_floor_frames_per_s'] / res['ipc_floor_native_frames_per_s']:.0%} of it); at 20,000 "
                f"frames/s a tick has {50.0 - tick_us:.1f} µs left for all the work of the three processes"
            )
    if "lockstep" in want:
        runs = [lockstep(30.0 if quick else 120.0) for _ in range(reps)]
        chain = [r["chain"] for r in runs]
        res["lockstep_frames_per_s"] = statistics.median(chain)
        res["lockstep_end_to_end_frames_per_s"] = statistics.median(r["end_to_end"] for r in runs)
        res["logging_us_per_frame"] = statistics.median(r["logging_us_per_frame"] for r in runs)
        spread["lockstep_frames_per_s"] = chain
        say(
            f"lockstep lateral.toml, 3 processes, full logging: {res['lockstep_frames_per_s']:,.0f} minor frames/s "
            f"({res['lockstep_frames_per_s'] / 100:,.0f}x real time); "
            f"{res['lockstep_end_to_end_frames_per_s']:,.0f}/s until the log is closed"
        )
        say(f"logging on the critical path: {res['logging_us_per_frame']:.2f} µs per minor frame")
    if "hub" in want:
        res["hub_frames_per_s"], spread["hub_frames_per_s"] = _median(
            lambda: hub_rate(200_000 if quick else 1_000_000), reps
        )
        say(f"hub forwarding: {res['hub_frames_per_s']:,.0f} frames/s")
    if "mcap" in want:
        from tools.runlog.bench import bench_writer

        m = bench_writer(n=50_000 if quick else 200_000, repeats=reps)
        res["mcap_messages_per_s"] = m["fast_messages_per_s"]
        res["mcap_stock_messages_per_s"] = m["stock_messages_per_s"]
        res["mcap_fast_to_stock_ratio"] = m["ratio"]
        say(
            f"MCAP write: {m['fast_messages_per_s']:,.0f} messages/s (stock mcap writer "
            f"{m['stock_messages_per_s']:,.0f}/s, {m['ratio']:.1f}x)"
        )
    if "codec" in want:
        cd = codec()
        res.update({k: round(v, 3) for k, v in cd.items()})
        say(
            f"codec generated from the DBC: encode {cd['codec_encode_us']:.2f} µs, "
            f"decode {cd['codec_decode_us']:.2f} µs; "
            f"cantools {cd['cantools_encode_us']:.2f} / {cd['cantools_decode_us']:.2f} µs"
        )
    if "design" in want:
        dz = design(2 if quick else 5)
        res.update({k: round(v, 4) for k, v in dz.items()})
        say(f"lateral design: one point {dz['design_point_ms']:.1f} ms, ten-point sweep {dz['design_sweep_s']:.3f} s")
    if "realtime" in want:
        dur = 3.0 if quick else 10.0
        plain = [realtime(dur, fifo=False) for _ in range(reps)]
        fifo_runs = [realtime(dur, fifo=True) for _ in range(reps)]
        res["realtime_lateness_p99_us"] = statistics.median(v for v in plain if v is not None)
        granted = [v for v in fifo_runs if v is not None]
        res["realtime_fifo_lateness_p99_us"] = statistics.median(granted) if granted else None
        spread["realtime_lateness_p99_us"] = [v for v in plain if v is not None]
        spread["realtime_fifo_lateness_p99_us"] = granted
        fifo = res["realtime_fifo_lateness_p99_us"]
        say(
            f"realtime 1 kHz frame-start lateness p99: {res['realtime_lateness_p99_us']} µs; with SCHED_FIFO: "
            + (f"{fifo} µs" if fifo is not None else "not permitted here")
        )
    if "mc" in want:
        n = 4 if quick else 16
        mcr = mc(n, reps, _progress_line if sys.stderr.isatty() else None)
        spread["mc_speedup_1_to_2_workers"] = mcr.pop("mc_speedup_each")
        res.update({k: round(v, 3) if isinstance(v, float) else v for k, v in mcr.items()})
        say(
            f"Monte Carlo (launch_mc.toml, PA+PSG, {n} cases a worker after a warm-up, {reps} alternated "
            f"pairs, medians): {n} cases on 1 worker {mcr['mc_1_worker_s']:.1f} s, "
            f"on 2 workers {mcr['mc_2_worker_s']:.1f} s ({mcr['mc_speedup_1_to_2_workers']:.2f}x, pairs "
            f"{', '.join(f'{r:.2f}' for r in spread['mc_speedup_1_to_2_workers'])}; identical rows); "
            f"{mcr['mc_runs_per_core_hour']:.0f} runs per core-hour; 1000 runs on 2 workers: "
            f"{mcr['mc_1000_runs_min']:.1f} min; the host took {mcr['mc_host_steal_pct_1_worker']} % / "
            f"{mcr['mc_host_steal_pct_2_workers']} % of this VM's CPU meanwhile"
        )
        say(
            f"  a fixed loop on 1 against 2 workers (this VM's ceiling for parallel work): "
            f"{mcr['mc_cpu_ceiling_1_to_2_workers']:.2f}x; "
            f"the Monte Carlo reaches {mcr['mc_speedup_of_ceiling']:.0%} of it"
        )
    if "robot" in want:
        runs = [robot(5.0 if quick else None) for _ in range(reps)]
        res["robot_realtime_factor"] = statistics.median(r["end_to_end"] for r in runs)
        res["robot_chain_realtime_factor"] = statistics.median(r["chain"] for r in runs)
        spread["robot_realtime_factor"] = [r["end_to_end"] for r in runs]
        say(
            f"robot.toml (500 Hz, lockstep, 3 processes, full logging): {res['robot_realtime_factor']:.2f}x real time "
            f"start to closed log, {res['robot_chain_realtime_factor']:.2f}x in the flight software's loop"
        )
    if "budget" in want:
        bs = budget_speed(60.0 if quick else 600.0, os.environ.get("FSWEMU_BENCH_BUDGET_LOG"))
        res["budget_10min_log_s"] = bs["per_10min_s"]
        res["budget_wall_s"] = round(bs["wall_s"], 2)
        res["budget_log_mb"] = round(bs["mcap_mb"], 1)
        say(
            f"fswemu budget on a {bs['sim_s']:g} s all.toml log ({bs['mcap_mb']:.0f} MB): {bs['wall_s']:.2f} s"
            + ("" if bs["sim_s"] == 600 else f" (scaled to 10 minutes: {bs['per_10min_s']:.1f} s)")
        )
    if "replay" in want:
        runs = [replay_speed(30.0 if quick else 120.0) for _ in range(reps)]
        res["replay_realtime_factor"] = statistics.median(r["end_to_end"] for r in runs)
        res["replay_in_process_realtime_factor"] = statistics.median(r["in_process"] for r in runs)
        spread["replay_realtime_factor"] = [r["end_to_end"] for r in runs]
        say(
            f"fswemu replay of lateral.toml (100 Hz): {res['replay_realtime_factor']:.0f}x real time for the whole "
            f"command, {res['replay_in_process_realtime_factor']:.0f}x in process"
        )
    if "mavlink" in want:
        dur = 3.0 if quick else 10.0
        for label, sched, key in (
            ("100 Hz, lateral.toml as shipped", None, "mavlink"),
            ("1 kHz, schedules/bench_1khz_mavlink.toml", BENCH_1KHZ_MAVLINK, "mavlink_1khz"),
        ):
            if quick and sched is not None:
                continue
            # the p99 of one 10 s run moves by tens of µs on this VM: more pairs than the other figures
            m = mavlink(dur, reps if quick else 5, sched)
            res[key] = {k: round(v, 2) if isinstance(v, float) else v for k, v in m.items()}
            say(
                f"MAVLink ground link, realtime {label}, {m['runs']} x {dur:g} s each way: frame-start lateness "
                f"p50/p99 without {m['off_p50_us']:.1f}/{m['off_p99_us']:.1f} µs, with "
                f"{m['on_p50_us']:.1f}/{m['on_p99_us']:.1f} µs (p99 {m['delta_p99_us']:+.1f} µs); the link after "
                f"each frame: mean {m['post_frame_mean_us']:.1f} µs, p99 {m['post_frame_p99_us']:.1f} µs, "
                f"max {m['post_frame_max_us']:.0f} µs; {m['packets_sent']} packets, "
                f"{m['datagrams_received']} datagrams received"
            )
        res["mavlink_lateness_p99_delta_us"] = max(
            res[k]["delta_p99_us"] for k in ("mavlink", "mavlink_1khz") if k in res
        )
    if "accel" in want:
        a = accel(2 if quick else 4, 1 if quick else 3, 20.0 if quick else 60.0)
        res.update({k: round(v, 3) if isinstance(v, float) else v for k, v in a.items()})
        if a["accel_available"]:
            say(
                f"compiled hot path against pure Python (identical rows): Monte Carlo case "
                f"{a['accel_mc_case_s_pure']:.2f} -> {a['accel_mc_case_s_compiled']:.2f} s "
                f"({a['accel_mc_speedup']:.2f}x); "
                f"lockstep lateral.toml {a['accel_lockstep_frames_per_s_pure']:,.0f} -> "
                f"{a['accel_lockstep_frames_per_s_compiled']:,.0f} frames/s ({a['accel_lockstep_speedup']:.2f}x)"
            )
        else:
            say(f"compiled hot path: not measured ({a['why']}; fswemu accel build)")
    if "ipc_floor_frames_per_s" in res and "lockstep_frames_per_s" in res:
        res["lockstep_to_floor_ratio"] = res["lockstep_frames_per_s"] / res["ipc_floor_frames_per_s"]
        say(f"lockstep / IPC floor: {res['lockstep_to_floor_ratio']:.2f}")
    res["spread"] = {k: [round(v, 3 if abs(v) < 10 else 1) for v in vs] for k, vs in spread.items()}
    verdicts = {}
    for key, (op, target) in TARGETS.items():
        v = res.get(key)
        if v is None:
            continue
        verdicts[key] = {
            "value": round(v, 3),
            "target": f"{op} {target:g}",
            "met": v >= target if op == ">=" else v <= target,
        }
    res["targets"] = verdicts
    if as_json:
        print(json.dumps(res, indent=2))
    else:
        for key, v in verdicts.items():
            say(f"  {'ok ' if v['met'] else 'MISS'} {key} = {v['value']:,} (target {v['target']})")
    with contextlib.suppress(Exception):
        sys.stdout.flush()
    return 0
