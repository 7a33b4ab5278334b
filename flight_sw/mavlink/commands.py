"""The uplink handler: what the ground asks, turned into actions (docs/mavlink.md).

Entry points, for the link and for fuzzing:

- ``UplinkHandler.handle(msg) -> list[Action]``: one decoded pymavlink message in, the actions out;
- ``UplinkHandler.feed(data) -> list[Action]``: the same from the bytes of a datagram (any bytes).

The handler touches no socket, no executive and no bus, and never raises: the ground station is outside
the flight software's control. The link performs the actions at a minor-frame boundary (link.py). Its only
state is the hold and end flags (kept by the link), the MAVLink parser's, and the last COMMAND_LONG answered
(a re-sent command, confirmation > 0, gets the same answer and is not done twice).

Handled: PARAM_REQUEST_LIST, PARAM_REQUEST_READ, PARAM_SET (range-checked), COMMAND_LONG with
MAV_CMD_DO_PAUSE_CONTINUE (hold / resume), MAV_CMD_DO_FLIGHTTERMINATION (abort: end the run), MAV_CMD_USER_1
(fault injection, bus/faults.py), TIMESYNC requests. Any other command is answered MAV_RESULT_UNSUPPORTED.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from bus.faults import MAV_CMD_INJECT_FAULT, FaultError, fault_from_command, parse_fault
from flight_sw.apps.mavlink.task import Message
from flight_sw.executive.task import EVENT_DEBUG, EVENT_INFO, EVENT_WARNING
from flight_sw.mavlink.params import ParamTable

# MAVLink common.xml values
MAV_CMD_DO_PAUSE_CONTINUE = 193  # param1: 0 hold, 1 continue
MAV_CMD_DO_FLIGHTTERMINATION = 185  # param1 > 0.5: terminate (here: end the run at the next frame boundary)
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4
MAV_PARAM_TYPE_REAL32 = 9


@dataclass(frozen=True)
class Reply:
    """Send this message to the ground now."""

    message: Message


@dataclass(frozen=True)
class StreamParams:
    """Send PARAM_VALUE for these indices, a few per frame (PARAM_REQUEST_LIST)."""

    indices: tuple[int, ...]


@dataclass(frozen=True)
class SetParam:
    """Apply at this frame boundary (already range-checked), then answer PARAM_VALUE with the new value."""

    name: str
    value: float


@dataclass(frozen=True)
class Note:
    """An event of the flight software (/fsw/events, and STATUSTEXT to the ground)."""

    level: int
    name: str
    text: str


@dataclass(frozen=True)
class Hold:
    """Stop at this frame boundary until Resume (lockstep: simulation time stands still)."""


@dataclass(frozen=True)
class Resume:
    pass


@dataclass(frozen=True)
class Abort:
    """End the run at this frame boundary."""

    why: str


@dataclass(frozen=True)
class Inject:
    """Send this fault to the hub ({"op": "inject", "fault": ...}); then answer COMMAND_ACK for ``command``."""

    fault: dict[str, Any]
    extra: dict[str, Any]  # what the hub needs besides the fault (can_id, extended of a bus fault's message)
    command: int
    target: tuple[int, int]  # the requester (system, component), for the ACK


@dataclass(frozen=True)
class TimesyncReply:
    """Answer a TIMESYNC request: tc1 = simulation time now (ns), ts1 = the request's."""

    ts1: int


Action = Reply | StreamParams | SetParam | Note | Hold | Resume | Abort | Inject | TimesyncReply


@dataclass
class UplinkContext:
    """What the handler knows of the flight software it speaks for."""

    system_id: int
    component_id: int
    params: ParamTable
    realtime: bool
    task_names: tuple[str, ...] = ()
    messages_by_id: Mapping[int, str] = field(default_factory=dict)  # CAN id -> catalogue message
    can_ids: Mapping[str, tuple[int, bool]] = field(default_factory=dict)  # message -> (CAN id, extended)
    signals: Mapping[str, Sequence[str]] = field(default_factory=dict)  # message -> its signals
    nodes_by_id: Mapping[int, str] = field(default_factory=dict)  # bus node id -> name


