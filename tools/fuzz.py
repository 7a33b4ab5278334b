"""``fswemu fuzz``: property-based fuzzing (hypothesis) of everything the emulator reads from outside.

Each target is a property over generated inputs, run for N cases (default 100,000)::

    can_decoder              InputTable.ingest on arbitrary FRAMES packets; every catalogue codec
    scenario_loader          load_scenario / apply_set / resolve on mutated scenarios, --set strings, bytes
    mcap_replay_reader       the run-log readers, replay's and review's log loading, salvage, on mutated logs
    mavlink_command_handler  the ground link's command handler on arbitrary bytes and random messages

"Never raises" means: the code either succeeds or fails with the error type its callers turn into a
clean message (ConfigError, ReplayError, ...); any other exception, a broken invariant or a case
running longer than ``case_timeout_s`` (a hang) is a failure, reported with the minimal example
hypothesis shrinks it to. A run is reproducible from its seed (no example database is used).

Cases run in batches of ``BATCH`` hypothesis examples with seeds derived from the run's seed:
hypothesis remembers every example of a run to avoid repeats, which at 100,000 examples costs
hundreds of MB and slows generation down; batches bound both. docs/fuzzing.md has the figures.
"""

from __future__ import annotations

import contextlib
import copy
import datetime
import functools
import json
import math
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    # hypothesis is imported where a target runs: `fswemu` builds this parser on every command.
    from hypothesis import strategies as st

REPO = Path(__file__).resolve().parent.parent
DEFAULT_CASES = 100_000
BATCH = 10_000
DEFAULT_CASE_TIMEOUT_S = 10.0


class PropertyViolation(AssertionError):
    """The code under test returned (or raised an accepted error) but broke the target's property."""


class TargetSkipped(Exception):
    """The target cannot run here (what it fuzzes does not exist yet); the message says why."""


class FuzzUsageError(Exception):
    """Bad input to the fuzzer itself (FSWEMU_FUZZ_LOG not a readable MCAP): the one line ``fswemu fuzz`` prints."""


def env_seed_log() -> Path | None:
    """The log FSWEMU_FUZZ_LOG names for the mcap target to mutate (None: record a fresh 1 s one), checked up front:
    mutating something that is not an MCAP at all fuzzes nothing but the magic check."""
    name = os.environ.get("FSWEMU_FUZZ_LOG")
    if not name:
        return None
    from tools.runlog._scan import Scanner
    from tools.runlog.reader import CorruptLogError, NotMcapError

    path = Path(name)
    try:
        with open(path, "rb") as f:
            for _ in Scanner(f, path.stat().st_size, path=path, materialize=False):
                pass
    except OSError as exc:
        raise FuzzUsageError(f"FSWEMU_FUZZ_LOG={name}: {exc.strerror or exc}") from None
    except NotMcapError:
        raise FuzzUsageError(f"FSWEMU_FUZZ_LOG={name}: not an MCAP file (give a run's run.mcap)") from None
    except CorruptLogError as exc:
        raise FuzzUsageError(f"FSWEMU_FUZZ_LOG={name}: {exc}") from None
    return path


class CaseTimeout(Exception):
    """One case ran longer than the case time limit: a hang, or something unbounded."""


def _require(cond: bool, what: str) -> None:
    if not cond:
        raise PropertyViolation(what)


@dataclass(frozen=True)
class Prepared:
    """A target made ready to run: what to generate, what must hold, and what to hold open meanwhile."""

    strategy: st.SearchStrategy[Any]
    check: Callable[[Any], None]
    context: Callable[[], contextlib.AbstractContextManager[Any]] = contextlib.nullcontext


@dataclass(frozen=True)
class Target:
    name: str
    summary: str
    prepare: Callable[[Path], Prepared]  # a private working directory -> the prepared target


@dataclass
class FuzzResult:
    target: str
    cases: int = 0
    seconds: float = 0.0
    seed: int = 0
    failures: list[str] = field(default_factory=list)
    skipped: str | None = None

    @property
    def rate(self) -> float:
        return self.cases / self.seconds if self.seconds > 0 else 0.0

    @property
    def ok(self) -> bool:
        return not self.failures

    def line(self) -> str:
        if self.skipped is not None:
            return f"{self.target}: skipped: {self.skipped}"
        verdict = "ok" if self.ok else f"{len(self.failures)} FAILURE(S)"
        return (
            f"{self.target}: {self.cases} cases in {self.seconds:.1f} s ({self.rate:.0f} cases/s), "
            f"seed {self.seed}: {verdict}"
        )


# ==================================================================== watchdog


class _Watchdog:
    """Turns a case that runs longer than ``limit_s`` into a CaseTimeout raised inside it.

    One interval timer for the whole run (not one per case: arming a timer per case would cost more
    than many cases). SIGALRM is shared with pytest-timeout, so the previous handler and timer are
    put back afterwards, and the previous handler still gets its alarm if its deadline passes
    while we hold the signal. Only the main thread receives signals: elsewhere this does nothing.
    """

    def __init__(self, limit_s: float) -> None:
        self.limit_s = limit_s
        self.case_started: float | None = None
        self._armed = limit_s > 0 and threading.current_thread() is threading.main_thread()
        self._old_handler: Any = None
        self._old_deadline: float | None = None
        self._old_interval = 0.0

    def __enter__(self) -> _Watchdog:
        if self._armed:
            self._old_handler = signal.signal(signal.SIGALRM, self._on_alarm)
            tick = min(1.0, self.limit_s / 4)
            old_delay, self._old_interval = signal.setitimer(signal.ITIMER_REAL, tick, tick)
            self._old_deadline = time.monotonic() + old_delay if old_delay > 0 else None
        return self

    def __exit__(self, *exc: object) -> None:
        if not self._armed:
            return
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, self._old_handler)
        if self._old_deadline is not None:
            left = max(1e-3, self._old_deadline - time.monotonic())
            signal.setitimer(signal.ITIMER_REAL, left, self._old_interval)

    def _on_alarm(self, signum: int, frame: FrameType | None) -> None:
        now = time.monotonic()
        if self._old_deadline is not None and now >= self._old_deadline and callable(self._old_handler):
            self._old_deadline = None
            self._old_handler(signum, frame)
        started = self.case_started
        if started is not None and now - started > self.limit_s:
            self.case_started = None  # raise once; the shrinker re-runs the case and gets its own alarm
            raise CaseTimeout(f"case still running after {self.limit_s:g} s (a hang, or an unbounded loop)")


# ==================================================================== runner


def _describe(exc: BaseException) -> str:
    """One failure: the exception, where it was raised, and the minimal example (hypothesis' notes)."""
    frames = traceback.extract_tb(exc.__traceback__)
    # The innermost frames of the code under test say where; hypothesis' own frames do not.
    where = [f for f in frames if "/hypothesis/" not in f.filename][-4:]
    lines = [f"{type(exc).__name__}: {exc}"]
    lines += [f"    at {Path(f.filename).name}:{f.lineno} in {f.name}: {(f.line or '').strip()}" for f in where]
    # A note can be the whole strategy's repr (an error while generating): the start says enough.
    lines += [str(n) if len(str(n)) <= 4000 else str(n)[:4000] + " ..." for n in getattr(exc, "__notes__", [])]
    return "\n".join(lines)


