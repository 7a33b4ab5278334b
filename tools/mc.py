"""``fswemu mc``: Monte Carlo campaigns of a scenario, one flight per case and guidance mode.

A campaign draws the dispersions of ``[mc.dispersions]`` (3-sigma values, added to the scenario's
own value of each key) for case k from the case's seed alone, ``seed_k = 1_000_000 * mc.seed + k``,
so every guidance mode flies the same vehicles and ``--rerun DIR --case K`` rebuilds case K from
nothing but its row. Each case runs the flight software and the plant through the in-process
transport (tools/inproc.py: the same executive, tasks, catalogue and bus timing as the three-process
SIL, frame for frame), on local worker processes (concurrent.futures) or on a dask.distributed
cluster (``--executor dask://HOST:PORT``).

Outputs in DIR: cases.csv (a row per case and mode; floats written with repr, so exact),
summary.json (per mode: mean, sigma, 3-sigma, min, max of every orbit element), dispersion.png
(apogee against perigee altitude, the modes side by side), campaign.json (what --rerun needs), and
with --error-budget error_budget.csv and error_budget.png.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import csv
import io
import json
import math
import os
import shutil
import signal
import sys
import textwrap
import threading
import time
import tomllib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from bus.schema import ConfigError
from tools import hostcpu

MODES = ("none", "pa", "pa+psg")
ELEMENTS = ("a_km", "e", "i_deg", "apogee_km", "perigee_km", "coast_apogee_km", "target_alt_km")
TIMING_COLUMNS = ("wall_s", "cpu_s")  # measured on this host: not part of a case's result
ORBIT_COLUMNS = (
    "reached_orbit",
    "apogee_km",
    "perigee_km",
    "a_km",
    "e",
    "i_deg",
    "coast_apogee_km",
    "t_stage4_ignition_s",
)
# A case reached orbit when its 4th stage burnt out on a closed orbit whose perigee is above this altitude
ORBIT_MIN_PERIGEE_KM = 100.0
GUIDANCE_COLUMNS = (
    "target_alt_km",
    "alternate_altitude",
    "pa_converged",
    "psg_solves",
    "psg_converged",
    "psg_fallbacks",
    "deadline_misses",
    "max_iterations",
    "omega_final_deg_s",
)
SEED_STRIDE = 1_000_000


class McError(RuntimeError):
    """Bad input: one line, exit 2."""

    code = 2


class McStopped(McError):
    """The campaign could not go on (a dask cluster left without workers): one line, the rows kept, exit 1."""

    code = 1


class Stopped(KeyboardInterrupt):
    """SIGTERM or SIGHUP: stop like Ctrl-C (the workers ended, the rows kept), exit 128 + the signal."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


@contextlib.contextmanager
def _stop_on_signals() -> Iterator[None]:
    """While a campaign flies, SIGTERM and SIGHUP raise :class:`Stopped` in the main thread."""

    fired: list[int] = []
    campaign_pid = os.getpid()

    def stop(signum: int, _frame: Any) -> None:
        if os.getpid() != campaign_pid:
            # a local worker forked a moment ago, before its initializer: the parent ending it must not make it
            # print a traceback of this handler; it dies as the signal would have it
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)
            return
        if not fired:  # once: a second signal must not interrupt the workers' shutdown
            fired.append(signum)
            raise Stopped(signum)

    def interrupt(signum: int, frame: Any) -> None:
        if os.getpid() != campaign_pid:
            return  # the same fresh worker, and Ctrl-C to the whole group: the parent ends it
        signal.default_int_handler(signum, frame)

    old: dict[signal.Signals, Any] = {}
    if threading.current_thread() is threading.main_thread():
        for s in (signal.SIGTERM, signal.SIGHUP):
            old[s] = signal.signal(s, stop)
        old[signal.SIGINT] = signal.signal(signal.SIGINT, interrupt)
    try:
        yield
    finally:
        for s, h in old.items():
            if h is not None:  # None: a handler Python did not install, left as it is
                signal.signal(s, h)


# -- the campaign definition ------------------------------------------------------------------------


@dataclass(frozen=True)
class Dispersion:
    """One dispersed scalar: scenario key (with an element index for a list), nominal and 3-sigma."""

    key: str  # "section.name"
    index: int | None  # element of a list-valued key
    nominal: float
    three_sigma: float

    @property
    def column(self) -> str:
        name = self.key.split(".", 1)[1]
        return name if self.index is None else f"{name}_{self.index}"


@dataclass(frozen=True)
class Campaign:
    scenario: Path
    sets: tuple[str, ...]
    seed: int
    runs: int
    modes: tuple[str, ...]
    dispersions: tuple[Dispersion, ...]

    def case_seed(self, k: int) -> int:
        return SEED_STRIDE * self.seed + k

    def manifest(self) -> dict[str, Any]:
        return {
            "scenario": str(self.scenario.resolve()),
            "sets": list(self.sets),
            "seed": self.seed,
            "runs": self.runs,
            "modes": list(self.modes),
            "dispersions": [
                {"key": d.key, "index": d.index, "nominal": d.nominal, "three_sigma": d.three_sigma}
                for d in self.dispersions
            ],
        }