def param_value(params: ParamTable, name: str) -> Message:
    # Every parameter goes as REAL32 carrying its value (integers are exact up to 2^24): what every ground
    # station reads the same way, whatever its convention for integer types.
    return (
        "PARAM_VALUE",
        (name.encode(), params.value(name), MAV_PARAM_TYPE_REAL32, len(params), params.index[name]),
    )


def _ack(command: int, result: int, src: tuple[int, int]) -> Reply:
    return Reply(("COMMAND_ACK", (command, result, 0, 0, src[0], src[1])))


def decimal32(x: float) -> float:
    """The decimal a ground station meant by a float32 (0.05, not 0.05000000074505806): the shortest one that
    gives the same float32. A duration of 0.05 s then lasts five 10 ms frames, not six."""
    if not math.isfinite(x):
        return x
    import numpy as np

    return float(np.format_float_positional(np.float32(x), unique=True, trim="-"))


def _text(v: Any) -> str:
    if isinstance(v, bytes | bytearray):
        v = bytes(v).decode("ascii", "replace")
    return str(v).split("\x00", 1)[0]


class UplinkHandler:
    def __init__(self, ctx: UplinkContext) -> None:
        self.ctx = ctx
        self.held = False  # set by the link as it performs Hold / Resume
        # set by the link as it performs Abort: the run ends at that boundary, so nothing after it can be in
        # force in any frame (a change then would be logged as applied, and never flown)
        self.ended = False
        self._parser: Any = None
        self._last_key: tuple[Any, ...] | None = None
        self._last_answer: list[Action] = []
        self.bad_packets = 0
        # the undecodable bytes of the last datagram parse() was given, among its good packets or without them
        # (bad CRC, junk, a packet cut short): the link logs them as BAD_DATA, as a wholly bad datagram
        self.bad_data: list[bytes] = []

    # -- bytes in ----------------------------------------------------------------------------------------
    def parse(self, data: bytes) -> list[Any]:
        """The MAVLink messages in a datagram (bad data is counted, kept in ``bad_data`` and dropped)."""
        bad: list[bytes] = []
        self.bad_data = bad
        if self._parser is None:
            from pymavlink.dialects.v20 import common

            self._parser = common.MAVLink(None, self.ctx.system_id, self.ctx.component_id)
            self._parser.robust_parsing = True
        try:
            msgs = self._parser.parse_buffer(bytes(data)) or []
        except Exception:  # pymavlink's parser on hostile bytes: a bad datagram, not a flight-software failure
            self.bad_packets += 1
            self._parser = None  # its state is unknown now: start afresh
            bad.append(bytes(data))
            return []
        out = []
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self.bad_packets += 1
                bad.append(bytes(m.get_msgbuf()))
            else:
                out.append(m)
        if self._parser.buf_len():
            # A datagram holds whole packets: the start of one left unfinished here is not continued by the
            # next datagram, and kept, it swallowed the next one or two (a ground abort lost: tools/fuzz.py).
            self.bad_packets += 1
            bad.append(bytes(self._parser.buf[self._parser.buf_index :]))
            self._parser = None
        return out

    def answered(self, ack: Message) -> None:
        """The link's COMMAND_ACK for the command just handled, when the link decides it (a fault command's
        ACCEPTED or FAILED depends on the bus): what a re-sent copy of that command is answered."""
        self._last_answer = [Reply(ack)]

    def feed(self, data: bytes) -> list[Action]:
        """Every action the messages of ``data`` ask for, in order."""
        out: list[Action] = []
        for m in self.parse(data):
            out.extend(self.handle(m))
        return out

    # -- one message -------------------------------------------------------------------------------------
    def handle(self, msg: Any) -> list[Action]:
        try:
            return self._handle(msg)
        except Exception as exc:  # a message that breaks an assumption here: refuse it, say so, keep flying
            name = getattr(msg, "get_type", lambda: type(msg).__name__)()
            return [Note(EVENT_WARNING, "uplink_error", f"{name}: not handled ({type(exc).__name__}: {exc})")]

    def _for_us(self, msg: Any) -> bool:
        ts = int(getattr(msg, "target_system", 0))
        tc = int(getattr(msg, "target_component", 0))
        return ts in (0, self.ctx.system_id) and tc in (0, self.ctx.component_id)

    def _handle(self, msg: Any) -> list[Action]:
        kind = msg.get_type()
        if kind == "TIMESYNC":
            if int(msg.tc1) == 0:  # a request (a reply to ours has tc1 set: nothing to do)
                return [TimesyncReply(int(msg.ts1))]
            return []
        if kind not in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET", "COMMAND_LONG", "COMMAND_INT"):
            return []  # HEARTBEAT of the ground station and the like
        if not self._for_us(msg):
            return []
        params = self.ctx.params
        if kind == "PARAM_REQUEST_LIST":
            return [StreamParams(tuple(range(len(params))))]
        if kind == "PARAM_REQUEST_READ":
            idx = int(msg.param_index)
            if idx >= 0:
                if idx < len(params):
                    return [Reply(param_value(params, params.names[idx]))]
                return [Note(EVENT_DEBUG, "param_unknown", f"PARAM_REQUEST_READ: no parameter index {idx}")]
            name = _text(msg.param_id)
            if name in params:
                return [Reply(param_value(params, name))]
            return [Note(EVENT_DEBUG, "param_unknown", f"PARAM_REQUEST_READ: no parameter {name!r}")]
        if kind == "PARAM_SET":
            name = _text(msg.param_id)
            value = decimal32(float(msg.param_value))
            if name not in params:
                return [Note(EVENT_WARNING, "param_refused", f"PARAM_SET {name!r}: no such parameter")]
            why = params.check(name, value)
            if why is None and self.ended:
                why = f"{name} not set: the run is ending (ended by the ground)"
            if why is not None:
                # the unchanged value, so that the ground station shows what is in force
                return [Reply(param_value(params, name)), Note(EVENT_WARNING, "param_refused", why)]
            return [SetParam(name, value)]
        src = (int(msg.get_srcSystem()), int(msg.get_srcComponent()))
        if kind == "COMMAND_INT":
            return [_ack(int(msg.command), MAV_RESULT_UNSUPPORTED, src)]
        return self._command(msg, src)

    def _command(self, msg: Any, src: tuple[int, int]) -> list[Action]:
        cmd = int(msg.command)
        p = [decimal32(float(getattr(msg, f"param{i}"))) for i in range(1, 8)]
        key = (cmd, *p)
        if int(msg.confirmation) > 0 and key == self._last_key:
            # a re-sent command (our ACK was lost): answer again, do not do it twice
            return [a for a in self._last_answer if isinstance(a, Reply)] or [_ack(cmd, MAV_RESULT_ACCEPTED, src)]
        out = self._do_command(cmd, p, src)
        self._last_key = key
        self._last_answer = out
        return out

    def _do_command(self, cmd: int, p: list[float], src: tuple[int, int]) -> list[Action]:
        def deny(why: str, name: str = "command_refused") -> list[Action]:
            return [_ack(cmd, MAV_RESULT_DENIED, src), Note(EVENT_WARNING, name, why)]

        if self.ended:
            if cmd == MAV_CMD_DO_FLIGHTTERMINATION and p[0] > 0.5:
                return [_ack(cmd, MAV_RESULT_ACCEPTED, src)]  # what was asked is under way
            return deny(f"COMMAND_LONG {cmd}: the run is ending (ended by the ground)")

        if cmd == MAV_CMD_DO_PAUSE_CONTINUE:
            if p[0] == 0:
                if self.ctx.realtime:
                    return deny("hold refused: a realtime run cannot stop the plant's clock (lockstep runs can)")
                if self.held:
                    return [_ack(cmd, MAV_RESULT_ACCEPTED, src)]
                return [_ack(cmd, MAV_RESULT_ACCEPTED, src), Hold()]
            if p[0] == 1:
                ok: list[Action] = [_ack(cmd, MAV_RESULT_ACCEPTED, src)]
                return [*ok, Resume()] if self.held else ok
            return deny(f"MAV_CMD_DO_PAUSE_CONTINUE: param1 = {p[0]:g} (0 hold, 1 continue)")
        if cmd == MAV_CMD_DO_FLIGHTTERMINATION:
            if not p[0] > 0.5:
                return deny(f"MAV_CMD_DO_FLIGHTTERMINATION: param1 = {p[0]:g}: nothing to do (> 0.5 ends the run)")
            return [_ack(cmd, MAV_RESULT_ACCEPTED, src), Abort("ended by the ground (MAV_CMD_DO_FLIGHTTERMINATION)")]
        if cmd == MAV_CMD_INJECT_FAULT:
            return self._inject(cmd, p, src, deny)
        return [
            _ack(cmd, MAV_RESULT_UNSUPPORTED, src),
            Note(EVENT_DEBUG, "command_unsupported", f"COMMAND_LONG {cmd}: not supported (docs/mavlink.md)"),
        ]

    def _inject(self, cmd: int, p: list[float], src: tuple[int, int], deny: Any) -> list[Action]:
        c = self.ctx
        try:
            if any(not math.isfinite(x) for x in p[:4]):
                raise FaultError("fault command: param1..4 must be finite")
            raw = fault_from_command(p, c.messages_by_id, c.nodes_by_id, list(c.task_names))
            fault = parse_fault(
                raw,
                "MAV_CMD_USER_1",
                messages=list(c.can_ids) or None,
                signals=c.signals or None,
                nodes=list(c.nodes_by_id.values()) or None,
                tasks=list(c.task_names) or None,
            )
        except (FaultError, ValueError, OverflowError) as exc:
            result: list[Action] = deny(f"fault command refused: {exc}")
            return result
        extra: dict[str, Any] = {}
        msg = fault.params.get("message")
        if msg is not None and msg in c.can_ids:
            can_id, ext = c.can_ids[str(msg)]
            extra = {"can_id": can_id, "extended": ext}
        return [
            Inject(raw, extra, cmd, src),
            Note(EVENT_INFO, "fault_commanded", f"ground fault command: {fault.describe()}"),
        ]