def run_target(
    name: str,
    cases: int = DEFAULT_CASES,
    seed: int | None = None,
    *,
    progress: Callable[[str], None] | None = None,
    case_timeout_s: float = DEFAULT_CASE_TIMEOUT_S,
    progress_every_s: float = 5.0,
    workdir: Path | None = None,
) -> FuzzResult:
    """Run one target for ``cases`` cases; failures come back in the result, never raised."""
    target = TARGETS[name]
    run_seed = random.SystemRandom().randrange(1 << 32) if seed is None else seed
    result = FuzzResult(name, seed=run_seed)
    own_dir = workdir is None
    work = Path(tempfile.mkdtemp(prefix=f"fswemu-fuzz-{name}-")) if workdir is None else workdir
    try:
        try:
            prepared = target.prepare(work)
        except TargetSkipped as exc:
            result.skipped = str(exc)
            return result
        _run_prepared(prepared, result, cases, run_seed, progress, case_timeout_s, progress_every_s)
    finally:
        if own_dir:
            shutil.rmtree(work, ignore_errors=True)
    return result


def _run_prepared(
    prepared: Prepared,
    result: FuzzResult,
    cases: int,
    run_seed: int,
    progress: Callable[[str], None] | None,
    case_timeout_s: float,
    progress_every_s: float,
) -> None:
    from hypothesis import HealthCheck, Phase, given, settings
    from hypothesis import seed as hypothesis_seed

    check = prepared.check
    t0 = time.perf_counter()
    last = [t0]

    with _Watchdog(case_timeout_s) as dog, prepared.context():

        def case(value: Any) -> None:
            result.cases += 1
            dog.case_started = time.monotonic()
            try:
                check(value)
            finally:
                dog.case_started = None
            now = time.perf_counter()
            if progress is not None and now - last[0] >= progress_every_s:
                last[0] = now
                rate = result.cases / (now - t0)
                progress(f"{result.target}: {result.cases}/{cases} cases, {rate:.0f} cases/s")

        done = 0
        batch_no = 0
        while done < cases and not result.failures:
            n = min(BATCH, cases - done)
            test = settings(
                max_examples=n,
                deadline=None,  # the watchdog bounds a case; hypothesis' deadline cannot stop a hang
                database=None,  # reproducible from the seed alone
                suppress_health_check=list(HealthCheck),
                phases=(Phase.explicit, Phase.generate, Phase.shrink),
                print_blob=False,
                report_multiple_bugs=True,
            )(given(prepared.strategy)(case))
            test = hypothesis_seed(run_seed * 1_000_003 + batch_no)(test)
            try:
                test()
            except BaseExceptionGroup as group:  # several distinct bugs
                result.failures += [_describe(e) for e in group.exceptions]
            except Exception as exc:
                result.failures.append(_describe(exc))
            done += n
            batch_no += 1
    result.seconds = time.perf_counter() - t0


# ==================================================================== can_decoder


def _record_call(calls: list[tuple[int, int]], mi: int, t_ns: int) -> None:
    calls.append((mi, t_ns))


