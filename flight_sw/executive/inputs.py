"""The flight software's view of the bus: the last value of every catalogue message, and when it came.

Frames are decoded here and nowhere else. Each frame is checked against the catalogue (known
ID, right length) and its rolling counter (lost or repeated frames); anything wrong is counted
and reported as an event, never raised: a bad frame must not stop the flight software.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from bus.catalogue import Catalogue, MessageSpec
from bus.wire import FLAG_ERROR, FLAG_EXTENDED, FRAME_HEADER, FRAME_HEADER_SIZE, PACKET_HEADER_SIZE, WireError
from flight_sw.executive.counters import Counters
from flight_sw.executive.task import EVENT_ERROR, EVENT_INFO, EVENT_WARNING, Input

# SocketCAN error classes (linux/can/error.h) in an error frame's identifier
CAN_ERR_BUSOFF = 0x40
CAN_ERR_RESTARTED = 0x100

NEVER = -(1 << 62)
_EVENTS_IN_FULL = 5  # per (kind, id): the first few in full, then every 100th, so a babbling node cannot flood
_EVENT_EVERY = 100

EventSink = Callable[[int, str, str, int | None], None]  # level, kind, text, t_ns of the frame


@dataclass(frozen=True)
class InputBinding:
    """A task's declared inputs resolved to table indices, with a gather function made for them.

    ``gather(values, rx_ns, now_ns) -> (values, fresh, all_fresh)`` is generated once per task
    (straight-line code: this runs for every activation), checking each message's age once.
    """

    picks: tuple[tuple[int, int], ...]  # (message index, signal index) per declared input
    ages: tuple[tuple[int, int], ...]  # (message index, max age ns) per declared input
    gather: Callable[[list[tuple[float, ...]], list[int], int], tuple[tuple[float, ...], tuple[bool, ...], bool]]


def _make_gather(
    picks: Sequence[tuple[int, int]], ages: Sequence[tuple[int, int]], owner: str, optional: Sequence[bool] = ()
) -> Any:
    if not picks:
        return lambda _v, _r, _n: ((), (), True)
    msgs: dict[tuple[int, int], int] = {}
    required: set[int] = set()
    for k, (mi, age) in enumerate(ages):
        j = msgs.setdefault((mi, age), len(msgs))
        if not (optional[k] if optional else False):
            required.add(j)
    lines = ["def gather(values, rx, now):"]
    for (mi, age), j in msgs.items():
        lines.append(f"    m{j} = values[{mi}]")
        lines.append(f"    f{j} = now - rx[{mi}] <= {age}")
    vals = ", ".join(f"m{msgs[(mi, age)]}[{si}]" for (mi, si), (_m, age) in zip(picks, ages, strict=True))
    fresh = ", ".join(f"f{msgs[(mi, age)]}" for mi, age in ages)
    every = " and ".join(f"f{j}" for j in sorted(required)) or "True"
    lines.append(f"    return ({vals},), ({fresh},), {every}")
    ns: dict[str, Any] = {}
    exec(compile("\n".join(lines) + "\n", f"<gather {owner}>", "exec"), ns)
    return ns["gather"]


@dataclass(frozen=True)
class MonitorConfig:
    """The input monitors on the plant's sensor messages ([monitor] in a scenario; docs/faults.md).

    A frame a monitor refuses is not taken in: the last good value stays, and when it grows older than
    a task's freshness limit the task's stale-input fallback applies.
    """

    full_scale_invalid: bool = True  # a signal at its raw minimum or maximum: saturated, or not available (NaN)
    range: Mapping[str, tuple[float, float]] = field(default_factory=dict)  # "MSG.signal" -> plausible [lo, hi]
    max_step: Mapping[str, float] = field(default_factory=dict)  # "MSG.signal" -> largest change between frames
    frozen_frames: Mapping[str, int] = field(default_factory=dict)  # "MSG" -> unchanged payloads = stuck
    senders: tuple[str, ...] = ("PLANT",)  # whose messages are monitored


R_INVALID, R_RANGE, R_STEP, R_FROZEN = 1, 2, 3, 4


class MessageMonitor:
    """The checks of one message: full scale, plausibility range, step, frozen payload."""

    __slots__ = (
        "frozen_n",
        "full_scale",
        "last_good",
        "last_payload",
        "limits",
        "mask",
        "names",
        "repeats",
        "steps",
        "suspect",
    )

    def __init__(self, spec: MessageSpec, cfg: MonitorConfig) -> None:
        sigs = spec.signals
        self.names = tuple(s.name for s in sigs)
        # Full scale: both ends of a signed field; only the top of an unsigned one, whose zero is a value
        # (a sensed acceleration in a coast). The sensor's not-available pattern is among them.
        self.full_scale = (
            tuple(
                (i, s.raw_min * s.scale + s.offset if s.signed else -math.inf, s.raw_max * s.scale + s.offset)
                for i, s in enumerate(sigs)
                if s.name != "counter" and not s.is_integer
            )
            if cfg.full_scale_invalid
            else ()
        )
        self.limits = tuple(
            (i, *cfg.range[f"{spec.name}.{s.name}"]) for i, s in enumerate(sigs) if f"{spec.name}.{s.name}" in cfg.range
        )
        self.steps = tuple(
            (i, cfg.max_step[f"{spec.name}.{s.name}"])
            for i, s in enumerate(sigs)
            if f"{spec.name}.{s.name}" in cfg.max_step
        )
        self.frozen_n = int(cfg.frozen_frames.get(spec.name, 0))
        mask = (1 << (8 * spec.length)) - 1
        for s in sigs:
            if s.name == "counter":
                mask &= ~(((1 << s.length) - 1) << s.start)
        self.mask = mask
        self.last_good: tuple[float, ...] | None = None
        self.suspect: tuple[float, ...] | None = None
        self.last_payload = -1
        self.repeats = 0

    @property
    def active(self) -> bool:
        return bool(self.full_scale or self.limits or self.steps or self.frozen_n)

    def check(self, vals: tuple[float, ...], data: bytes) -> tuple[int, str]:
        """(0, '') for a good frame, else (reason, which signal and value)."""
        for i, lo, hi in self.full_scale:
            v = vals[i]
            if v <= lo or v >= hi:
                return R_INVALID, f"{self.names[i]} = {v:g} at full scale (saturated or not available)"
        for i, lo, hi in self.limits:
            v = vals[i]
            if not lo <= v <= hi:
                return R_RANGE, f"{self.names[i]} = {v:g} outside [{lo:g}, {hi:g}]"
        if self.frozen_n:
            payload = int.from_bytes(data, "little") & self.mask
            if payload == self.last_payload:
                self.repeats += 1
                if self.repeats >= self.frozen_n:
                    return R_FROZEN, f"payload unchanged for {self.repeats + 1} frames"
            else:
                self.repeats = 0
                self.last_payload = payload
        last = self.last_good
        if self.steps and last is not None:
            for i, m in self.steps:
                if abs(vals[i] - last[i]) > m:
                    # A real change repeats; a noise spike does not: take two consistent frames as the new level.
                    sus = self.suspect
                    self.suspect = vals
                    if sus is not None and all(abs(vals[j] - sus[j]) <= mj for j, mj in self.steps):
                        break
                    return R_STEP, f"{self.names[i]} jumped {vals[i] - last[i]:+g} (limit {m:g})"
        self.suspect = None
        self.last_good = vals
        return 0, ""


_REJECT = {
    R_INVALID: ("invalid_inputs", "input_invalid"),
    R_RANGE: ("out_of_range_inputs", "input_out_of_range"),
    R_STEP: ("step_rejects", "input_step"),
    R_FROZEN: ("frozen_inputs", "input_frozen"),
}


def counter_steps(prev: int, ctr: int, dt_ns: int, period_ns: int) -> int:
    """How many sends of a message lie from the frame with rolling counter ``prev`` to this one with ``ctr``,
    ``dt_ns`` later: 1 in sequence, n > 1 when n - 1 frames were lost, 0 a repeat.

    The 4-bit counter is the authority, as on a real bus: a step of n is n - 1 frames lost (a lower bound when a
    gap can reach 16 frames), whatever the time gap says, because a sender that paused (a stalled plant, a
    frame the bus held up) did not wrap its counter. Only where the counter says "repeat" does the gap decide:
    the same counter within 8 cycle times is a repeat (a sensor resending its last frame); later, the counter
    wrapped, 16 frames a wrap, so 15 frames dropped in a row do not get the next good frame refused."""
    d = (ctr - prev) & 0xF
    if d or period_ns <= 0 or dt_ns < 8 * period_ns:
        return d
    return 16 * max(1, round(dt_ns / period_ns / 16))


class InputTable:
    def __init__(
        self,
        catalogue: Catalogue,
        counters: Counters,
        on_event: EventSink,
        monitor: MonitorConfig | None = None,
    ) -> None:
        self.catalogue = catalogue
        self.counters = counters
        self.on_event = on_event
        self.messages: tuple[MessageSpec, ...] = catalogue.messages
        self.index = {m.name: i for i, m in enumerate(self.messages)}
        self._by_key: dict[int, int] = {
            (m.frame_id | (1 << 31 if m.is_extended else 0)): i for i, m in enumerate(self.messages)
        }
        n = len(self.messages)
        self.values: list[tuple[float, ...]] = [tuple(0.0 for _ in m.signals) for m in self.messages]
        self.rx_ns: list[int] = [NEVER] * n
        self.rx_count: list[int] = [0] * n
        self._counter_idx: list[int | None] = [m.counter_index for m in self.messages]
        self._lengths: list[int] = [m.length for m in self.messages]
        self._decoders: list[Any] = [m.decode for m in self.messages]
        self._last_counter: list[int] = [-1] * n
        self._counter_ns: list[int] = [NEVER] * n  # queue time of the last frame with a rolling counter (repeats too)
        # The cycle time tells a repeat from a counter that wrapped; none for event-driven messages, nor
        # for per-tick ones (their spacing is the lockstep tick, whatever the DBC says).
        self._periods: list[int] = [0 if m.per_tick else m.period_ns for m in self.messages]
        self._complaints: dict[tuple[str, int], int] = {}
        self.last_seq = 0
        self.frames_since_mark = 0  # good frames taken in since the executive last ran a frame
        cfg = monitor if monitor is not None else MonitorConfig()
        mons = [
            MessageMonitor(m, cfg) if m.name != "SYNC" and any(snd in cfg.senders for snd in m.senders) else None
            for m in self.messages
        ]
        self._monitors: list[MessageMonitor | None] = [m if m is not None and m.active else None for m in mons]

    def bind(self, inputs: Sequence[Input], owner: str) -> InputBinding:
        picks = []
        ages = []
        optional = []
        for inp in inputs:
            msg, sig = self.catalogue.signal(inp.signal)
            mi = self.index[msg.name]
            picks.append((mi, sig))
            ages.append((mi, round(inp.max_age_ms * 1e6)))
            optional.append(inp.optional)
        return InputBinding(tuple(picks), tuple(ages), _make_gather(picks, ages, owner, optional))

    def gather(self, b: InputBinding, now_ns: int) -> tuple[tuple[float, ...], tuple[bool, ...], bool]:
        return b.gather(self.values, self.rx_ns, now_ns)

    def loopback(self, mi: int, data: bytes, t_ns: int) -> None:
        """A frame this node sent and itself consumes: held as if delivered at once (no counter check)."""
        self.values[mi] = self._decoders[mi](data)
        self.rx_ns[mi] = t_ns
        self.rx_count[mi] += 1

    def report(self, kind: str, key: int, text: str, t_ns: int | None = None) -> None:
        """An input problem found outside the table (the lockstep barrier's SYNC checks), rate-limited alike."""
        self._complain(kind, key, text, t_ns)

    def _complain(self, kind: str, key: int, text: str, t_ns: int | None = None) -> None:
        n = self._complaints.get((kind, key), 0) + 1
        self._complaints[(kind, key)] = n
        if n <= _EVENTS_IN_FULL or n % _EVENT_EVERY == 0:
            suffix = f" (occurrence {n})" if n > 1 else ""
            self.on_event(EVENT_WARNING, kind, text + suffix, t_ns)

    def ingest(self, packet: bytes | bytearray | memoryview, on_frame: Callable[[int, int], None] | None = None) -> int:
        """Apply every frame of a FRAMES packet; returns how many frames it held.

        ``on_frame(message_index, t_ns)`` is called after each good frame (the lockstep barrier
        watches for SYNC and the tick's sensor frames through it).
        """
        c = self.counters
        n = len(packet)
        if n < PACKET_HEADER_SIZE:
            c.malformed_frames += 1
            self._complain("malformed_packet", 0, f"packet of {n} bytes is shorter than its header")
            return 0
        count = packet[2] | (packet[3] << 8)
        off = PACKET_HEADER_SIZE
        unpack = FRAME_HEADER.unpack_from
        by_key = self._by_key
        messages = self.messages
        lengths = self._lengths
        decoders = self._decoders
        values = self.values
        rx_ns = self.rx_ns
        rx_count = self.rx_count
        cidx = self._counter_idx
        last_counter = self._last_counter
        counter_ns = self._counter_ns
        periods = self._periods
        monitors = self._monitors
        got = 0
        for _ in range(count):
            if off + FRAME_HEADER_SIZE > n:
                c.malformed_frames += 1
                self._complain("malformed_packet", 1, "packet ends inside a frame header")
                break
            t_ns, tq, seq, can_id, flags, length, sender, _r = unpack(packet, off)
            off += FRAME_HEADER_SIZE
            if off + length > n:
                c.malformed_frames += 1
                self._complain("malformed_packet", 2, f"frame {can_id:#x} claims {length} bytes beyond the packet")
                break
            data = bytes(packet[off : off + length])
            off += length
            got += 1
            c.frames_received += 1
            if seq or not flags & FLAG_ERROR:
                # The controller's own report (bus-off, restarted) is not on the wire and has no bus sequence
                # number (0): it must not move the mark a replay feeds a realtime frame's inputs up to.
                self.last_seq = seq
            if flags & FLAG_ERROR:
                self._error_frame(can_id, sender, t_ns)
                continue
            # an identifier wider than its format allows is no message (bit 31 marks extended keys)
            ext = flags & FLAG_EXTENDED
            mi = None if can_id > (0x1FFFFFFF if ext else 0x7FF) else by_key.get(can_id | (1 << 31) if ext else can_id)
            if mi is None:
                c.malformed_frames += 1
                c.unknown_id_frames += 1
                self._complain(
                    "unknown_id", can_id, f"frame with unknown ID {can_id:#x} from node {sender} ignored", t_ns
                )
                continue
            if length != lengths[mi]:
                m = messages[mi]
                c.malformed_frames += 1
                c.bad_length_frames += 1
                self._complain(
                    "bad_length",
                    can_id,
                    f"{m.name} ({can_id:#x}) with {length} data bytes, expected {m.length}; ignored",
                    t_ns,
                )
                continue
            try:
                vals = decoders[mi](data)
            except Exception as exc:  # a generated decoder cannot fail on right-length data; belt and braces
                c.malformed_frames += 1
                self._complain("undecodable", can_id, f"{messages[mi].name}: {exc}", t_ns)
                continue
            ci = cidx[mi]
            if ci is not None:
                ctr = int(vals[ci])
                prev = last_counter[mi]
                # Gaps in the sender's queue times, not in delivery: a frame the bus held up is late, not lost.
                dt = tq - counter_ns[mi]
                counter_ns[mi] = tq
                if prev >= 0:
                    steps = counter_steps(prev, ctr, dt, periods[mi])
                    if steps == 0:
                        c.duplicate_frames += 1
                        self._complain(
                            "duplicate_frame", can_id, f"{messages[mi].name}: rolling counter repeated ({ctr})", t_ns
                        )
                        continue
                    if steps > 1:
                        c.lost_frames += steps - 1
                        self._complain(
                            "lost_frames",
                            can_id,
                            f"{messages[mi].name}: rolling counter jumped {prev} -> {ctr} "
                            f"after {dt / 1e6:g} ms: {steps - 1} frames lost",
                            t_ns,
                        )
                last_counter[mi] = ctr
            mon = monitors[mi]
            if mon is not None:
                why, text = mon.check(vals, data)
                if why:
                    counter, kind = _REJECT[why]
                    c.input_rejects += 1
                    setattr(c, counter, getattr(c, counter) + 1)
                    text = f"{messages[mi].name}: {text}; frame refused, last good value kept"
                    self._complain(kind, can_id, text, t_ns)
                    if on_frame is not None:
                        on_frame(mi, t_ns)  # it came (the lockstep barrier's business), it just is not believed
                    continue
            values[mi] = vals
            rx_ns[mi] = t_ns
            rx_count[mi] += 1
            if on_frame is not None:
                on_frame(mi, t_ns)
        if off != n and got == count:
            c.malformed_frames += 1
            self._complain("malformed_packet", 3, f"{n - off} trailing bytes after {count} frames")
        self.frames_since_mark += got
        return got


    def _error_frame(self, can_id: int, sender: int, t_ns: int) -> None:
        """An error frame: a protocol error on the wire, or this node's own controller reporting bus-off."""
        c = self.counters
        if can_id & CAN_ERR_BUSOFF:
            c.bus_off_events += 1
            self.on_event(EVENT_ERROR, "bus_off", "CAN controller bus-off: this node's frames are not on the bus", t_ns)
        elif can_id & CAN_ERR_RESTARTED:
            self.on_event(EVENT_INFO, "bus_restarted", "CAN controller restarted after bus-off", t_ns)
        else:
            c.bus_errors += 1
            self._complain("bus_error", can_id, f"error frame on the bus (class {can_id:#x}, from node {sender})", t_ns)


__all__ = ["NEVER", "InputBinding", "InputTable", "WireError", "counter_steps"]
