"""The message catalogue: one DBC file, from which every codec, period and bus figure comes.

The DBC is parsed once with cantools (the field's reference parser). Hot-path encode/decode
does not go through cantools: for every message a small pair of Python functions is generated
from the DBC (shifts and masks on one integer), which costs about a tenth of cantools' per-call
overhead. ``tests/test_catalogue.py`` checks the generated codec against cantools bit for bit.

Values cross the codec as tuples in the DBC's signal order; the integer (raw) domain is
clamped to each signal's bit width, which is what a real sensor interface does with an
out-of-range reading.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cantools
import cantools.database

DEFAULT_DBC = Path(__file__).with_name("catalogue.dbc")


@functools.cache
def builtin_handshake_ids() -> frozenset[int]:
    """The built-in catalogue's CAN IDs of the lockstep handshake (SYNC, FRAME_DONE): what a hub started
    without --handshake-ids keeps bus faults off (``fswemu hub``; a run with its own DBC says its own)."""
    from bus.faults import HANDSHAKE_MESSAGES

    cat = load_catalogue()
    return frozenset(cat.message(m).frame_id for m in HANDSHAKE_MESSAGES)

Encoder = Callable[[Sequence[float]], bytes]
CounterEncoder = Callable[[Sequence[float], int], bytes]
Decoder = Callable[[bytes], tuple[float, ...]]


class CatalogueError(ValueError):
    """The DBC file, or a reference into it, is not valid. The message names the file and item."""


@dataclass(frozen=True)
class SignalSpec:
    name: str
    start: int
    length: int
    signed: bool
    scale: float
    offset: float
    minimum: float | None
    maximum: float | None
    unit: str
    is_integer: bool  # scale 1, offset 0: decoded as int

    @property
    def raw_min(self) -> int:
        return -(1 << (self.length - 1)) if self.signed else 0

    @property
    def raw_max(self) -> int:
        return (1 << (self.length - 1)) - 1 if self.signed else (1 << self.length) - 1


@dataclass(frozen=True)
class MessageSpec:
    """One catalogue message with its generated codec."""

    name: str
    frame_id: int
    is_extended: bool
    is_fd: bool
    length: int
    senders: tuple[str, ...]
    receivers: tuple[str, ...]
    signals: tuple[SignalSpec, ...]
    period_ns: int  # 0: event-driven (no cycle time in the DBC)
    per_tick: bool  # sent once every lockstep tick whatever the tick rate (SYNC, FRAME_DONE)
    deadline_ns: int  # 0: deadline = period
    comment: str
    encode: Encoder = field(repr=False, compare=False)
    decode: Decoder = field(repr=False, compare=False)
    # encode_c(values without 'counter', counter): what a sender uses; the rolling counter is the
    # transport's business, not the application's.
    encode_c: CounterEncoder = field(repr=False, compare=False)
    offset_ns: int = 0  # released at offset + n period (so that a tick's traffic fits in the tick)

    def due(self, t_ns: int) -> bool:
        """A periodic message is sent at t_ns (per-tick messages: every tick; event-driven: never)."""
        return self.per_tick or (self.period_ns > 0 and (t_ns - self.offset_ns) % self.period_ns == 0)

    @property
    def signal_names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.signals)

    def index(self, signal: str) -> int:
        for i, s in enumerate(self.signals):
            if s.name == signal:
                return i
        raise CatalogueError(f"message {self.name} has no signal {signal!r}; it has {self.signal_names}")

    @property
    def counter_index(self) -> int | None:
        names = self.signal_names
        return names.index("counter") if "counter" in names else None

    def encode_dict(self, values: dict[str, float]) -> bytes:
        """Encode from a name->value mapping; missing signals are 0 (tools and tests, not the hot path)."""
        return self.encode(tuple(values.get(s.name, 0.0) for s in self.signals))

    def decode_dict(self, data: bytes) -> dict[str, float]:
        return dict(zip(self.signal_names, self.decode(data), strict=True))


@dataclass(frozen=True)
class Catalogue:
    path: Path
    text: bytes
    messages: tuple[MessageSpec, ...]
    nodes: tuple[str, ...]
    by_name: dict[str, MessageSpec] = field(repr=False, compare=False)
    by_key: dict[tuple[int, bool], MessageSpec] = field(repr=False, compare=False)

    def message(self, name: str) -> MessageSpec:
        try:
            return self.by_name[name]
        except KeyError:
            raise CatalogueError(
                f"{self.path.name}: no message {name!r} (known: {', '.join(sorted(self.by_name))})"
            ) from None

    def signal(self, qualified: str) -> tuple[MessageSpec, int]:
        """Resolve 'MESSAGE.signal' to (message, index in the message's value tuple)."""
        msg_name, sep, sig_name = qualified.partition(".")
        if not sep:
            raise CatalogueError(f"signal reference {qualified!r} must be 'MESSAGE.signal'")
        msg = self.message(msg_name)
        return msg, msg.index(sig_name)

    def lookup(self, frame_id: int, extended: bool) -> MessageSpec | None:
        return self.by_key.get((frame_id, extended))

    def sent_by(self, node: str) -> tuple[MessageSpec, ...]:
        return tuple(m for m in self.messages if node in m.senders)


def _attr(message: Any, name: str, default: int = 0) -> int:
    attrs = message.dbc.attributes if message.dbc is not None else {}
    a = attrs.get(name)
    return int(a.value) if a is not None else default


def _generate_codec(name: str, length: int, signals: Sequence[SignalSpec]) -> tuple[Encoder, Decoder, CounterEncoder]:
    """Generate the encode/decode pair as Python source, compiled once at load.

    All catalogue signals are little-endian (Intel), so a frame is one little-endian integer and
    every signal is a shift and a mask. Scaling uses the same arithmetic as cantools
    (raw = round((v - offset) / scale); v = raw * scale + offset) so both agree bit for bit.
    """

    def encoder(fname: str, with_counter: bool) -> list[str]:
        lines = [f"def {fname}(v, c=0):" if with_counter else f"def {fname}(v):"]
        parts = []
        j = 0  # index into v: with_counter skips the counter signal
        for i, s in enumerate(signals):
            mask = (1 << s.length) - 1
            if with_counter and s.name == "counter":
                lines.append(f"    x{i} = c & {mask:#x}")
            else:
                # Clamp before rounding (same result for finite values, and +-inf clamps too);
                # NaN cannot be represented and raises ValueError, which senders report.
                if s.is_integer:
                    lines.append(f"    f{i} = v[{j}]")
                elif s.offset == 0:
                    lines.append(f"    f{i} = v[{j}] / {s.scale!r}")
                else:
                    lines.append(f"    f{i} = (v[{j}] - {s.offset!r}) / {s.scale!r}")
                lines.append(f"    if f{i} >= {s.raw_max}: x{i} = {s.raw_max}")
                lines.append(f"    elif f{i} <= {s.raw_min}: x{i} = {s.raw_min}")
                lines.append(f"    else: x{i} = round(f{i})")
                j += 1
            term = f"(x{i} & {mask:#x})" if s.signed else f"x{i}"
            parts.append(f"({term} << {s.start})" if s.start else term)
        lines.append(f"    return ({' | '.join(parts) or '0'}).to_bytes({length}, 'little')")
        return lines

    enc_lines = [*encoder("encode", False), "", *encoder("encode_c", True)]

    dec_lines = ["def decode(d):", "    x = int.from_bytes(d, 'little')"]
    outs = []
    for i, s in enumerate(signals):
        mask = (1 << s.length) - 1
        src = f"(x >> {s.start}) & {mask:#x}" if s.start else f"x & {mask:#x}"
        dec_lines.append(f"    r{i} = {src}")
        if s.signed:
            sign = 1 << (s.length - 1)
            dec_lines.append(f"    if r{i} & {sign:#x}: r{i} -= {1 << s.length:#x}")
        if s.is_integer:
            outs.append(f"r{i}")
        elif s.offset == 0:
            outs.append(f"r{i} * {s.scale!r}")
        else:
            outs.append(f"r{i} * {s.scale!r} + {s.offset!r}")
    dec_lines.append(f"    return ({', '.join(outs)}{',' if len(outs) == 1 else ''})")

    namespace: dict[str, Any] = {}
    source = "\n".join(enc_lines) + "\n\n" + "\n".join(dec_lines) + "\n"
    exec(compile(source, f"<codec {name}>", "exec"), namespace)
    return namespace["encode"], namespace["decode"], namespace["encode_c"]


def load_catalogue(
    path: Path | str | None = None,
    *,
    period_overrides_ms: dict[str, float] | None = None,
    offsets_ms: dict[str, float] | None = None,
    text: bytes | None = None,
) -> Catalogue:
    """Load and validate the DBC. ``period_overrides_ms`` replaces cycle times, ``offsets_ms`` sets release
    offsets within the period (scenario ``[bus]``; DBC attribute GenMsgStartDelayTime otherwise).

    ``text``: the DBC's content, already read (a log's attachment); ``path`` then only names it in errors."""
    p = Path(path) if path is not None else DEFAULT_DBC
    try:
        if text is None:
            text = p.read_bytes()
        db = cantools.database.load_string(text.decode("utf-8"), database_format="dbc", strict=True)
    except FileNotFoundError:
        raise CatalogueError(f"{p}: catalogue file not found") from None
    except Exception as exc:  # cantools raises many types; the user needs the file and the reason
        raise CatalogueError(f"{p}: not a valid DBC catalogue: {exc}") from None
    if not isinstance(db, cantools.database.can.Database):
        raise CatalogueError(f"{p}: not a CAN database")
    overrides = dict(period_overrides_ms or {})
    offsets = dict(offsets_ms or {})
    messages: list[MessageSpec] = []
    for m in db.messages:
        sigs: list[SignalSpec] = []
        for s in m.signals:
            if s.byte_order != "little_endian":
                raise CatalogueError(f"{p.name}: {m.name}.{s.name}: only little-endian (Intel) signals are supported")
            if s.is_float:
                raise CatalogueError(
                    f"{p.name}: {m.name}.{s.name}: float signals are not supported; use scaled integers"
                )
            if s.is_multiplexer or s.multiplexer_ids:
                raise CatalogueError(f"{p.name}: {m.name}.{s.name}: multiplexed signals are not supported")
            scale, offset = float(s.scale), float(s.offset)
            sigs.append(
                SignalSpec(
                    name=s.name,
                    start=s.start,
                    length=s.length,
                    signed=s.is_signed,
                    scale=scale,
                    offset=offset,
                    minimum=s.minimum,
                    maximum=s.maximum,
                    unit=s.unit or "",
                    is_integer=(scale == 1.0 and offset == 0.0),
                )
            )
        # a value from the scenario is named as the scenario's key, one from the DBC as the DBC's message
        period_ms = overrides.pop(m.name, None)
        where = f"[bus] periods_ms.{m.name}" if period_ms is not None else f"{p.name}: {m.name}"
        if period_ms is None:
            period_ms = float(m.cycle_time or 0)
        if period_ms < 0 or not math.isfinite(period_ms):
            raise CatalogueError(f"{where}: period {period_ms} ms is not valid")
        if period_ms > 0 and round(period_ms * 1e6) == 0:
            # simulation time is integer ns: a period of 0 ns is "event-driven", and the message would never go out
            raise CatalogueError(f"{where}: period {period_ms:g} ms is below 1 ns (0 ms: event-driven)")
        offset_ms = offsets.pop(m.name, None)
        where = f"[bus] offsets_ms.{m.name} = {offset_ms:g}" if offset_ms is not None else f"{p.name}: {m.name}"
        if offset_ms is None:
            offset_ms = float(_attr(m, "GenMsgStartDelayTime"))
        if not (math.isfinite(offset_ms) and offset_ms >= 0 and (offset_ms == 0 or offset_ms < period_ms)):
            raise CatalogueError(
                f"{where}: offset {offset_ms:g} ms must be >= 0 and less than the period ({period_ms:g} ms)"
            )
        enc, dec, enc_c = _generate_codec(m.name, m.length, sigs)
        messages.append(
            MessageSpec(
                name=m.name,
                frame_id=m.frame_id,
                is_extended=m.is_extended_frame,
                is_fd=m.is_fd,
                length=m.length,
                senders=tuple(m.senders),
                receivers=tuple(sorted({r for s in m.signals for r in s.receivers})),
                signals=tuple(sigs),
                period_ns=round(period_ms * 1e6),
                per_tick=bool(_attr(m, "FswemuPerTick")),
                deadline_ns=_attr(m, "FswemuDeadlineUs") * 1000,
                comment=str(m.comment or ""),
                offset_ns=round(offset_ms * 1e6),
                encode=enc,
                decode=dec,
                encode_c=enc_c,
            )
        )
    if overrides:
        raise CatalogueError(f"[bus] periods_ms: no message {', '.join(sorted(overrides))} in {p.name}")
    if offsets:
        raise CatalogueError(f"[bus] offsets_ms: no message {', '.join(sorted(offsets))} in {p.name}")
    by_name = {spec.name: spec for spec in messages}
    by_key: dict[tuple[int, bool], MessageSpec] = {}
    for spec in messages:
        key = (spec.frame_id, spec.is_extended)
        if key in by_key:
            raise CatalogueError(f"{p.name}: {spec.name} and {by_key[key].name} share CAN ID {spec.frame_id:#x}")
        by_key[key] = spec
    return Catalogue(
        path=p,
        text=text,
        messages=tuple(messages),
        nodes=tuple(n.name for n in db.nodes),
        by_name=by_name,
        by_key=by_key,
    )