def _prepare_can(work: Path) -> Prepared:
    import cantools.database
    from hypothesis import strategies as st

    from bus.catalogue import DEFAULT_DBC, load_catalogue
    from bus.wire import (
        FLAG_BRS,
        FLAG_ERROR,
        FLAG_ESI,
        FLAG_EXTENDED,
        FLAG_FD,
        FLAG_REMOTE,
        FRAME_HEADER,
        FRAME_HEADER_SIZE,
        PACKET_HEADER,
        PACKET_HEADER_SIZE,
        PKT_FRAMES,
    )
    from flight_sw.executive.counters import Counters
    from flight_sw.executive.inputs import InputTable

    cat = load_catalogue()
    db: Any = cantools.database.load_file(str(DEFAULT_DBC))
    msgs = cat.messages
    min_period_ns = min((m.period_ns for m in msgs if m.period_ns > 0 and not m.per_tick), default=0)
    flag_choices = (
        0,
        FLAG_EXTENDED,
        FLAG_FD,
        FLAG_FD | FLAG_BRS,
        FLAG_REMOTE,
        FLAG_ERROR,
        FLAG_FD | FLAG_ESI,
        FLAG_EXTENDED | FLAG_ERROR,
        0xFF,
    )

    # Each frame is built from three draws (a selector, a wide integer, bytes) by plain bit slicing:
    # hypothesis spends ~0.1 ms a draw, and a field-per-draw frame made the target 7x slower.
    # Zero in every slice is the ordinary case (a catalogue message, its flags, its length), so
    # examples shrink towards well-formed frames.
    def build_frame(sel: int, wide: int, raw: bytes) -> bytes:
        m = msgs[sel % len(msgs)]
        sel //= len(msgs)
        id_mode, sel = sel % 10, sel // 10
        can_id = m.frame_id if id_mode < 7 else (wide & 0x7FF) if id_mode < 9 else (wide & 0xFFFFFFFF)
        flag_mode, sel = sel % 12, sel // 12
        if flag_mode < 9:
            flags = (FLAG_EXTENDED if m.is_extended else 0) | (FLAG_FD | FLAG_BRS if m.is_fd else 0)
        elif flag_mode < 11:
            flags = flag_choices[(wide >> 32) % len(flag_choices)]
        else:
            flags = (wide >> 32) & 0xFF
        data_mode, sel = sel % 4, sel // 4
        if data_mode == 0:
            data = raw  # any length
        else:
            data = (raw + bytes(m.length))[: m.length]
            ci = m.counter_index
            if data_mode >= 2 and ci is not None:
                # A small counter alphabet, so repeats and gaps in the rolling counter come up often.
                vals = list(m.decode(data))
                vals[ci] = sel % 16
                data = m.encode(vals)
        sel //= 16
        length = len(data) if sel % 10 else (wide >> 40) & 0xFF
        t_ns = (wide >> 8) & 0xFFFFFFFFFF if (wide >> 48) % 8 else (wide & ((1 << 64) - 1)) - (1 << 63)
        seq = (wide >> 16) & 0xFFFFFFFF
        tq_ns = max(-(1 << 63), t_ns - 1000)
        return FRAME_HEADER.pack(t_ns, tq_ns, seq, can_id, flags, length, (wide >> 56) & 0xFF, 0) + data

    frame = st.builds(build_frame, st.integers(0, (1 << 40) - 1), st.integers(0, (1 << 64) - 1), st.binary(max_size=64))

    def build_packet(frames: list[bytes], sel: int, extra: bytes) -> bytes:
        count = len(frames) if sel % 8 else (sel >> 8) & 0xFFFF
        ptype = PKT_FRAMES if (sel >> 3) % 8 else (sel >> 24) & 0xFF
        pkt = PACKET_HEADER.pack(ptype, (sel >> 32) & 0xFF, count) + b"".join(frames)
        tail = (sel >> 40) % 8
        if tail == 1:
            pkt = pkt[: (sel >> 43) % (len(pkt) + 1)]
        elif tail == 2:
            pkt += extra or b"\0"
        elif tail == 3:
            pkt = extra * 12  # raw bytes, no structure at all
        return pkt

    packet = st.builds(build_packet, st.lists(frame, max_size=8), st.integers(0, (1 << 64) - 1), st.binary(max_size=8))

    value = st.one_of(
        st.floats(allow_nan=True, allow_infinity=True),
        st.integers(-(1 << 70), 1 << 70),
        st.sampled_from([0.0, -0.0, math.inf, -math.inf, math.nan, 1e308, -1e308, 5e-324]),
    )
    # In-range physical values, as a fraction of each signal's range (one draw serves every message).
    fraction = st.floats(0.0, 1.0)

    @st.composite
    def codec_case(draw: st.DrawFn) -> tuple[Any, bytes, list[Any], int]:
        m = draw(st.sampled_from(msgs))
        data = (draw(st.binary(min_size=8, max_size=64)) + bytes(m.length))[: m.length]
        values = []
        for s in m.signals:
            if draw(st.booleans()):
                lo, hi = sorted((s.raw_min * s.scale + s.offset, s.raw_max * s.scale + s.offset))
                values.append(lo + draw(fraction) * (hi - lo))
            else:
                values.append(draw(value))
        counter = draw(st.one_of(st.integers(0, 15), st.integers(-(1 << 70), 1 << 70)))
        return m, data, values, counter

    # Input monitors ([monitor]), when this version of the table has them: a configuration derived from one
    # drawn integer (0: the default one), so that it costs one draw and shrinks to the default.
    import flight_sw.executive.inputs as inputs_mod

    monitor_cls = getattr(inputs_mod, "MonitorConfig", None)
    plant_signals = [
        (m, s) for m in msgs if "PLANT" in m.senders and m.name != "SYNC" for s in m.signals if s.name != "counter"
    ]

    def monitor_config(sel: int) -> Any:
        if monitor_cls is None or sel == 0:
            return None
        rng = random.Random(sel)
        picks = rng.sample(plant_signals, min(len(plant_signals), rng.randint(1, 6)))
        span = [(f"{m.name}.{s.name}", abs(s.scale) * ((1 << s.length) - 1)) for m, s in picks]
        ranges = {k: tuple(sorted((rng.uniform(-w, w), rng.uniform(-w, w)))) for k, w in span[::2]}
        steps = {k: rng.uniform(0, w / 4) for k, w in span[1::2]}
        frozen = {m.name: rng.randint(1, 5) for m, _s in picks[::3]}
        return monitor_cls(bool(sel & 1), ranges, steps, frozen)

    def new_table(counters: Any, sink: Any, sel: int) -> Any:
        mon = monitor_config(sel)
        return InputTable(cat, counters, sink) if mon is None else InputTable(cat, counters, sink, monitor=mon)

    wrap = (bytes, bytearray, memoryview)
    strategy = st.one_of(
        st.tuples(
            st.just("ingest"),
            st.lists(packet, min_size=1, max_size=3),
            st.sampled_from(wrap),
            st.integers(0, (1 << 32) - 1),
        ),
        st.tuples(st.just("codec"), codec_case()),
    )
    # Counters that count a frame's rejection, beyond those compared exactly below (an input
    # monitor added later counts into one of these, and stays consistent with the property).
    fixed = {"frames_received", "malformed_frames", "unknown_id_frames", "bad_length_frames", "lost_frames"}

    def walk(pkt: bytes) -> tuple[list[tuple[int, int, int, int, int, bytes, int]], int, int]:
        """The frames of a packet read straight from the wire format; (frames, count, torn/trailing)."""
        n = len(pkt)
        if n < PACKET_HEADER_SIZE:
            return [], 0, 1
        count = pkt[2] | (pkt[3] << 8)
        off = PACKET_HEADER_SIZE
        out: list[tuple[int, int, int, int, int, bytes, int]] = []
        for _ in range(count):
            if off + FRAME_HEADER_SIZE > n:
                return out, count, 1
            t_ns, tq, seq, can_id, flags, length, _sender, _r = FRAME_HEADER.unpack_from(pkt, off)
            off += FRAME_HEADER_SIZE
            if off + length > n:
                return out, count, 1
            out.append((t_ns, seq, can_id, flags, length, pkt[off : off + length], tq))
            off += length
        return out, count, int(off != n)

    def check_ingest(packets: list[bytes], kind: type, monitor_sel: int) -> None:
        counters = Counters()
        events: list[tuple[int, str, str, int | None]] = []
        table = new_table(counters, lambda lvl, k, text, t: events.append((lvl, k, text, t)), monitor_sel)
        tq_lo = tq_hi = None  # the queue times seen so far: no gap between two frames is wider
        for pkt in packets:
            before = counters.as_dict()
            values = list(table.values)
            rx_ns = list(table.rx_ns)
            rx_count = list(table.rx_count)
            seq0, mark0 = table.last_seq, table.frames_since_mark
            calls: list[tuple[int, int]] = []
            n_events = len(events)
            got = table.ingest(kind(pkt), functools.partial(_record_call, calls))
            frames, _count, broken = walk(pkt)
            d = {k: v - before[k] for k, v in counters.as_dict().items()}
            _require(got == len(frames), f"ingest returned {got}, the packet holds {len(frames)} whole frames")
            _require(d["frames_received"] == len(frames), f"frames_received +{d['frames_received']}")
            _require(table.frames_since_mark - mark0 == len(frames), "frames_since_mark")
            # the last frame's, a controller's own report (an error frame without a bus sequence number) aside
            on_bus = [f for f in frames if f[1] or not f[3] & FLAG_ERROR]
            _require(table.last_seq == (on_bus[-1][1] if on_bus else seq0), "last_seq is not the last frame's")
            good: dict[int, list[tuple[int, bytes]]] = {}
            unknown = bad_len = unknown_nd = bad_len_nd = 0
            for _f in frames:
                tq_lo = _f[6] if tq_lo is None else min(tq_lo, _f[6])
                tq_hi = _f[6] if tq_hi is None else max(tq_hi, _f[6])
            for t_ns, _seq, can_id, flags, length, data, _tq in frames:
                if flags & FLAG_ERROR:
                    # An error frame is the controller's report, never data, whatever its identifier says.
                    unknown_nd += 1
                    bad_len_nd += 1
                    continue
                m = cat.lookup(can_id, bool(flags & FLAG_EXTENDED))
                nd = bool(flags & FLAG_REMOTE)  # a remote frame of the right length may count either way
                if m is None:
                    unknown_nd += nd
                    unknown += not nd
                elif length != m.length:
                    bad_len_nd += nd
                    bad_len += not nd
                else:
                    good.setdefault(table.index[m.name], []).append((t_ns, data))
            _require(unknown <= d["unknown_id_frames"] <= unknown + unknown_nd, f"unknown_id_frames +{d}")
            _require(bad_len <= d["bad_length_frames"] <= bad_len + bad_len_nd, f"bad_length_frames +{d}")
            malformed_min = d["unknown_id_frames"] + d["bad_length_frames"] + broken
            _require(d["malformed_frames"] >= malformed_min, f"malformed_frames +{d['malformed_frames']}")
            # The counter says up to 15 lost; the queue-time gap over the cycle time how often it wrapped
            # (rounded: up to 8 periods more). No gap is wider than the queue times seen so far.
            span = 0 if tq_lo is None or tq_hi is None else tq_hi - tq_lo
            lost_max = len(frames) * (15 + 8 + (span // min_period_ns if min_period_ns else 0))
            _require(0 <= d["lost_frames"] <= lost_max, f"lost_frames +{d['lost_frames']}")
            _require(all(v >= 0 for v in d.values()), f"a counter went down: {d}")
            # Values, times and counts move only for well-formed frames, and to what such a frame says.
            # on_frame also hears of frames an input monitor refused (they came; they are not believed).
            heard: dict[int, int] = {}
            for mi, t in calls:
                _require(any(t == g[0] for g in good.get(mi, [])), f"on_frame({mi}, {t}) for no well-formed frame")
                heard[mi] = heard.get(mi, 0) + 1
            taken = 0
            for mi, m in enumerate(table.messages):
                changed = values[mi] != table.values[mi] or rx_ns[mi] != table.rx_ns[mi]
                dn = table.rx_count[mi] - rx_count[mi]
                taken += dn
                cands = good.get(mi, [])
                _require(0 <= dn <= heard.get(mi, 0), f"{m.name}: rx_count +{dn}, on_frame {heard.get(mi, 0)}x")
                _require(dn <= len(cands), f"{m.name}: rx_count +{dn} from {len(cands)} well-formed frames")
                if changed:
                    _require(dn > 0, f"{m.name}: value or time changed without a frame taken")
                    _require(
                        any(table.values[mi] == m.decode(data) for _t, data in cands),
                        f"{m.name}: value {table.values[mi]} is no well-formed frame's",
                    )
                    _require(any(table.rx_ns[mi] == t for t, _d in cands), f"{m.name}: rx time is no frame's")
                v = table.values[mi]
                _require(len(v) == len(m.signals) and all(math.isfinite(x) for x in v), f"{m.name}: values {v}")
            # Every well-formed frame not taken was counted as something (a repeat, a monitor's reject, ...).
            dropped = sum(len(c) for c in good.values()) - taken
            counted = (d["malformed_frames"] - malformed_min) + sum(v for k, v in d.items() if k not in fixed)
            _require(dropped <= counted, f"{dropped} well-formed frame(s) dropped, {counted} counted: {d}")
            for lvl, k, text, _t in events[n_events:]:
                _require(isinstance(lvl, int) and isinstance(k, str) and isinstance(text, str) and bool(text), "event")

    def check_codec(m: Any, data: bytes, values: list[Any], counter: int) -> None:
        vals = m.decode(data)
        _require(len(vals) == len(m.signals), f"{m.name}: {len(vals)} values decoded")
        mask = 0
        for s, v in zip(m.signals, vals, strict=True):
            mask |= ((1 << s.length) - 1) << s.start
            lo, hi = sorted((s.raw_min * s.scale + s.offset, s.raw_max * s.scale + s.offset))
            _require(math.isfinite(v) and lo - 1e-9 * abs(lo) <= v <= hi + 1e-9 * abs(hi), f"{m.name}.{s.name} = {v}")
        want = (int.from_bytes(data, "little") & mask).to_bytes(m.length, "little")
        _require(m.encode(vals) == want, f"{m.name}: encode(decode(x)) does not give back the signal bits of x")
        ref = db.get_message_by_name(m.name).decode(data, decode_choices=False, scaling=True)
        for s, v in zip(m.signals, vals, strict=True):
            _require(v == ref[s.name], f"{m.name}.{s.name}: {v} here, {ref[s.name]} in cantools")
        try:
            enc = m.encode(values)
        except ValueError:
            # Documented: NaN cannot be represented (senders report it).
            _require(any(isinstance(v, float) and math.isnan(v) for v in values), f"{m.name}: ValueError without NaN")
            return
        _require(len(enc) == m.length, f"{m.name}: encoded {len(enc)} bytes")
        back = m.decode(enc)
        _require(m.encode(back) == enc, f"{m.name}: encode is not idempotent through decode")
        for s, v, b in zip(m.signals, values, back, strict=True):
            f = (v - s.offset) / s.scale
            raw = s.raw_max if f >= s.raw_max else s.raw_min if f <= s.raw_min else round(f)
            _require(b == raw * s.scale + s.offset, f"{m.name}.{s.name}: {v!r} -> {b!r}, expected raw {raw}")
        ci = m.counter_index
        if ci is not None:
            rest = [v for i, v in enumerate(values) if i != ci]
            with_c = m.decode(m.encode_c(rest, counter))
            _require(with_c[ci] == counter & 0xF, f"{m.name}: counter {counter} -> {with_c[ci]}")
            _require(
                [x for i, x in enumerate(with_c) if i != ci] == [x for i, x in enumerate(back) if i != ci],
                f"{m.name}: encode_c changed other signals",
            )

    def check(case: Any) -> None:
        if case[0] == "ingest":
            check_ingest(case[1], case[2], case[3])
        else:
            check_codec(*case[1])

    return Prepared(strategy, check)


# ==================================================================== scenario_loader

_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def _toml_str(s: str) -> str:
    out = ['"']
    for ch in s:
        if ch == '"':
            out.append('\\"')
        elif ch == "\\":
            out.append("\\\\")
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def _toml_key(k: str) -> str:
    return k if _BARE_KEY.fullmatch(k) else _toml_str(k)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _toml_str(v)
    if isinstance(v, datetime.date | datetime.time):  # datetime is a date
        return v.isoformat()
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"no TOML for {type(v).__name__}")


def toml_dumps(doc: dict[str, Any]) -> str:
    """A TOML document for ``doc``: top-level values first, then one [table] per dict, nesting inline."""
    lines = [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in doc.items() if not isinstance(v, dict)]
    for k, v in doc.items():
        if isinstance(v, dict):
            lines.append(f"[{_toml_key(k)}]")
            lines += [f"{_toml_key(kk)} = {_toml_value(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> Iterator[tuple[Any, ...]]:
    if isinstance(node, dict):
        for k, v in node.items():
            yield (*prefix, k)
            yield from _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield (*prefix, i)
            yield from _paths(v, (*prefix, i))


def _get(doc: Any, path: Sequence[Any]) -> Any:
    node = doc
    for p in path:
        node = node[p]
    return node


def _parent(doc: Any, path: tuple[Any, ...]) -> Any:
    return _get(doc, path[:-1])


def _prepare_scenario(work: Path) -> Prepared:
    import tomllib

    from hypothesis import note
    from hypothesis import strategies as st

    from bus.schema import ConfigError
    from tools.scenario import MODES, apply_set, known_sections, load_scenario, resolve

    # The shipped scenarios name ../schedules, ../gains, ../flight_sw/...: the same layout, linked.
    scen_dir = work / "scenarios"
    scen_dir.mkdir(parents=True, exist_ok=True)
    for d in ("schedules", "gains", "flight_sw", "sim_plant"):
        link = work / d
        if not link.exists():
            link.symlink_to(REPO / d, target_is_directory=True)
    bases = [(p.name, tomllib.loads(p.read_text())) for p in sorted((REPO / "scenarios").glob("*.toml"))]
    schedules = [tomllib.loads(p.read_text()) for p in sorted((REPO / "schedules").glob("*.toml"))]
    sections = known_sections()
    section_names = sorted([*sections, "inject"])
    known_keys = sorted({f"{s}.{k}" for s, fields in sections.items() for k in fields})
    odd_paths = ["", ".", "/", "/dev/null", "/nonexistent/x.toml", "..", "a\x00b", str(REPO / "README.md"),
                 str(REPO / ".venv" / "bin" / "python"), "../scenarios", "../schedules/lateral.toml"]
    scalars = st.one_of(
        st.booleans(),
        st.integers(-(1 << 63), (1 << 63) - 1),
        st.sampled_from([0, -1, 1, 2, 3, 100, 1 << 31, (1 << 63) - 1, -(1 << 63), 10**30]),
        st.floats(allow_nan=True, allow_infinity=True),
        st.sampled_from([0.0, -0.0, 0.5, 1e-300, 1e300, 1e308, -1e308, math.inf, -math.inf, math.nan]),
        st.text(max_size=10),
        st.sampled_from(["lockstep", "realtime", "catch_up", "overrun", "lateral_law", "aircraft", *odd_paths]),
        st.dates(),
        st.datetimes(),
        st.times(),
    )
    keys = st.one_of(st.sampled_from(sorted({k.split(".")[1] for k in known_keys})), st.text(min_size=1, max_size=8))
    values = st.recursive(
        scalars, lambda c: st.lists(c, max_size=3) | st.dictionaries(keys, c, max_size=3), max_leaves=6
    )
    set_keys = st.one_of(
        st.sampled_from(known_keys),
        st.sampled_from(section_names),
        st.builds(lambda a, b: f"{a}.{b}", st.sampled_from(section_names), st.text(max_size=6)),
        st.sampled_from(["inject", "inject.0.kind", "aircraft.pilot.0.amplitude", "aircraft.pilot.x", "a..b", ".",
                         "=", "lateral_law.limits.0", "bus.periods_ms.AIR_RATES", "scenario.name.x"]),
        # Through a list: indices in range, out of it, negative, and digits that are not ASCII ("²", "٣").
        st.builds(
            lambda base, i, rest: f"{base}.{i}{rest}",
            st.sampled_from(["aircraft.pilot", "inject", "lateral_law.limits", "attitude_ref.program", "plant.models"]),
            st.one_of(st.integers(-2, 4).map(str), st.sampled_from(["²", "٣", "0x1", " 0"]), st.text(max_size=2)),
            st.one_of(st.just(""), st.sampled_from([".amplitude", ".x", ".0", ".x.y"]), st.text(max_size=4)),
        ),
        st.text(max_size=12),
    )
    set_values = st.one_of(values.map(_toml_value), st.text(max_size=12))
    set_strings = st.one_of(
        st.builds(lambda k, v: f"{k}={v}", set_keys, set_values),
        st.text(max_size=20),
    )

    def mutated(draw: st.DrawFn, doc: dict[str, Any], extra_sections: Sequence[str]) -> dict[str, Any]:
        doc = copy.deepcopy(doc)
        for _ in range(draw(st.integers(0, 5))):
            op = draw(st.integers(0, 4))
            paths = list(_paths(doc))
            if op <= 1 and paths:
                path = paths[draw(st.integers(0, len(paths) - 1))]
                parent = _parent(doc, path)
                if op == 0:
                    del parent[path[-1]]
                else:
                    parent[path[-1]] = draw(values)
            elif op == 2:
                tables = [p for p in paths if isinstance(_get(doc, p), dict)]
                where = doc if not tables or draw(st.booleans()) else _get(doc, draw(st.sampled_from(tables)))
                where[draw(keys)] = draw(values)
            elif op == 3:
                name = draw(st.one_of(st.sampled_from(list(extra_sections)), st.text(min_size=1, max_size=8)))
                doc[name] = draw(st.dictionaries(keys, values, max_size=3))
            else:
                ex = doc.setdefault("executive", {})
                if isinstance(ex, dict):
                    ex["schedule"] = draw(st.sampled_from(["@mutated", *odd_paths]))
        return doc

    @st.composite
    def scenario_case(draw: st.DrawFn) -> dict[str, Any]:
        form = draw(st.sampled_from(["toml", "toml", "toml", "raw", "bytes"]))
        case: dict[str, Any] = {"form": form}
        if form == "bytes":
            if draw(st.booleans()):
                _name, doc = draw(st.sampled_from(bases))
                text = toml_dumps(doc).encode()
                pos = draw(st.integers(0, len(text)))
                case["data"] = text[:pos] + draw(st.binary(max_size=16)) + text[pos + draw(st.integers(0, 16)) :]
            else:
                case["data"] = draw(st.binary(max_size=200))
        else:
            _name, doc = draw(st.sampled_from(bases))
            case["doc"] = mutated(draw, doc, section_names)
            if "@mutated" in json.dumps(case["doc"], default=str):
                case["schedule"] = mutated(draw, draw(st.sampled_from(schedules)), ["activity", "x"])
        case["sets"] = draw(st.lists(set_strings, max_size=3))
        case["mode"] = draw(st.sampled_from([None, None, *MODES, "bogus"]))
        case["duration_s"] = draw(
            st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, 1e300, -1.0]))
        )
        case["seed"] = draw(st.one_of(st.none(), st.integers(-(1 << 70), 1 << 70)))
        return case

    scen_path = scen_dir / "fuzz.toml"
    sched_path = work / "schedules_fuzz.toml"

    def named(exc: ConfigError, form: str) -> None:
        msg = str(exc)
        _require(bool(msg), "empty ConfigError message")
        # load_scenario puts the file in front of every message; resolve alone names the [section] (and
        # key), --set errors the assignment; a schedule error names the schedule file (an absolute path).
        names = [str(scen_path), str(sched_path), "--set"] + (["["] if form == "raw" else [])
        file_first = re.match(r"[^\s:]*[./][^\s:]*: ", msg) is not None  # "schedules/x.toml: ..." (display_path)
        _require(any(n in msg for n in names) or file_first, f"ConfigError names no file or key: {msg!r}")

    def resolved_ok(r: dict[str, Any]) -> None:
        run = r["run"]
        _require(run["mode"] in MODES, f"run.mode {run['mode']!r}")
        _require(isinstance(run["n_ticks"], int) and run["n_ticks"] >= 1, f"run.n_ticks {run['n_ticks']!r}")
        _require(isinstance(run["tick_ns"], int) and run["tick_ns"] > 0, f"run.tick_ns {run['tick_ns']!r}")
        _require(isinstance(run["seed"], int) and run["seed"] >= 0, f"run.seed {run['seed']!r}")
        try:
            json.dumps(r)  # every process reads the resolved scenario as JSON (tools/run.py)
        except (TypeError, ValueError) as exc:
            raise PropertyViolation(f"the resolved scenario is not JSON-able: {exc}") from None

    def check(case: dict[str, Any]) -> None:
        form = case["form"]
        if "schedule" in case:
            sched_path.write_text(toml_dumps(case["schedule"]))
        doc: dict[str, Any] = copy.deepcopy(case.get("doc", {}))  # the case stays as generated (it is reported)
        if doc:
            ex = doc.get("executive")
            if isinstance(ex, dict) and ex.get("schedule") == "@mutated":
                ex["schedule"] = str(sched_path)
        if form == "bytes":
            scen_path.write_bytes(case["data"])
        elif form == "toml":
            scen_path.write_text(toml_dumps(doc))
        note(f"form={form}")
        try:
            if form == "raw":
                raw = copy.deepcopy(doc)
                for s in case["sets"]:
                    apply_set(raw, s)
                resolved_ok(resolve(raw, scen_path))
            else:
                scn = load_scenario(
                    scen_path, case["sets"], mode=case["mode"], duration_s=case["duration_s"], seed=case["seed"]
                )
                resolved_ok(scn.resolved)
        except ConfigError as exc:
            named(exc, form)

    return Prepared(scenario_case(), check)