def example_handler(realtime: bool = False) -> UplinkHandler:
    """A handler on the real catalogue and a small parameter table, without an executive (tests, fuzzing)."""
    from bus.catalogue import load_catalogue
    from bus.wire import FSW_NODE_ID, PLANT_NODE_ID
    from flight_sw.executive.task import Tunable

    values = {"LAT_LIM_ROLL": 3.0, "ROB_SHAPER": 2.0, "BUD_LATERAL_LAW": 1000.0}

    def tunable(name: str, lo: float, hi: float, integer: bool) -> Tunable:
        def put(v: float) -> None:
            values[name] = v

        return Tunable(lambda: values[name], put, lo, hi, name, integer)

    params = ParamTable(
        {
            "LAT_LIM_ROLL": tunable("LAT_LIM_ROLL", 0.01, 3.2767, False),
            "ROB_SHAPER": tunable("ROB_SHAPER", 0, 3, True),
            "BUD_LATERAL_LAW": tunable("BUD_LATERAL_LAW", 1, 10000, True),
        }
    )
    return UplinkHandler(
        context_for(
            params,
            load_catalogue(),
            ("lateral_law", "housekeeping"),
            {
                FSW_NODE_ID: "fsw",
                PLANT_NODE_ID: "plant",
            },
            realtime=realtime,
        )
    )


def context_for(
    params: ParamTable,
    catalogue: Any,
    task_names: Sequence[str],
    nodes_by_id: Mapping[int, str],
    *,
    realtime: bool,
    system_id: int = 1,
    component_id: int = 1,
) -> UplinkContext:
    """The handler's context from the catalogue, the schedule's tasks and the bus's nodes."""
    msgs = catalogue.messages
    return UplinkContext(
        system_id=system_id,
        component_id=component_id,
        params=params,
        realtime=realtime,
        task_names=tuple(task_names),
        messages_by_id={m.frame_id: m.name for m in msgs},
        can_ids={m.name: (m.frame_id, m.is_extended) for m in msgs},
        signals={m.name: [s.name for s in m.signals if s.name != "counter"] for m in msgs},
        nodes_by_id=dict(nodes_by_id),
    )