def _number(v: Any, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ConfigError(f"{where} = {v!r}: not a finite number")
    return float(v)


def load_campaign(
    scenario: Path,
    sets: Iterable[str] = (),
    *,
    runs: int | None = None,
    seed: int | None = None,
    modes: Iterable[str] | None = None,
) -> Campaign:
    """Read ``[mc]`` of a scenario (after ``--set``), with the command line's overrides."""
    from tools.scenario import apply_set, load_scenario, scenario_catalogue

    sets = tuple(sets)
    scn = load_scenario(scenario, sets)  # validates the whole scenario as fswemu run would
    models = list(scn.resolved["plant"]["models"])
    if "launch_vehicle" not in models:  # said before any worker starts, not by the first case
        raise ConfigError(
            f"{scenario}: [plant] models = {models}: fswemu mc flies launch_vehicle cases, and this scenario has none"
        )
    from sim_plant.process import Plant

    # fswemu run builds the plant before it starts anything (its models check their data file, their periods
    # against the tick, ...): so does a campaign, or the first case of every worker raises it instead
    try:
        Plant(scn.resolved, scenario_catalogue(scn.resolved))
    except ConfigError as exc:
        msg = str(exc)
        raise ConfigError(msg if msg.startswith(("/", str(scenario))) else f"{scenario}: {msg}") from None
    raw = tomllib.loads(scn.text)
    for s in sets:
        apply_set(raw, s)
    mc = raw.get("mc", {})
    where = f"{scenario}: [mc]"
    # a value from the command line is named as the user typed it, not as the [mc] key it overrides
    n = runs if runs is not None else int(mc.get("runs", 200))
    n_name = f"--runs {n}" if runs is not None else f"{where} runs = {n}"
    if n < 1:
        raise ConfigError(f"{n_name}: at least one run")
    if n > SEED_STRIDE:
        # case k's seed is SEED_STRIDE * seed + k: case SEED_STRIDE would fly the vehicle of the next seed's case 0
        raise ConfigError(f"{n_name}: at most {SEED_STRIDE:_} runs (more would fly another seed's cases again)")
    base = seed if seed is not None else int(mc.get("seed", 1))
    if not 0 <= base < 2**31:
        seed_name = f"--seed {base}" if seed is not None else f"{where} seed = {base}"
        raise ConfigError(f"{seed_name}: must be in [0, 2^31)")
    chosen = tuple(modes) if modes is not None else tuple(mc.get("guidance", MODES))
    g_name = "--guidance" if modes is not None else f"{where} guidance"
    for m in chosen:
        if m not in MODES:
            raise ConfigError(f"{g_name} {m!r}: not one of {', '.join(MODES)}")
    if len(set(chosen)) != len(chosen) or not chosen:
        raise ConfigError(f"{g_name} {list(chosen)}: give each mode once")
    disp: list[Dispersion] = []
    table = mc.get("dispersions", {})
    if not isinstance(table, dict):
        raise ConfigError(f"{where} dispersions must be a table of 'section.key' = 3-sigma")
    for key in sorted(_flatten(table)):
        three = _flatten(table)[key]
        section, _, name = key.partition(".")
        if not name or section not in scn.resolved or not isinstance(scn.resolved[section], dict):
            raise ConfigError(f"{where} dispersions.{key}: the scenario has no [{section}] section to disperse")
        nominal = scn.resolved[section].get(name, _default(section, name, f"{where} dispersions.{key}"))
        if isinstance(three, list):
            if not isinstance(nominal, list) or len(nominal) != len(three):
                raise ConfigError(f"{where} dispersions.{key}: {len(three)} values for a key that is not such a list")
            for i, (nv, tv) in enumerate(zip(nominal, three, strict=True)):
                disp.append(
                    Dispersion(
                        key,
                        i,
                        _number(nv, f"{where} dispersions.{key}: the scenario's [{section}] {name}[{i}]"),
                        _number(tv, f"{where} dispersions.{key}[{i}]"),
                    )
                )
        else:
            nv = _number(nominal, f"{where} dispersions.{key}: the scenario's [{section}] {name}")
            disp.append(Dispersion(key, None, nv, _number(three, f"{where} dispersions.{key}")))
    for d in disp:
        if d.three_sigma < 0:
            raise ConfigError(f"{where} dispersions.{d.key}: 3-sigma {d.three_sigma} is negative")
    return Campaign(scenario, sets, base, n, chosen, tuple(disp))


def _flatten(table: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"launch_vehicle": {"cd_factor": 0.1}}`` and ``{"launch_vehicle.cd_factor": 0.1}`` alike."""
    out: dict[str, Any] = {}
    for k, v in table.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _default(section: str, name: str, where: str) -> Any:
    from tools.scenario import known_sections

    fields = known_sections().get(section, {})
    if name not in fields:
        raise ConfigError(f"{where}: [{section}] has no key {name!r}")
    return fields[name].default


def draw(c: Campaign, k: int) -> dict[str, float]:
    """The dispersed inputs of case k: Gaussian, sigma = 3-sigma / 3, from the case seed alone."""
    rng = np.random.default_rng(np.random.SeedSequence([c.case_seed(k), 0x4D43]))
    z = rng.standard_normal(len(c.dispersions))
    return {d.column: d.nominal + float(zi) * d.three_sigma / 3.0 for d, zi in zip(c.dispersions, z, strict=True)}


def case_sets(c: Campaign, values: dict[str, float], mode: str) -> tuple[str, ...]:
    """The ``--set`` assignments that fly one case: ``fswemu run SCENARIO --set ...`` gives the same flight."""
    by_key: dict[str, Any] = {}
    for d in c.dispersions:
        v = values[d.column]
        if d.index is None:
            by_key[d.key] = v
        else:
            lst = by_key.setdefault(d.key, [x.nominal for x in c.dispersions if x.key == d.key])
            lst[d.index] = v
    out = list(c.sets)
    out += [f"{k}={_literal(v)}" for k, v in by_key.items()]
    out.append(f"guidance.mode={mode!r}")
    return tuple(out)


def _literal(v: Any) -> str:
    if isinstance(v, list):
        return "[" + ", ".join(repr(float(x)) for x in v) + "]"
    return repr(float(v))


# -- one case ----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Job:
    scenario: str
    sets: tuple[str, ...]
    seed: int
    case: int
    mode: str
    inputs: tuple[tuple[str, float], ...]
    tag: str = ""  # which error-budget item (source and sign)


def fly_case(job: Job) -> dict[str, Any]:
    """Fly one case (in whatever process runs it) and return its cases.csv row."""
    from bus.catalogue import load_catalogue
    from tools.inproc import run_inprocess
    from tools.scenario import load_scenario

    t0 = time.perf_counter()
    c0 = time.thread_time()  # this case alone, also under a threaded (dask) worker
    scn = load_scenario(job.scenario, job.sets, seed=job.seed)
    r = scn.resolved
    cat = load_catalogue(
        r["bus"]["dbc"], period_overrides_ms=r["bus"]["periods_ms"], offsets_ms=r["bus"].get("offsets_ms")
    )
    res = run_inprocess(r, cat)
    orbit = dict(res.results.get("launch_vehicle", {}))
    if not orbit:
        raise McError(f"{job.scenario}: the plant has no launch_vehicle model; fswemu mc needs one")
    g = dict(res.task_summaries.get("guidance", {}))
    row: dict[str, Any] = {"case": job.case, "seed": job.seed, "guidance": job.mode, "tag": job.tag}
    row.update(dict(job.inputs))
    for k in ORBIT_COLUMNS:
        row[k] = orbit.get(k)
    row["reached_orbit"] = reached_orbit(orbit)
    for k in GUIDANCE_COLUMNS:
        row[k] = g.get(k)
    row["stage4_ignition"] = orbit.get("stage4_ignition")
    row["mission_target_alt_km"] = g.get("mission_target_alt_km")  # the mission's (not a column: summary.json)
    row["overruns"] = res.counters.get("task_overruns", 0)
    row["frame_overruns"] = res.counters.get("frame_overruns", 0)
    row["bus_frames"] = res.bus_frames
    row["wall_s"] = round(time.perf_counter() - t0, 3)
    row["cpu_s"] = round(time.thread_time() - c0, 3)  # what the host gave: wall - cpu is waiting or steal
    return row


def reached_orbit(orbit: dict[str, Any]) -> bool:
    """The 4th stage burnt out (the flight did not end before) on a closed orbit with its perigee above
    ``ORBIT_MIN_PERIGEE_KM``."""
    perigee = orbit.get("perigee_km")
    return (
        orbit.get("elements_at") == "stage4_burnout"
        and orbit.get("apogee_km") is not None
        and perigee is not None
        and perigee > ORBIT_MIN_PERIGEE_KM
    )


def iter_jobs(c: Campaign) -> Iterator[Job]:
    """The campaign's runs, case by case, drawn as they are needed: a campaign of a million cases must not
    hold them all in memory before the first one flies."""
    scenario = str(c.scenario.resolve())
    for k in range(c.runs):
        values = draw(c, k)
        inputs = tuple(values.items())
        for mode in c.modes:
            yield Job(scenario, case_sets(c, values, mode), c.case_seed(k), k, mode, inputs)


def jobs(c: Campaign) -> list[Job]:
    return list(iter_jobs(c))


# -- executors ---------------------------------------------------------------------------------------


def _probe_dask_scheduler(address: str, hostport: str, timeout_s: float = 5.0) -> None:
    """Refuse an address that is no dask scheduler before dask's client meets it.

    A scheduler greets every connection with its handshake (a little-endian length, then frames); the
    client, given anything else (the dashboard's HTTP port, say), reads a length out of foreign bytes and
    waits for ever, whatever its timeout. So: connect, and expect that greeting within ``timeout_s``."""
    import socket
    import struct

    host, _, port = hostport.rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s) as s:
            s.settimeout(timeout_s)
            head = b""
            while len(head) < 8:
                chunk = s.recv(8 - len(head))
                if not chunk:
                    break
                head += chunk
    except ValueError:
        raise McError(f"--executor {address}: give dask://HOST:PORT") from None
    except TimeoutError:
        head = b""
    except OSError as exc:
        raise McError(f"--executor {address}: no dask scheduler there ({exc.strerror or exc})") from None
    if len(head) < 8 or not 0 < struct.unpack("<Q", head)[0] < 1 << 20:
        raise McError(
            f"--executor {address}: something answers there, but not a dask scheduler (no dask handshake in "
            f"{timeout_s:g} s; a scheduler listens on 8786 by default, its dashboard on 8787)"
        )


def _dask_target(address: str) -> tuple[str, str]:
    """``dask://HOST:PORT`` (or ``tcp://HOST:PORT``) -> (``tcp://HOST:PORT``, ``HOST:PORT``); else refused."""
    scheme, sep, hostport = address.partition("://")
    host, _, port = hostport.rpartition(":")
    if not sep or scheme not in ("dask", "tcp") or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise McError(f"--executor {address}: give dask://HOST:PORT (a dask.distributed scheduler)")
    return f"tcp://{hostport}", hostport


def _ignore_interrupts() -> None:
    """A local worker's initializer: Ctrl-C and a hang-up reach the whole process group, and only the parent
    decides (it cancels what has not started and terminates the workers, which then fly nothing more)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # the parent's terminate()


DASK_NO_WORKERS_S = 30.0  # a dask cluster without a worker for this long stops the campaign (rows kept)
DASK_POLL_S = 1.0


class Workers:
    """Where the cases fly: this process, local worker processes, or a dask cluster (connected at once, so a
    bad address is refused before the campaign touches its DIR)."""

    def __init__(self, workers: int = 1, address: str | None = None) -> None:
        self.address = address
        self.client: Any = None
        self.pool: cf.ProcessPoolExecutor | None = None
        self.ex: cf.Executor | None = None
        self._futures: set[cf.Future[dict[str, Any]]] = set()
        self.workers = workers
        if address:
            target, hostport = _dask_target(address)
            try:
                from distributed import Client
            except ImportError:
                raise McError(
                    "--executor dask://... needs dask.distributed (pip install 'dask[distributed]')"
                ) from None
            _probe_dask_scheduler(address, hostport)
            try:
                self.client = Client(target, timeout=10)
            except (OSError, TimeoutError) as exc:
                raise McError(f"--executor {address}: no dask scheduler there ({exc})") from None
            self.ex = self.client.get_executor()
        elif workers > 1:
            self.pool = cf.ProcessPoolExecutor(max_workers=workers, initializer=_ignore_interrupts)
            self.ex = self.pool

    def threads(self) -> int:
        """How many cases fly at once: the local workers, or the dask cluster's threads (now)."""
        if self.client is not None:
            return int(sum(self.client.nthreads().values()))
        return max(1, self.workers)

    def describe(self) -> str:
        if self.client is not None:
            n = self.client.nthreads()
            return f"the dask cluster at {self.address} ({sum(n.values())} thread(s) on {len(n)} worker(s))"
        return f"{self.workers} local workers" if self.pool is not None else "this process"

    def rows(self, todo: Iterable[Job]) -> Iterator[dict[str, Any]]:
        if self.ex is None:
            for j in todo:
                yield fly_case(j)
            return
        ex = self.ex
        # Enough submitted to keep every worker busy, not the whole campaign: a million queued futures (and
        # their jobs) would fill the memory before the first row came back
        window = 2 * self.threads() + 2 if self.client is None else max(64, 4 * self.threads())
        left = iter(todo)
        pending: set[cf.Future[dict[str, Any]]] = set()
        self._futures = pending  # what close(abort=True) cancels

        def submit() -> None:
            while len(pending) < window:
                j = next(left, None)
                if j is None:
                    return
                pending.add(ex.submit(fly_case, j))

        submit()
        no_workers_since: float | None = None
        while pending:
            done, _ = cf.wait(pending, timeout=DASK_POLL_S, return_when=cf.FIRST_COMPLETED)
            pending -= done
            for fut in done:
                yield fut.result()
            submit()
            if done or self.client is None:
                no_workers_since = None
                continue
            # nothing finished for a second: a dask cluster whose workers are all gone would wait for ever
            try:
                n = len(self.client.nthreads())
            except (OSError, TimeoutError) as exc:
                raise McStopped(f"--executor {self.address}: lost the dask scheduler ({exc})") from None
            now = time.monotonic()
            if n:
                no_workers_since = None
            elif no_workers_since is None:
                no_workers_since = now
            elif now - no_workers_since >= DASK_NO_WORKERS_S:
                raise McStopped(
                    f"--executor {self.address}: the dask cluster has had no workers for {DASK_NO_WORKERS_S:g} s"
                )

    def close(self, *, abort: bool = False) -> None:
        """Release the workers; ``abort``: now, cancelling what is queued and ending what flies."""
        if self.client is not None:
            if abort:
                for f in self._futures:
                    f.cancel()
            self.client.close()
            self.client = None
        elif self.pool is not None:
            pool, self.pool = self.pool, None
            if not abort:
                pool.shutdown()
                return
            procs = list((pool._processes or {}).values())  # the workers, to end them now
            for f in self._futures:
                f.cancel()
            for p in procs:
                p.terminate()
            # stopped while the pool's first submit was starting its manager thread ("cannot join thread before
            # it is started"): nothing to join, and the workers are ended above
            with contextlib.suppress(RuntimeError):
                pool.shutdown(wait=True, cancel_futures=True)
            for p in procs:
                p.join(5)


def run_jobs(
    todo: Iterable[Job],
    *,
    workers: int = 1,
    executor: str | None = None,
    progress: bool = True,
    pool: Workers | None = None,
    total: int | None = None,
) -> Iterator[dict[str, Any]]:
    """Fly ``todo`` and yield the rows as they finish (any order); a progress bar on stderr (``total``: how many
    an iterator ``todo`` holds). ``pool`` (else one made of ``workers`` and ``executor``) is closed at the end, and
    at once (its workers ended) on an error or an interrupt."""
    bar = Progress(total if total is not None else len(todo), enabled=progress)  # type: ignore[arg-type]
    w = pool if pool is not None else Workers(workers, executor)
    ok = False
    try:
        for row in w.rows(todo):
            bar.tick(row)
            yield row
        ok = True
    finally:
        bar.done()
        w.close(abort=not ok)


class Progress:
    """``[######....] 120/600 runs  2.4 s/run  ETA 4m10s`` on a terminal; a line per 10 % otherwise."""

    def __init__(self, total: int, *, enabled: bool) -> None:
        self.total = total
        self.n = 0
        self.t0 = time.monotonic()
        self.enabled = enabled
        self.tty = enabled and sys.stderr.isatty()
        self.next_pct = 10

    def tick(self, row: dict[str, Any]) -> None:
        self.n += 1
        if not self.enabled:
            return
        el = time.monotonic() - self.t0
        rate = el / self.n
        eta = rate * (self.total - self.n)
        pct = 100 * self.n // self.total
        last = row.get("tag") or f"case {row['case']}"  # an error budget's item is its tag (+cd_factor)
        text = (
            f"{self.n}/{self.total} runs  {rate:.2f} s/run (wall)  ETA {int(eta // 60)}m{int(eta % 60):02d}s  "
            f"last: {last} {row['guidance']}"
        )
        if self.tty:
            w = 28
            fill = w * self.n // self.total
            line = f"[{'#' * fill}{'.' * (w - fill)}] {text}"
            # a line wider than the terminal wraps, and \r then redraws only its last part
            line = line[: max(1, shutil.get_terminal_size().columns - 1)]
            print(f"\r{line}\033[K", end="", file=sys.stderr, flush=True)
        elif pct >= self.next_pct or self.n == self.total:
            print(f"fswemu mc: {text}", file=sys.stderr, flush=True)
            self.next_pct = pct + 10

    def done(self) -> None:
        if self.tty:
            print(file=sys.stderr, flush=True)


# -- statistics and files ----------------------------------------------------------------------------


def stats(values: list[float]) -> dict[str, float | int | None]:
    x = np.array([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    if x.size == 0:
        return {"n": 0, "mean": None, "sigma": None, "three_sigma": None, "min": None, "max": None}
    sigma = float(x.std(ddof=1)) if x.size > 1 else None  # one sample has no sigma
    return {
        "n": int(x.size),
        "mean": float(x.mean()),
        "sigma": sigma,
        "three_sigma": 3.0 * sigma if sigma is not None else None,
        "min": float(x.min()),
        "max": float(x.max()),
    }


def summarise(
    c: Campaign,
    rows: list[dict[str, Any]],
    wall_s: float,
    workers: int,
    steal_pct: float | None = None,
    executor: str | None = None,
) -> dict[str, Any]:
    out: dict[str, Any] = {
        "campaign": c.manifest(),
        "statistics_over": "the cases that reached orbit "
        f"(4th-stage burnout, perigee above {ORBIT_MIN_PERIGEE_KM:g} km)",
        "modes": {},
    }
    for mode in c.modes:
        every = [r for r in rows if r["guidance"] == mode]
        rs = [r for r in every if r.get("reached_orbit")]
        m: dict[str, Any] = {"runs": len(every), "reached_orbit": len(rs), "not_in_orbit": len(every) - len(rs)}
        for k in ELEMENTS:
            m[k] = stats([r[k] for r in rs])
        m["coast_apogee_error_km"] = stats(
            [
                r["coast_apogee_km"] - r["target_alt_km"]
                for r in rs
                if r["coast_apogee_km"] is not None and r["target_alt_km"] is not None
            ]
        )
        m["unbound"] = sum(1 for r in every if r["apogee_km"] is None)
        m["alternate_altitude"] = sum(1 for r in every if r.get("alternate_altitude"))
        m["pa_not_converged"] = sum(1 for r in every if r.get("pa_converged") is False)
        m["psg_fallbacks"] = sum(int(r.get("psg_fallbacks") or 0) for r in every)
        m["deadline_misses"] = sum(int(r.get("deadline_misses") or 0) for r in every)
        out["modes"][mode] = m
    ratios: dict[str, float | None] = {}
    mm = out["modes"]

    def ratio(a: str, b: str, key: str) -> float | None:
        if a not in mm or b not in mm:
            return None
        sa, sb = mm[a][key]["sigma"], mm[b][key]["sigma"]
        return sa / sb if sa is not None and sb else None

    for key in ("coast_apogee_error_km", "e", "apogee_km", "perigee_km", "a_km"):
        ratios[f"sigma_{key}_none_over_pa+psg"] = ratio("none", "pa+psg", key)
        ratios[f"sigma_{key}_none_over_pa"] = ratio("none", "pa", key)
        ratios[f"sigma_{key}_pa_over_pa+psg"] = ratio("pa", "pa+psg", key)
    out["sigma_ratios"] = ratios
    run_wall = sum(r["wall_s"] for r in rows)
    cpu = sum(r.get("cpu_s") or 0.0 for r in rows)
    out["timing"] = {
        "runs": len(rows),
        "wall_s": round(wall_s, 2),
        "workers": workers,  # cases flown at once: local workers, or the dask cluster's threads at the start
        "executor": executor or "local",
        "mean_run_s": round(run_wall / len(rows), 3) if rows else None,
        "mean_run_cpu_s": round(cpu / len(rows), 3) if rows else None,
        "runs_per_core_hour": round(3600.0 * len(rows) / cpu, 1) if cpu else None,  # per hour of CPU received
        "host_steal_pct": steal_pct,  # the share of this VM's CPU the host took meanwhile (tools/hostcpu.py)
    }
    return out


def columns(c: Campaign) -> list[str]:
    cols = ["case", "seed", "guidance", *[d.column for d in c.dispersions], *ORBIT_COLUMNS, *GUIDANCE_COLUMNS]
    return [*cols, "stage4_ignition", "overruns", "frame_overruns", "bus_frames", *TIMING_COLUMNS]


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def write_cases(path: Path, c: Campaign, rows: list[dict[str, Any]]) -> None:
    cols = columns(c)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in rows:
            w.writerow([_cell(r.get(k)) for k in cols])


PARTIAL_CSV = "cases.partial.csv"  # the rows of a campaign still flying (or stopped), in finishing order


def _fly_keeping_rows(
    partial: Path,
    c: Campaign,
    todo: Iterable[Job],
    workers: int,
    executor: str | None,
    *,
    progress: bool,
    cols: list[str] | None = None,
    pool: Workers | None = None,
    total: int | None = None,
) -> list[dict[str, Any]]:
    """Fly the campaign, each row on disk as it comes in: a campaign stopped at 90 % (Ctrl-C, a case that
    raised, a lost dask worker) keeps the 90 % in ``partial``, and says so."""
    cols = cols or columns(c)
    rows: list[dict[str, Any]] = []
    n = total if total is not None else len(todo)  # type: ignore[arg-type]
    try:
        with partial.open("w", newline="") as fh:
            csv.writer(fh).writerow(cols)
            for r in run_jobs(todo, workers=workers, executor=executor, progress=progress, pool=pool, total=n):
                rows.append(r)
                line = io.StringIO()
                csv.writer(line).writerow([_cell(r.get(k)) for k in cols])
                fh.write(line.getvalue())  # one write: a signal between two rows cannot tear one
                fh.flush()
    except McStopped as exc:  # one line, said by main_mc
        raise McStopped(f"stopped after {len(rows)} of {n} runs ({exc}); their rows are in {partial}") from None
    except BaseException:
        print(f"fswemu mc: stopped after {len(rows)} of {n} runs; their rows are in {partial}", file=sys.stderr)
        raise
    return rows


def read_cases(path: Path) -> list[dict[str, str]]:
    try:
        with path.open(newline="") as fh:
            return list(csv.DictReader(fh))
    except FileNotFoundError:
        raise McError(f"{path}: no cases.csv (is this the --out directory of a campaign?)") from None


def _order(c: Campaign, rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    rank = {m: i for i, m in enumerate(c.modes)}
    return sorted(rows, key=lambda r: (r["case"], rank[r["guidance"]]))


def plot_dispersion(path: Path, c: Campaign, rows: list[dict[str, Any]], target_km: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    width = 4.4 * len(c.modes)
    fig, axes = plt.subplots(2, len(c.modes), figsize=(width, 8.0), squeeze=False)
    bound = [r for r in rows if r.get("reached_orbit") and r["apogee_km"] is not None and r["perigee_km"] is not None]
    if bound:
        lo = min(min(r["perigee_km"] for r in bound), target_km) - 10
        hi = max(max(r["apogee_km"] for r in bound), target_km) + 10
    else:
        lo, hi = target_km - 100, target_km + 100
    e_max = max([r["e"] for r in bound] + [1e-4])
    for j, mode in enumerate(c.modes):
        rs = [r for r in bound if r["guidance"] == mode]
        ax = axes[0][j]
        ax.scatter([r["perigee_km"] for r in rs], [r["apogee_km"] for r in rs], s=8, alpha=0.6)
        ax.plot([lo, hi], [lo, hi], color="0.6", lw=0.8)
        ax.plot([target_km], [target_km], marker="+", color="red", ms=14, mew=2)
        ax.set_xlim(lo, hi)
        ax.set_ylim(lo, hi)
        ax.set_aspect("equal")
        ax.set_xlabel("perigee altitude (km)")
        ax.set_ylabel("apogee altitude (km)")
        a = np.array([r["a_km"] for r in rs]) if rs else np.zeros(0)
        sig = f"{a.std(ddof=1):.1f} km" if a.size > 1 else "- (one run)"
        lost = sum(1 for r in rows if r["guidance"] == mode) - len(rs)
        ax.set_title(
            f"{mode}: {len(rs)} runs" + (f" ({lost} not in orbit)" if lost else "") + f"\nsigma(a) {sig}", fontsize=10
        )
        ax.grid(alpha=0.3)
        ax2 = axes[1][j]
        ax2.hist([r["e"] for r in rs], bins=30, range=(0.0, e_max), color="C1")
        es = np.array([r["e"] for r in rs]) if rs else np.zeros(0)
        ax2.set_title(f"eccentricity: mean {es.mean() if es.size else 0:.4f}", fontsize=10)
        ax2.set_xlabel("e")
        ax2.set_ylabel("runs")
    title = f"{c.scenario.name}: injection orbits (target {target_km:g} km circular)"
    fig.suptitle(textwrap.fill(title, width=int(9 * width)))  # one mode's figure is narrower than the line
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# -- error budget ------------------------------------------------------------------------------------


def budget_jobs(c: Campaign) -> list[Job]:
    """Nominal, then each dispersed scalar alone at +3 sigma and -3 sigma, in every mode.

    The same seed for all (case 0's): with navigation noise in the scenario, each item differs from
    the nominal by its source alone.
    """
    nominal = {d.column: d.nominal for d in c.dispersions}
    out = []
    seed = c.case_seed(0)
    for mode in c.modes:
        out.append(Job(str(c.scenario.resolve()), case_sets(c, nominal, mode), seed, -1, mode, (), "nominal"))
        for d in c.dispersions:
            for sign in ("+", "-"):
                values = dict(nominal)
                values[d.column] = d.nominal + (d.three_sigma if sign == "+" else -d.three_sigma)
                sets = case_sets(c, values, mode)
                out.append(
                    Job(
                        str(c.scenario.resolve()),
                        sets,
                        seed,
                        -1,
                        mode,
                        ((d.column, values[d.column]),),
                        sign + d.column,
                    )
                )
    return out


BUDGET_PARTIAL_CSV = "error_budget.partial.csv"  # the error budget's flown cases while it flies (or stopped)


def error_budget(
    c: Campaign, out: Path, *, workers: int, executor: str | None, progress: bool, pool: Workers | None = None
) -> dict[str, Any]:
    partial = out / BUDGET_PARTIAL_CSV
    for stale in ("error_budget.csv", "error_budget.png", "error_budget.json"):  # an earlier budget's
        (out / stale).unlink(missing_ok=True)
    todo = budget_jobs(c)
    rows = _fly_keeping_rows(
        partial, c, todo, workers, executor, progress=progress, cols=["tag", *columns(c)], pool=pool
    )
    nominal = {r["guidance"]: r for r in rows if r["tag"] == "nominal"}
    table = []
    for r in rows:
        if r["tag"] == "nominal":
            continue
        sign, src = (1 if r["tag"][0] == "+" else -1), r["tag"][1:]
        n = nominal[r["guidance"]]
        d = next(x for x in c.dispersions if x.column == src)
        table.append(
            {
                "source": src,
                "sign": "+3sigma" if sign > 0 else "-3sigma",
                "guidance": r["guidance"],
                "value": r[src],
                "three_sigma": d.three_sigma,
                "apogee_km": r["apogee_km"],
                "perigee_km": r["perigee_km"],
                "d_apogee_km": _diff(r["apogee_km"], n["apogee_km"]),
                "d_perigee_km": _diff(r["perigee_km"], n["perigee_km"]),
                "d_a_km": _diff(r["a_km"], n["a_km"]),
                "d_e": _diff(r["e"], n["e"]),
                "d_coast_apogee_km": _diff(r["coast_apogee_km"], n["coast_apogee_km"]),
                "target_alt_km": r["target_alt_km"],
            }
        )
    rank = {m: i for i, m in enumerate(c.modes)}
    src_rank = {d.column: i for i, d in enumerate(c.dispersions)}
    table.sort(key=lambda t: (src_rank[t["source"]], t["sign"] != "+3sigma", rank[t["guidance"]]))
    cols = list(table[0]) if table else []
    with (out / "error_budget.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for t in table:
            w.writerow([_cell(t[k]) for k in cols])
    plot_budget(out / "error_budget.png", c, table)
    partial.unlink()
    result = {"nominal": {m: {k: nominal[m][k] for k in ELEMENTS} for m in nominal}, "rows": table}
    # its own manifest: campaign.json is a campaign's (what --rerun of its cases.csv needs), which an error
    # budget flown into the same DIR, with other --set values or seed, must not replace
    (out / "error_budget.json").write_text(json.dumps({"campaign": c.manifest(), **result}, indent=2) + "\n")
    return result


def _diff(a: Any, b: Any) -> float | None:
    return a - b if a is not None and b is not None else None


def plot_budget(path: Path, c: Campaign, table: list[dict[str, Any]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sources = [d.column for d in c.dispersions]
    fig, axes = plt.subplots(1, 2, figsize=(13, 0.7 * len(sources) + 2.5), squeeze=False)
    h = 0.8 / max(1, len(c.modes))
    for ax, what in zip(axes[0], ("d_apogee_km", "d_perigee_km"), strict=True):
        for j, mode in enumerate(c.modes):
            for sign, hatch, dy in (("+3sigma", "", -h / 4), ("-3sigma", "//", h / 4)):
                ys, xs = [], []
                for i, s in enumerate(sources):
                    t = next(
                        (t for t in table if t["source"] == s and t["guidance"] == mode and t["sign"] == sign), None
                    )
                    if t is not None and t[what] is not None:
                        ys.append(i + (j - (len(c.modes) - 1) / 2) * h + dy)  # +3 sigma above -3 sigma, apart
                        xs.append(t[what])
                ax.barh(
                    ys,
                    xs,
                    height=h / 2,
                    color=f"C{j}",
                    alpha=0.85 if sign == "+3sigma" else 0.45,
                    hatch=hatch,
                    label=f"{mode} {sign}",
                )
        ax.set_yticks(range(len(sources)))
        ax.set_yticklabels(sources)
        ax.axvline(0, color="k", lw=0.8)
        ax.set_xlabel(f"{what.replace('d_', 'change of ').replace('_km', '')} altitude (km)")
        ax.grid(axis="x", alpha=0.3)
    axes[0][1].legend(fontsize=8, loc="best")
    fig.suptitle(f"{c.scenario.name}: error budget, each source alone at +/-3 sigma")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# -- rerun -------------------------------------------------------------------------------------------


def _load_manifest(out: Path) -> Campaign:
    """The campaign of DIR/campaign.json, or one line saying why DIR holds none."""
    path = out / "campaign.json"
    try:
        manifest = json.loads(path.read_text())
    except FileNotFoundError:
        raise McError(f"{out}: no campaign.json (is this the --out directory of fswemu mc?)") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise McError(f"{out} is not a valid campaign ({path.name} is not JSON: {exc})") from None
    try:
        c = Campaign(
            Path(manifest["scenario"]),
            tuple(str(s) for s in manifest["sets"]),
            int(manifest["seed"]),
            int(manifest["runs"]),
            tuple(str(m) for m in manifest["modes"]),
            tuple(
                Dispersion(
                    str(d["key"]),
                    None if d["index"] is None else int(d["index"]),
                    float(d["nominal"]),
                    float(d["three_sigma"]),
                )
                for d in manifest["dispersions"]
            ),
        )
    except KeyError as exc:
        raise McError(f"{out} is not a valid campaign ({path.name} has no {exc.args[0]!r})") from None
    except (TypeError, ValueError, AttributeError) as exc:
        raise McError(f"{out} is not a valid campaign ({path.name}: {exc})") from None
    bad = [m for m in c.modes if m not in MODES]
    if bad or not c.modes:
        raise McError(f"{out} is not a valid campaign ({path.name}: modes {list(c.modes)})")
    return c


def rerun(out: Path, case: int, modes: list[str] | None, *, workers: int = 1, quiet: bool = True) -> int:
    """Re-fly case ``case`` of the campaign in ``out`` in its recorded modes (``modes``: those only), the modes on
    up to ``workers`` local processes at once, and compare each row with the recorded one."""
    c = _load_manifest(out)
    for m in modes or ():
        if m not in MODES:
            raise McError(f"--guidance {m!r}: not one of {', '.join(MODES)}")
    # A campaign stopped before its end left only the rows it finished: those re-run as well
    table = out / "cases.csv" if (out / "cases.csv").exists() or not (out / PARTIAL_CSV).exists() else out / PARTIAL_CSV
    try:
        recorded = [r for r in read_cases(table) if int(r["case"]) == case]
    except (KeyError, ValueError, TypeError) as exc:
        raise McError(f"{out} is not a valid campaign ({table.name}: a row without a case number: {exc})") from None
    if modes:
        recorded = [r for r in recorded if r["guidance"] in modes]
    if not recorded:
        have = sorted({int(r["case"]) for r in read_cases(table)})
        if not have:
            span = ""
        elif have == list(range(have[0], have[-1] + 1)):
            span = f"cases {have[0]} to {have[-1]}"
        else:
            span = "cases " + ", ".join(map(str, have[:20])) + (", ..." if len(have) > 20 else "")
        raise McError(
            f"{table} has no case {case}"
            + (f" in mode {', '.join(modes)}" if modes else "")
            + (f" (it has {span})" if have else " (it has no rows)")
        )
    values = draw(c, case)
    ok = True
    cols = columns(c)
    for rec in recorded:
        if rec["guidance"] not in c.modes:
            raise McError(f"{out} is not a valid campaign ({table.name}: case {case} in mode {rec['guidance']!r})")
    todo = [
        Job(str(c.scenario), case_sets(c, values, m), c.case_seed(case), case, m, tuple(values.items()))
        for m in dict.fromkeys(rec["guidance"] for rec in recorded)
    ]
    pool = Workers(min(workers, len(todo)))  # one mode is one flight: a worker more would have nothing to fly
    if not quiet:
        print(f"fswemu mc: re-flying case {case} in {len(todo)} mode(s) on {pool.describe()}", file=sys.stderr)
    flown = {r["guidance"]: r for r in run_jobs(todo, progress=False, pool=pool)}
    for rec in recorded:
        m = rec["guidance"]
        sets = case_sets(c, values, m)
        row = flown[m]
        # the columns the table has (one written before a column was added compares on the ones it has)
        diffs = [k for k in cols if k not in TIMING_COLUMNS and k in rec and _cell(row.get(k)) != rec[k]]
        same = not diffs
        ok &= same
        print(
            f"case {case} ({m}): "
            + (f"identical to {table.name}, bit for bit" if same else f"DIFFERS in {', '.join(diffs)}")
            + f"; apogee {row['apogee_km']} km, perigee {row['perigee_km']} km, e {row['e']}"
        )
        for k in diffs:
            print(f"  {k}: recorded {rec.get(k)!r}, now {_cell(row.get(k))!r}")
        print(
            "  with full logging: fswemu run "
            + str(c.scenario)
            + f" --seed {c.case_seed(case)} --out runs/case{case}_{m.replace('+', '_')} "
            + " ".join(f'--set "{s}"' for s in sets)
        )
    return 0 if ok else 1


# -- the command -------------------------------------------------------------------------------------

CAMPAIGN_FILES = ("cases.csv", PARTIAL_CSV, "summary.json", "dispersion.png")  # what a new campaign replaces


def _refuse_ignored_options(
    *,
    scenario: Path | None,
    runs: int | None,
    workers: int | None,
    executor: str | None,
    seed: int | None,
    sets: list[str],
    error_budget_only: bool,
    rerun_dir: Path | None,
    case: int | None,
    out: Path | None,
) -> None:
    """An option that would be silently ignored is refused (one line) instead. ``workers`` None: not given."""
    if workers is not None and workers < 1:
        raise McError(f"--workers {workers}: at least one worker")
    if rerun_dir is not None:
        given = [
            name
            for name, v in (
                ("a SCENARIO", scenario is not None),
                ("--runs", runs is not None),
                ("--seed", seed is not None),
                ("--set", bool(sets)),
                ("--error-budget", error_budget_only),
                ("--executor", bool(executor)),
                ("--out", out is not None),
            )
            if v
        ]
        if given:
            raise McError(
                f"--rerun DIR re-flies a case exactly as DIR/campaign.json recorded it: {', '.join(given)} "
                "would be ignored (only --case and --guidance apply)"
            )
        if case is None:
            raise McError("--rerun DIR needs --case K")
        return
    if case is not None:
        raise McError(f"--case {case} is for --rerun DIR (re-fly one case of a campaign)")
    if error_budget_only and runs is not None:
        raise McError(f"--runs {runs} has no meaning with --error-budget (it flies each source alone at +/-3 sigma)")
    if executor and workers is not None:
        raise McError(
            f"--workers {workers} with --executor {executor}: the dask cluster's workers fly the cases; "
            "give one of the two"
        )


def main_mc(
    scenario: Path | None,
    *,
    out: Path | None,
    runs: int | None,
    modes: list[str] | None,
    workers: int | None,
    executor: str | None,
    seed: int | None,
    sets: list[str],
    error_budget_only: bool,
    rerun_dir: Path | None,
    case: int | None,
    quiet: bool,
) -> int:
    """``fswemu mc``; ``workers`` None (not given): the CPUs this process may use."""
    pool: Workers | None = None
    try:
        _refuse_ignored_options(
            scenario=scenario,
            runs=runs,
            workers=workers,
            executor=executor,
            seed=seed,
            sets=sets,
            error_budget_only=error_budget_only,
            rerun_dir=rerun_dir,
            case=case,
            out=out,
        )
        if workers is None:
            workers = default_workers()
        if rerun_dir is not None:
            assert case is not None
            with _stop_on_signals():
                return rerun(rerun_dir, case, modes, workers=workers, quiet=quiet)
        if scenario is None:
            raise McError("give a SCENARIO (or --rerun DIR --case K)")
        if out is None:
            raise McError("--out DIR is required")
        if executor:  # said before anything starts
            _dask_target(executor)
        c = load_campaign(scenario, sets, runs=runs, seed=seed, modes=modes)
        if error_budget_only and not c.dispersions:
            raise McError(f"{scenario}: --error-budget needs [mc.dispersions]")
        if not c.dispersions and not error_budget_only:
            print(f"fswemu mc: note: {scenario} disperses nothing ([mc.dispersions] is empty)", file=sys.stderr)
        # the workers (a dask cluster connected) before DIR is touched: a bad address leaves an old campaign
        pool = Workers(workers, executor)
        try:
            out.mkdir(parents=True, exist_ok=True)
            if not error_budget_only:  # an earlier campaign's files no longer match campaign.json (nor --rerun)
                for stale in CAMPAIGN_FILES:
                    (out / stale).unlink(missing_ok=True)
                (out / "campaign.json").write_text(json.dumps(c.manifest(), indent=2) + "\n")
        except OSError as exc:  # said before a case flies, naming the option
            where = f" ({exc.filename})" if exc.filename and str(exc.filename) != str(out) else ""
            # named as every command names a path it cannot write: the path first
            raise McError(f"{out}{where}: cannot write the campaign there (--out): {exc.strerror or exc}") from None
        t0 = time.perf_counter()
        cpu0 = hostcpu.snapshot()
        where = pool.describe()
        n_workers = pool.threads()
        with _stop_on_signals():
            if error_budget_only:
                p, pool = pool, None  # run_jobs closes it
                eb = error_budget(c, out, workers=workers, executor=executor, progress=not quiet, pool=p)
                print(
                    f"wrote {out / 'error_budget.csv'}, {out / 'error_budget.png'} and {out / 'error_budget.json'} "
                    f"({time.perf_counter() - t0:.0f} s)"
                )
                _print_budget(eb["rows"])
                return 0
            n_runs = c.runs * len(c.modes)
            if not quiet:
                print(
                    f"fswemu mc: {c.runs} cases x {len(c.modes)} modes ({', '.join(c.modes)}) = {n_runs} runs "
                    f"on {where}",
                    file=sys.stderr,
                )
            p, pool = pool, None
            todo = iter_jobs(c)
            rows = _order(
                c,
                _fly_keeping_rows(
                    out / PARTIAL_CSV, c, todo, workers, executor, progress=not quiet, pool=p, total=n_runs
                ),
            )
        wall = time.perf_counter() - t0
        write_cases(out / "cases.csv", c, rows)
        (out / PARTIAL_CSV).unlink()
        summary = summarise(c, rows, wall, n_workers, hostcpu.steal_pct(cpu0, hostcpu.snapshot()), executor)
        target = _target_km(rows)
        summary["target_alt_km"] = target
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        plot_dispersion(out / "dispersion.png", c, rows, target)
        _print_summary(c, summary, out)
        return 0
    except McError as exc:
        print(f"fswemu mc: {exc}", file=sys.stderr)
        return exc.code
    except Stopped as exc:  # SIGTERM, SIGHUP: the rows kept (said), the workers ended
        return 128 + exc.signum
    finally:
        if pool is not None:  # made, and not handed to run_jobs (which closes it)
            pool.close(abort=True)


def _target_km(rows: list[dict[str, Any]]) -> float:
    """The mission's target altitude (not a case's aimed, alternate, altitude)."""
    vals = [r["mission_target_alt_km"] for r in rows if r.get("mission_target_alt_km") is not None]
    return float(vals[0]) if vals else float("nan")


def _fmt(s: dict[str, Any], digits: int) -> str:
    if s["mean"] is None:
        return "-"
    sigma = "-" if s["sigma"] is None else f"{s['sigma']:.{digits}f}"  # one run has no sigma
    return f"{s['mean']:.{digits}f} +/- {sigma}"


def _print_summary(c: Campaign, s: dict[str, Any], out: Path) -> None:
    print(f"{c.scenario.name}: {c.runs} cases per mode, seeds {c.case_seed(0)}..{c.case_seed(c.runs - 1)}")
    hdr = f"{'mode':8s} {'apogee km':>18s} {'perigee km':>18s} {'a km':>18s} {'e':>18s} {'coast apo - target':>20s}"
    print(hdr)
    for mode, m in s["modes"].items():
        print(
            f"{mode:8s} {_fmt(m['apogee_km'], 1):>18s} {_fmt(m['perigee_km'], 1):>18s} {_fmt(m['a_km'], 1):>18s} "
            f"{_fmt(m['e'], 5):>18s} {_fmt(m['coast_apogee_error_km'], 2):>20s}"
            + (f"  ({m['alternate_altitude']} alternate altitude)" if m["alternate_altitude"] else "")
        )
    for mode, m in s["modes"].items():
        if m["not_in_orbit"]:
            print(
                f"fswemu mc: warning: {m['not_in_orbit']} of {m['runs']} {mode} cases did not reach orbit; the "
                f"statistics are over the {m['reached_orbit']} that did",
                file=sys.stderr,
            )
        if m["pa_not_converged"]:
            print(f"fswemu mc: warning: PA did not converge in {m['pa_not_converged']} {mode} cases", file=sys.stderr)
    r = s["sigma_ratios"]
    if r.get("sigma_coast_apogee_error_km_none_over_pa+psg"):
        print(f"sigma(coast apogee - target): none / pa+psg = {r['sigma_coast_apogee_error_km_none_over_pa+psg']:.1f}")
    t = s["timing"]
    on = f"{t['workers']} worker(s)" if t["executor"] == "local" else f"the dask cluster ({t['workers']} threads)"
    print(
        f"{t['runs']} runs in {t['wall_s']:.0f} s wall on {on}: {t['mean_run_s']} s per run, "
        f"{t['runs_per_core_hour']} runs per core-hour of CPU received"
        + (f"; the host took {t['host_steal_pct']:.0f} % of this machine's CPU" if t.get("host_steal_pct") else "")
    )
    print(f"wrote {out / 'cases.csv'}, {out / 'summary.json'}, {out / 'dispersion.png'}")


def _print_budget(rows: list[dict[str, Any]]) -> None:
    print(f"{'source':28s} {'sign':8s} {'mode':8s} {'d apogee km':>12s} {'d perigee km':>13s}")
    for t in rows:
        da = "-" if t["d_apogee_km"] is None else f"{t['d_apogee_km']:+.2f}"
        dp = "-" if t["d_perigee_km"] is None else f"{t['d_perigee_km']:+.2f}"
        print(f"{t['source']:28s} {t['sign']:8s} {t['guidance']:8s} {da:>12s} {dp:>13s}")


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)))