# ==================================================================== mcap_replay_reader


def record_seed_log(out: Path, duration_s: float = 1.0) -> Path:
    """A short lockstep lateral run, recorded as a user would (``fswemu run``); returns its run.mcap."""
    r = subprocess.run(
        [sys.executable, "-m", "tools.cli", "run", str(REPO / "scenarios" / "lateral.toml"), "--out", str(out),
         "--duration", str(duration_s), "-q"],
        cwd=REPO, capture_output=True, text=True, timeout=300, start_new_session=True,
    )
    if r.returncode != 0:
        raise RuntimeError(f"fswemu run for the seed log failed ({r.returncode}): {r.stderr.strip()[-500:]}")
    return out / "run.mcap"


def _memo_catalogue(load: Callable[..., Any]) -> Callable[..., Any]:
    """load_catalogue memoised by the DBC's bytes and the overrides: the same input gives the same catalogue.

    The cantools parse costs ~20 ms, more than every other step of opening a log together; replay
    loads the DBC attached to each log, so the key is the content (and the name its errors carry).
    """
    memo: dict[tuple[bytes, str, str, str], Any] = {}

    @functools.wraps(load)
    def wrapper(
        path: Any = None, *, period_overrides_ms: Any = None, offsets_ms: Any = None, text: bytes | None = None
    ) -> Any:
        if text is None:
            text = Path(path).read_bytes() if path is not None else b"default"
        key = (text, str(path), repr(period_overrides_ms), repr(offsets_ms))
        if key not in memo:
            try:
                memo[key] = load(
                    path,
                    period_overrides_ms=period_overrides_ms,
                    offsets_ms=offsets_ms,
                    text=None if text == b"default" else text,
                )
            except Exception as exc:
                memo[key] = exc
        hit = memo[key]
        if isinstance(hit, Exception):
            raise type(hit)(*hit.args)
        return hit

    return wrapper


def _prepare_mcap(work: Path) -> Prepared:
    from unittest import mock

    from hypothesis import strategies as st

    import tools.flightfiles
    from tools.replay import ReplayError, load_recorded
    from tools.review import ReviewError
    from tools.review import load as review_load
    from tools.runlog._scan import Scanner
    from tools.runlog.reader import (
        CorruptLogError,
        NotMcapError,
        iter_messages,
        iter_topic_data,
        read_attachments,
        read_metadata,
        read_summary,
    )
    from tools.runlog.salvage import SalvageError, salvage

    seed_log = env_seed_log()
    if seed_log is None:
        seed_log = record_seed_log(work / "seed")
    original = seed_log.read_bytes()
    with open(seed_log, "rb") as f:
        scanner = Scanner(f, len(original), materialize=False)
        boundaries = sorted({0, 8, *(getattr(ev, "offset", 8) for ev in scanner), scanner.good_end, len(original)})
    target = work / "mutated.mcap"
    salvaged = work / "salvaged.mcap"
    reader_errors = (NotMcapError, CorruptLogError)
    max_messages = len(original) * 2  # a message record is at least 31 bytes: more than this is a loop

    @st.composite
    def mutation(draw: st.DrawFn) -> tuple[Any, ...]:
        op = draw(st.sampled_from(["flip", "byte", "u64", "truncate", "insert", "duplicate", "delete"]))
        # Half the positions near a record boundary, where opcodes and lengths live.
        near = draw(st.sampled_from(boundaries)) + draw(st.integers(0, 40))
        pos = near if draw(st.booleans()) else draw(st.integers(0, len(original)))
        if op == "flip":
            return op, pos, draw(st.integers(0, 7))
        if op == "byte":
            return op, pos, draw(st.integers(0, 255))
        if op == "u64":
            return op, pos, draw(st.sampled_from([0, 1, 9, 31, 255, 1 << 32, (1 << 63) - 1, (1 << 64) - 1]))
        if op == "truncate":
            return op, pos, 0
        if op == "insert":
            return op, pos, draw(st.binary(min_size=1, max_size=64))
        return op, pos, draw(st.integers(1, 4096)), draw(st.integers(0, len(original)))

    def apply(data: bytearray, m: tuple[Any, ...]) -> bytearray:
        op, pos = m[0], m[1] % (len(data) + 1)
        if op == "flip" and pos < len(data):
            data[pos] ^= 1 << m[2]
        elif op == "byte" and pos < len(data):
            data[pos] = m[2]
        elif op == "u64":
            data[pos : pos + 8] = int(m[2]).to_bytes(8, "little")
        elif op == "truncate":
            del data[pos:]
        elif op == "insert":
            data[pos:pos] = m[2]
        elif op == "duplicate":
            data[m[3] % (len(data) + 1) : m[3] % (len(data) + 1)] = data[pos : pos + m[2]]
        elif op == "delete":
            del data[pos : pos + m[2]]
        return data

    entries = [
        "iter_messages",
        "iter_messages_file_order",
        "iter_topic_data",
        "read_summary",
        "read_attachments",
        "read_metadata",
        "salvage",
        "replay.load_recorded",
        "review.load",
    ]
    strategy = st.tuples(st.sampled_from(entries), st.lists(mutation(), min_size=1, max_size=4))

    def drain(it: Iterator[Any]) -> None:
        for n, _ in enumerate(it):
            _require(n <= max_messages, f"more than {max_messages} messages from a {len(original)}-byte file")

    def check(case: tuple[str, list[tuple[Any, ...]]]) -> None:
        entry, muts = case
        data = bytearray(original)
        for m in muts:
            data = apply(data, m)
        _require(len(data) <= 2 * len(original) + 4096 * 4 + 64 * 4, "mutations exceeded their size bound")
        target.write_bytes(data)
        path = str(target)
        try:
            if entry == "iter_messages":
                drain(iter_messages(target))
            elif entry == "iter_messages_file_order":
                drain(iter_messages(target, log_time_order=False))
            elif entry == "iter_topic_data":
                drain(iter_topic_data(target, ["/can/frames", "/fsw/timing", "/plant/aircraft/truth"]))
            elif entry == "read_summary":
                read_summary(target)
            elif entry == "read_attachments":
                read_attachments(target)
            elif entry == "read_metadata":
                read_metadata(target)
            elif entry == "salvage":
                try:
                    salvage(target, salvaged)
                except SalvageError:
                    return
                drain(iter_messages(salvaged))  # what salvage writes must itself read back
            elif entry == "replay.load_recorded":
                try:
                    load_recorded(target)
                except ReplayError as exc:
                    _require(path in str(exc), f"ReplayError does not name the file: {exc}")
            else:
                try:
                    review_load(target)
                except ReviewError as exc:
                    _require(path in str(exc), f"ReviewError does not name the file: {exc}")
        except reader_errors as exc:
            # The readers' own errors are clean for the readers; the tools must turn them into theirs.
            tool = entry.startswith(("replay.", "review.", "salvage"))
            _require(not tool, f"{entry} let {type(exc).__name__} out: {exc}")

    def context() -> contextlib.AbstractContextManager[Any]:
        return mock.patch.object(tools.flightfiles, "load_catalogue", _memo_catalogue(tools.flightfiles.load_catalogue))

    return Prepared(strategy, check, context)


# ==================================================================== mavlink_command_handler


def _prepare_mavlink(work: Path) -> Prepared:
    """The uplink handler (flight_sw/mavlink/commands.py): bytes of a datagram, or decoded messages, in."""
    from hypothesis import strategies as st

    try:
        from pymavlink.dialects.v20 import common

        from bus.faults import MAV_CMD_INJECT_FAULT, parse_fault
        from flight_sw.mavlink import commands
    except ImportError as exc:
        raise TargetSkipped(f"no MAVLink command handler to fuzz ({exc})") from None
    handler_factory = getattr(commands, "example_handler", None)
    if handler_factory is None or not hasattr(commands, "UplinkHandler"):
        raise TargetSkipped("flight_sw/mavlink/commands.py has no UplinkHandler / example_handler")
    probe = handler_factory()
    names = list(probe.ctx.params.names)
    action_types = tuple(getattr(commands, n) for n in ("Reply", "StreamParams", "SetParam", "Note", "Hold",
                                                          "Resume", "Abort", "Inject", "TimesyncReply"))
    sysid, compid = probe.ctx.system_id, probe.ctx.component_id
    encoder = common.MAVLink(None, srcSystem=sysid, srcComponent=compid)  # for the replies' encodability

    floats = st.one_of(
        st.floats(allow_nan=True, allow_infinity=True),
        st.floats(allow_nan=True, allow_infinity=True, width=32),  # what the wire can carry
        st.sampled_from([0.0, -0.0, 0.5, 1.0, 2.0, 3.0, -1.0, 1e38, 3.4e38, -1e300, 1e300, math.nan, math.inf]),
        st.integers(-5, 40).map(float),
    )
    u8 = st.one_of(st.sampled_from([0, sysid, compid, 255]), st.integers(0, 255))
    param_id = st.one_of(st.sampled_from(names).map(str.encode), st.binary(max_size=16), st.just(b""))
    commands_ = st.one_of(
        st.sampled_from([commands.MAV_CMD_DO_PAUSE_CONTINUE, commands.MAV_CMD_DO_FLIGHTTERMINATION,
                         MAV_CMD_INJECT_FAULT, 0, 400, 511]),
        st.integers(0, 0xFFFF),
    )
    fault_params = st.tuples(
        st.one_of(st.integers(0, 20).map(float), floats),  # kind index
        floats,
        floats,
        st.one_of(st.sampled_from([*sorted(probe.ctx.messages_by_id), 1, 2, 0, 5]).map(float), floats),
        floats,
        floats,
        floats,
    )
    messages = st.one_of(
        st.builds(lambda ts, tc, cmd, conf, p: common.MAVLink_command_long_message(ts, tc, cmd, conf, *p),
                  u8, u8, commands_, st.integers(0, 255), st.one_of(fault_params, st.tuples(*[floats] * 7))),
        st.builds(common.MAVLink_param_set_message, u8, u8, param_id, floats, st.integers(0, 255)),
        st.builds(common.MAVLink_param_request_read_message, u8, u8, param_id,
                  st.one_of(st.integers(-1, len(names) + 1), st.integers(-(1 << 15), (1 << 15) - 1))),
        st.builds(common.MAVLink_param_request_list_message, u8, u8),
        st.builds(common.MAVLink_timesync_message, st.integers(-(1 << 63), (1 << 63) - 1),
                  st.integers(-(1 << 63), (1 << 63) - 1)),
        st.builds(common.MAVLink_command_int_message, u8, u8, st.integers(0, 255), st.integers(0, 0xFFFF),
                  st.integers(0, 1), st.integers(0, 1), floats, floats, floats, floats,
                  st.integers(-(1 << 31), (1 << 31) - 1), st.integers(-(1 << 31), (1 << 31) - 1), floats),
        st.builds(common.MAVLink_heartbeat_message, st.integers(0, 255), st.integers(0, 255), st.integers(0, 255),
                  st.integers(0, (1 << 32) - 1), st.integers(0, 255), st.integers(0, 255)),
    )
    # One datagram: a message packed as a ground station would (from a random source), raw bytes, or a
    # packet with a byte changed; or the decoded message handed to handle() as is (fields the wire cannot
    # carry: float64 values, out-of-range ints).
    item = st.one_of(
        st.tuples(st.just("packed"), messages, u8, u8, st.integers(0, 255)),
        st.tuples(st.just("decoded"), messages),
        st.tuples(st.just("bytes"), st.binary(max_size=280)),
        st.tuples(st.just("flipped"), messages, st.integers(0, 1 << 16), st.integers(0, 255)),
    )
    strategy = st.tuples(st.booleans(), st.lists(item, min_size=1, max_size=4))

    def pack(msg: Any, src: int = 255, comp: int = 190, seq: int = 0) -> bytes | None:
        mav = common.MAVLink(None, srcSystem=src, srcComponent=comp)
        mav.seq = seq
        try:
            return bytes(msg.pack(mav))
        except (OverflowError, ValueError, TypeError, AttributeError):  # struct cannot carry these values
            return None

    def check_actions(h: Any, actions: Any, msg: Any | None) -> None:
        _require(isinstance(actions, list), f"handler returned {type(actions).__name__}, not a list")
        params = h.ctx.params
        for a in actions:
            _require(isinstance(a, action_types), f"{a!r} is not an Action")
            if isinstance(a, commands.Note):
                _require(a.name != "uplink_error", f"a well-formed message broke the handler: {a.text}")
                _require(isinstance(a.text, str) and isinstance(a.level, int), f"{a!r}")
            elif isinstance(a, commands.Reply):
                name, args = a.message
                try:
                    getattr(encoder, f"{name.lower()}_encode")(*args).pack(encoder)
                except Exception as exc:  # what the link's sender would hit (a hook error, a lost reply)
                    raise PropertyViolation(f"reply {name}{args!r} does not encode: {exc!r}") from None
            elif isinstance(a, commands.SetParam):
                _require(params.check(a.name, a.value) is None, f"SetParam {a.name} = {a.value!r} not range-checked")
            elif isinstance(a, commands.Hold):
                _require(not h.ctx.realtime, "Hold in a realtime run")
            elif isinstance(a, commands.Abort):
                _require(
                    msg is not None
                    and msg.get_type() == "COMMAND_LONG"
                    and int(msg.command) == commands.MAV_CMD_DO_FLIGHTTERMINATION
                    and msg.param1 > 0.5,
                    f"Abort from {msg}",
                )
            elif isinstance(a, commands.Inject):
                parse_fault(a.fault, "re-parse")  # a fault the handler built must be one the hub takes
            elif isinstance(a, commands.StreamParams):
                _require(all(0 <= i < len(params) for i in a.indices), f"StreamParams {a.indices}")
            # The link performs Hold / Resume by setting the handler's flag.
            if isinstance(a, commands.Hold):
                h.held = True
            elif isinstance(a, commands.Resume):
                h.held = False

    def check(case: tuple[bool, list[tuple[Any, ...]]]) -> None:
        realtime, items = case
        h = handler_factory(realtime=realtime)
        for it in items:
            if it[0] == "decoded":
                check_actions(h, h.handle(it[1]), it[1])
                continue
            if it[0] == "bytes":
                data: bytes | None = it[1]
            else:
                data = pack(it[1], *it[2:5]) if it[0] == "packed" else pack(it[1])
                if data is None:
                    continue
                if it[0] == "flipped":
                    buf = bytearray(data)
                    buf[it[2] % len(buf)] = it[3]
                    data = bytes(buf)
            assert data is not None
            msgs = h.parse(data)
            if it[0] == "packed":
                _require([m.get_type() for m in msgs] == [it[1].get_type()], f"a well-formed packet parsed as {msgs}")
            for m in msgs:
                check_actions(h, h.handle(m), m)
            h2 = handler_factory(realtime=realtime)  # feed() is parse + handle, on bytes alone
            check_actions(h2, h2.feed(data), msgs[0] if len(msgs) == 1 else None)

    @contextlib.contextmanager
    def context() -> Iterator[None]:
        import warnings
        from unittest import mock

        import bus.catalogue

        # example_handler() loads the catalogue each time (~20 ms of cantools): a fresh handler a case.
        memo = _memo_catalogue(bus.catalogue.load_catalogue)
        with mock.patch.object(bus.catalogue, "load_catalogue", memo), warnings.catch_warnings():
            # numpy's "overflow in cast" for float64 fields no datagram can carry: noise, not a finding
            warnings.simplefilter("ignore", RuntimeWarning)
            yield

    return Prepared(strategy, check, context)


# ==================================================================== registry and CLI

TARGETS: dict[str, Target] = {
    t.name: t
    for t in (
        Target("can_decoder", "InputTable.ingest on arbitrary FRAMES packets; every catalogue codec", _prepare_can),
        Target("scenario_loader", "load_scenario / apply_set / resolve on mutated scenarios", _prepare_scenario),
        Target("mcap_replay_reader", "run-log readers, replay/review loading, salvage on mutated logs", _prepare_mcap),
        Target("mavlink_command_handler", "the ground link's command handler", _prepare_mavlink),
    )
}


def main_fuzz(names: Sequence[str], cases: int, seed: int | None, case_timeout_s: float) -> int:
    def progress(text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    if cases < 1:
        print(f"fswemu fuzz: --cases {cases}: must be at least 1", file=sys.stderr)
        return 2
    if not case_timeout_s > 0:
        print(f"fswemu fuzz: --case-timeout {case_timeout_s:g}: must be more than 0 s", file=sys.stderr)
        return 2
    unknown = [n for n in names if n not in TARGETS]
    if unknown:
        print(f"fswemu fuzz: unknown target(s) {', '.join(unknown)}; known: {', '.join(TARGETS)}", file=sys.stderr)
        return 2
    if "mcap_replay_reader" in (names or TARGETS):
        try:  # before any target runs: not after the others' half hour
            env_seed_log()
        except FuzzUsageError as exc:
            print(f"fswemu fuzz: {exc}", file=sys.stderr)
            return 2
    failed = False
    for name in dict.fromkeys(names or TARGETS):  # a target named twice would run twice, the same cases again
        res = run_target(name, cases, seed, progress=progress, case_timeout_s=case_timeout_s)
        print(res.line(), flush=True)
        for i, text in enumerate(res.failures, 1):
            print(f"  failure {i}:\n" + "\n".join("    " + ln for ln in text.splitlines()), flush=True)
        failed = failed or not res.ok
    return 1 if failed else 0


def add_parser(sub: Any) -> None:
    """``fswemu fuzz``: registered by tools/cli.py."""
    fz = sub.add_parser(
        "fuzz",
        help="property-based fuzzing of the CAN decoder, scenario loader, log readers, MAVLink handler",
        description="Run each target for N generated cases (hypothesis); exit 1 if any property fails. "
        "Targets: " + "; ".join(f"{t.name}: {t.summary}" for t in TARGETS.values()),
    )
    fz.add_argument("targets", nargs="*", metavar="TARGET", help=f"default: all ({', '.join(TARGETS)})")
    fz.add_argument("--cases", type=int, default=DEFAULT_CASES, help=f"cases per target (default {DEFAULT_CASES})")
    fz.add_argument("--seed", type=int, default=None, help="seed (default: random, printed)")
    fz.add_argument(
        "--case-timeout", type=float, default=DEFAULT_CASE_TIMEOUT_S, metavar="S",
        help=f"a case running longer is a failure (a hang; default {DEFAULT_CASE_TIMEOUT_S:g} s)",
    )
    fz.set_defaults(fn=lambda a: main_fuzz(a.targets, a.cases, a.seed, a.case_timeout))
