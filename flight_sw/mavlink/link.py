"""The MAVLink ground link: pymavlink, a non-blocking UDP socket, run between minor frames.

The executive calls ``after_frame(k)`` (its post-frame hook) once frame k's outputs, FRAME_DONE and records
are out, and passes every event to ``on_event`` (its event tap). Here, in the frame's slack and never
inside one:

1. the ``mavlink`` task's messages of this frame (its ``outbox``) are queued;
2. the socket is read (at most ``max_rx_per_frame`` datagrams, every 20 ms of simulation time at most) and
   each uplink message goes through the uplink handler (commands.py); the actions it returns are performed
   now, at this frame boundary: a parameter change is in force from frame k + 1, and so is stamped;
3. queued packets are sent, replies first, then telemetry, STATUSTEXT (one per event) and parameter lists,
   at most ``max_tx_per_frame`` and ``post_frame_budget_us`` of wall time, in one datagram; the rest waits
   for the next frame.
   In realtime the work also stops short of the next frame's wake-up (its spin included), so that the link
   cannot make a frame start late.

Every packet sent or received is handed to the logger (bus/telemetry.py REC_MAVLINK), which writes it to
/mavlink/tx and /mavlink/rx in run.mcap and to run.tlog; every command performed is a REC_UPLINK record
(replay re-applies the parameter changes and an abort from those). A hold (MAV_CMD_DO_PAUSE_CONTINUE,
lockstep only) is served here too: the hook does not return until the ground resumes (or ``hold_max_s``),
so simulation time stands still while the link keeps answering and sends a HEARTBEAT each wall second.
"""

from __future__ import annotations

import contextlib
import errno
import ipaddress
import select
import socket
import struct
import time
from collections import deque
from collections.abc import Callable, Mapping
from typing import Any

from bus.schema import ConfigError
from bus.telemetry import MAV_RX, MAV_TX, REC_UPLINK, TelemetryLink, pack_json, pack_mavlink
from flight_sw.apps.mavlink.task import (
    CUSTOM_MODE_ENDED,
    CUSTOM_MODE_HOLD,
    MAV_STATE_FLIGHT_TERMINATION,
    MAV_STATE_POWEROFF,
    MAV_STATE_STANDBY,
    MavlinkTask,
    Message,
    heartbeat,
    parse_url,
)
from flight_sw.executive.task import EVENT_ERROR, EVENT_INFO, EVENT_WARNING
from flight_sw.mavlink.commands import (
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_FAILED,
    Abort,
    Action,
    Hold,
    Inject,
    Note,
    Reply,
    Resume,
    SetParam,
    StreamParams,
    TimesyncReply,
    UplinkHandler,
    context_for,
    param_value,
)
from flight_sw.mavlink.params import ParamError, ParamTable

STATUSTEXT_LEN = 50  # MAVLink 2 STATUSTEXT.text: char[50]
STATUSTEXT_CHUNKS = 4  # longer event texts are cut after this many chunks
SEVERITY = {1: 7, 2: 6, 3: 4, 4: 3, 5: 2}  # event level (1 debug .. 5 fatal) -> MAV_SEVERITY
# Read the socket at most every 20 ms of simulation time and 1 ms of wall time (lockstep runs 50x real
# time): on this class of VM a system call after an idle period costs ~35 µs, so polling is what the link
# costs in a frame with nothing to send.
POLL_SIM_NS = 20_000_000
POLL_WALL_NS = 1_000_000
DATAGRAM = 1200  # packets of one frame go in one datagram up to this size (one sendto, not one per packet)
QUEUE = 64  # per queue; telemetry drops its oldest, STATUSTEXT counts what it could not take
HIST_BINS = 50_000  # post-frame time histogram: 0.1 µs bins up to 5 ms
# TIMESYNC with common.xml's extension fields target_system, target_component (uint8 each, after tc1, ts1):
# pymavlink 2.4.50's generated dialect predates them, so the reply's payload is packed here. The CRC extra
# covers base fields only (34 either way), and an older parser drops the extra bytes.
TIMESYNC_REPLY = struct.Struct("<qqBB")


def _address(host: str, port: int) -> tuple[int, tuple[Any, ...]]:
    """(family, socket address) of a URL's host: IPv4 first (what ground stations listen on by default),
    IPv6 only for a host without an IPv4 address (``::1``, ``[::1]``)."""
    host = host.removeprefix("[").removesuffix("]")
    err: OSError = socket.gaierror(socket.EAI_NONAME, "Name or service not known")
    for family in (socket.AF_INET, socket.AF_INET6):
        try:
            info = socket.getaddrinfo(host, port, family, socket.SOCK_DGRAM)
        except socket.gaierror as exc:
            err = exc
            continue
        return int(info[0][0]), tuple(info[0][4])
    raise err


def open_socket(url: str) -> tuple[socket.socket, tuple[Any, ...] | None]:
    """The link's non-blocking socket for ``url`` and the address it sends to (udpin: None until a ground
    station has spoken). OSError: the host does not resolve, the address is not this host's, the port is taken."""
    kind, host, port = parse_url(url)
    family, addr = _address(host, port)
    sock = socket.socket(family, socket.SOCK_DGRAM)
    try:
        sock.setblocking(False)  # sending must never wait: a full buffer drops the packet instead
        if kind == "udpin":
            # no SO_REUSEADDR: a port another program holds must fail here, not share its datagrams
            sock.bind(addr)
            return sock, None
        loopback = ipaddress.ip_address(str(addr[0]).split("%")[0]).is_loopback
        if family == socket.AF_INET6:
            sock.bind(("::1" if loopback else "::", 0))
        else:
            sock.bind(("127.0.0.1" if loopback else "0.0.0.0", 0))
        return sock, addr
    except OSError:
        sock.close()
        raise


def url_problem(url: str, exc: OSError) -> str:
    """Why the link cannot open on ``url``, in a user's words."""
    kind, host, port = parse_url(url)
    if isinstance(exc, socket.gaierror):
        return f"cannot resolve the host {host!r} ({exc.strerror or exc})"
    if exc.errno == errno.EADDRINUSE:
        return f"port {port} on {host} is in use (another program listens there: choose another port)"
    if exc.errno == errno.EADDRNOTAVAIL:
        return f"{host} is not an address of this host ({kind} listens on one of its own, e.g. 127.0.0.1 or 0.0.0.0)"
    return f"cannot open the socket ({exc.strerror or exc})"


def check_ground_link(task: object) -> None:
    """Refuse, before any process starts, a ground link that could not open: ConfigError naming the key.

    Resolving the host tells most; only binding tells that a udpin port is taken, so udpin binds it and lets
    it go at once (the flight software binds it again moments later). Without the mavlink task, or with
    [mavlink] enabled = false, there is nothing to check (replay and Monte Carlo never call this)."""
    if not isinstance(task, MavlinkTask) or not task.cfg["enabled"]:
        return
    url = task.cfg["url"]
    try:
        sock, _peer = open_socket(url)
    except OSError as exc:
        raise ConfigError(f"[mavlink] url = {url!r}: {url_problem(url, exc)}") from None
    sock.close()


def text_chunks(text: str) -> list[bytes]:
    """A text as MAVLink 2 STATUSTEXT chunks: at most 50 bytes each, cut between characters (UTF-8)."""
    out: list[bytes] = []
    cur = b""
    for ch in text:
        b = ch.encode()
        if len(cur) + len(b) > STATUSTEXT_LEN:
            out.append(cur)
            cur = b""
            if len(out) == STATUSTEXT_CHUNKS:
                out[-1] = out[-1][: STATUSTEXT_LEN - 3].decode(errors="ignore").encode() + b"..."
                return out
        cur += b
    out.append(cur)
    if len(out) > 1 and len(out[-1]) == STATUSTEXT_LEN:
        out.append(b"")  # the spec's terminator when the last chunk is full
    return out


class _TimesyncReply:
    """A TIMESYNC reply with its extension fields (TIMESYNC_REPLY): packs like an encoder's message."""

    def __init__(self, msg: Any, payload: bytes) -> None:
        self.msg = msg
        self.payload = payload

    def pack(self, mav: Any) -> bytes:
        return bytes(self.msg._pack(mav, self.msg.crc_extra, self.payload))


class MavlinkLink:
    def __init__(
        self,
        ex: Any,
        task: MavlinkTask,
        catalogue: Any,
        *,
        node: Any = None,
        telemetry: TelemetryLink | None = None,
        sim_clock: Callable[[], int] | None = None,
        guard_ns: int = 0,
        nodes_by_id: Mapping[int, str] | None = None,
    ) -> None:
        from pymavlink.dialects.v20 import common

        cfg = task.cfg
        self.ex = ex
        self.task = task
        self.node = node
        self.tel = telemetry if telemetry is not None else ex.telemetry
        self.sim_clock = sim_clock
        self.realtime = sim_clock is not None
        self.guard_ns = guard_ns
        self.mav = common.MAVLink(None, srcSystem=cfg["system_id"], srcComponent=cfg["component_id"])
        self.kind = parse_url(cfg["url"])[0]
        self.url = cfg["url"]
        # udpin: peer is the ground station's address once it has sent MAVLink; udpout: the configured one,
        # for everything (as pymavlink's udpout: a request from another port is answered there too)
        self.sock, self.peer = open_socket(self.url)
        self.params = ParamTable.collect(ex)
        self.handler = UplinkHandler(
            context_for(
                self.params,
                catalogue,
                ex.task_names,
                nodes_by_id or {},
                realtime=self.realtime,
                system_id=cfg["system_id"],
                component_id=cfg["component_id"],
            )
        )
        self.max_tx = int(cfg["max_tx_per_frame"])
        self.max_rx = int(cfg["max_rx_per_frame"])
        self.budget_ns = round(cfg["post_frame_budget_us"] * 1000)
        self.hold_max_s = float(cfg["hold_max_s"])
        self.text_level = int(cfg["statustext_level"])
        # answers, each with the address it goes to: udpin, the ground station that asked (another one may have
        # taken the stream over since); None, the peer's
        self.replies: deque[tuple[Message, Any]] = deque()
        self._stream_to: Any = None  # where the parameter list (PARAM_REQUEST_LIST) goes, as for an answer
        self._dest: Any = None  # where the message _next_message just gave goes (None: the peer)
        self._out_to: Any = None  # where the datagram being filled goes
        self.telemetry_q: deque[Message] = deque(maxlen=QUEUE)
        self.text_q: deque[tuple[int, str]] = deque()
        self.param_stream: deque[int] = deque()
        self._chunks: deque[Message] = deque()
        self._text_id = 0
        self._encoders: dict[str, Any] = {}
        self._next_poll = 0
        self._next_poll_sim = 0
        self._out = bytearray()  # the datagram being filled
        self._out_packets: list[bytes] = []
        self._now = 0
        self._k = -1
        self._hold_pending = False
        self._aborted = False
        self.stats: dict[str, int] = dict.fromkeys(
            (
                "tx_packets",
                "tx_datagrams",
                "tx_bytes",
                "rx_packets",
                "rx_bad",
                "send_errors",
                "telemetry_dropped",
                "statustext_dropped",
                "deferred_frames",
                "commands",
                "param_sets",
                "param_refusals",
                "hook_errors",
            ),
            0,
        )
        self._hist = [0] * (HIST_BINS + 1)
        self._post_max_ns = 0
        self._post_sum_ns = 0
        self._post_calls = 0
        self._held_ns = 0
        self._warm_up()
        ex.post_frame = self.after_frame
        ex.event_tap = self.on_event

    def _warm_up(self) -> None:
        """Encode (without sending) and parse one of each message once: the first use of each in pymavlink
        costs a hundred µs or more (lazy imports, struct caches), which must not fall after a frame."""
        from flight_sw.mavlink.commands import decimal32

        probe = [
            heartbeat(self.task.mav_type, MAV_STATE_STANDBY, CUSTOM_MODE_HOLD),
            ("SYS_STATUS", (0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)),
            ("ATTITUDE", (0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)),
            ("LOCAL_POSITION_NED", (0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)),
            ("NAMED_VALUE_FLOAT", (0, b"x", 0.0)),
            ("SYSTEM_TIME", (0, 0)),
            ("TIMESYNC", (0, 0)),
            ("STATUSTEXT", (6, b"x", 0, 0)),
            ("COMMAND_ACK", (0, 0, 0, 0, 0, 0)),
        ]
        if len(self.params):
            probe.append(param_value(self.params, self.params.names[0]))
        warm = type(self.mav)(None, srcSystem=255, srcComponent=190)  # a scratch encoder: no sequence numbers used
        for name, args in probe:
            getattr(warm, f"{name.lower()}_encode")(*args).pack(warm)
            self._encoders.setdefault(name, getattr(self.mav, f"{name.lower()}_encode"))
        self._encoders["TIMESYNC_REPLY"] = self._timesync_reply
        self._timesync_reply(0, 0, 255, 190).pack(warm)
        self.handler.parse(bytes(warm.param_request_list_encode(0, 0).pack(warm)))
        decimal32(0.5)
        text_chunks("µ")

    # -- executive hooks -----------------------------------------------------------------------------------
    def on_event(self, level: int, name: str, text: str, _t_ns: int, _task: str) -> None:
        """Every event of the executive, as it is logged: queued for STATUSTEXT (never sent from here)."""
        if level < self.text_level:
            return
        if len(self.text_q) >= QUEUE:
            self.stats["statustext_dropped"] += 1
            return
        self.text_q.append((level, f"{name}: {text}"))

    def after_frame(self, k: int) -> None:
        t0 = time.perf_counter_ns()
        try:
            self._after_frame(k, t0)
        except Exception as exc:  # the link must never take the flight software down
            self.stats["hook_errors"] += 1
            if self.stats["hook_errors"] <= 3:
                self.ex.event(EVENT_ERROR, "mavlink_error", f"ground link: {type(exc).__name__}: {exc}", task="mavlink")
        # the link's own cost after a frame (a hold's wall time is the ground's, not the link's)
        dt = time.perf_counter_ns() - t0 - self._held_ns
        self._held_ns = 0
        self._post_calls += 1
        self._post_sum_ns += dt
        if dt > self._post_max_ns:
            self._post_max_ns = dt
        self._hist[min(dt // 100, HIST_BINS)] += 1

    def _after_frame(self, k: int, t0: int) -> None:
        ex = self.ex
        period = ex.period_ns
        ob = self.task.outbox
        if ob:
            self.task.outbox = []
            q = self.telemetry_q
            for m in ob:
                if len(q) == QUEUE:
                    self.stats["telemetry_dropped"] += 1  # the deque drops the oldest
                q.append(m)
        if self.realtime:
            assert self.sim_clock is not None
            now = self.sim_clock()
            slack = (k + 1) * period - now - self.guard_ns
            if slack <= 0:
                self.stats["deferred_frames"] += 1  # no time before the next frame: all of it waits
                return
            deadline = t0 + min(self.budget_ns, slack)
        else:
            now = max(ex.cpu_free_ns, k * period)
            deadline = t0 + self.budget_ns
        self._now = now
        self._k = k
        if t0 >= self._next_poll and now >= self._next_poll_sim:
            self._next_poll = t0 + POLL_WALL_NS
            self._next_poll_sim = now + POLL_SIM_NS
            self._receive(k, self.max_rx)
        if self.replies or self.telemetry_q or self.text_q or self.param_stream or self._chunks:
            self._send(deadline, self.max_tx)
        if self._hold_pending:
            self._hold(k)
        if self._aborted:
            self._send(time.perf_counter_ns() + 50_000_000, QUEUE)  # the ACK goes out before the run ends

    # -- receiving -------------------------------------------------------------------------------------------
    def _receive(self, k: int, max_n: int) -> None:
        for _ in range(max_n):
            try:
                data, addr = self.sock.recvfrom(65536)
            except BlockingIOError:
                return
            except OSError:
                return  # e.g. an ICMP error reported on the socket: nothing to read this time
            msgs = self.handler.parse(data)
            if not msgs:
                self.stats["rx_bad"] += 1
                self._record(MAV_RX, bytes(data))
                continue
            for junk in self.handler.bad_data:  # bad bytes beside good packets: logged (and counted) too
                self.stats["rx_bad"] += 1
                self._record(MAV_RX, junk)
            reply_to = None
            if self.kind == "udpin":
                # only a ground station takes the stream over: stray bytes to the port must not divert it
                self.peer = reply_to = addr
            for m in msgs:
                self.stats["rx_packets"] += 1
                self._record(MAV_RX, bytes(m.get_msgbuf()))
                src = (int(m.get_srcSystem()), int(m.get_srcComponent()))
                for action in self.handler.handle(m):
                    self._perform(action, k, src, reply_to)

    def _perform(self, a: Action, k: int, src: tuple[int, int] = (0, 0), reply_to: Any = None) -> None:
        ex = self.ex
        frame = k + 1  # the first frame that sees it
        t_apply = frame * ex.period_ns
        if isinstance(a, Reply):
            self.replies.append((a.message, reply_to))
        elif isinstance(a, StreamParams):
            self.param_stream = deque(a.indices)  # a new request restarts the list
            self._stream_to = reply_to
        elif isinstance(a, SetParam):
            self._set_param(a, frame, t_apply, reply_to)
        elif isinstance(a, Note):
            ex.event(a.level, a.name, a.text, t_ns=t_apply, task="mavlink")
            if a.name in ("param_refused",):
                self.stats["param_refusals"] += 1
        elif isinstance(a, TimesyncReply):
            now = self.sim_clock() if self.sim_clock is not None else self._now
            self.replies.append((("TIMESYNC_REPLY", (now, a.ts1, *src)), reply_to))  # addressed to the requester
        elif isinstance(a, Hold):
            self.stats["commands"] += 1
            self.handler.held = True
            self._hold_pending = True
            self._uplink(frame, t_apply, {"action": "hold"})
            ex.event(
                EVENT_WARNING,
                "ground_hold",
                f"held by the ground before frame {frame}: simulation time stands still until resumed",
                t_ns=t_apply,
                task="mavlink",
            )
        elif isinstance(a, Resume):
            self.stats["commands"] += 1
            self.handler.held = False
            self._uplink(frame, t_apply, {"action": "resume"})
            ex.event(
                EVENT_INFO, "ground_resume", f"resumed by the ground at frame {frame}", t_ns=t_apply, task="mavlink"
            )
        elif isinstance(a, Abort):
            self.stats["commands"] += 1
            why = f"{a.why} at frame {frame} (t = {t_apply / 1e9:.3f} s)"
            self._uplink(frame, t_apply, {"action": "abort", "text": why})
            ex.event(EVENT_WARNING, "ground_abort", why, t_ns=t_apply, task="mavlink")
            ex.request_stop(why)
            self.handler.held = False
            self.handler.ended = True
            self._aborted = True
        elif isinstance(a, Inject):
            self.stats["commands"] += 1
            result = MAV_RESULT_ACCEPTED
            try:
                if self.node is None:
                    raise OSError("no bus")
                self.node.control("inject", fault=a.fault, id="mavlink", **a.extra)
            except OSError as exc:
                result = MAV_RESULT_FAILED
                ex.event(EVENT_ERROR, "command_failed", f"fault command not sent: {exc}", t_ns=t_apply, task="mavlink")
            else:
                self._uplink(frame, t_apply, {"action": "inject", "fault": a.fault})
            ack: Message = ("COMMAND_ACK", (a.command, result, 0, 0, a.target[0], a.target[1]))
            self.handler.answered(ack)  # a re-sent copy (our ACK lost) is told the same, FAILED included
            self.replies.append((ack, reply_to))

    def _set_param(self, a: SetParam, frame: int, t_apply: int, reply_to: Any = None) -> None:
        ex = self.ex
        try:
            ch = self.params.set(a.name, a.value)
        except ParamError as exc:
            self.stats["param_refusals"] += 1
            ex.event(EVENT_WARNING, "param_refused", str(exc), t_ns=t_apply, task="mavlink")
        else:
            self.stats["param_sets"] += 1
            self._uplink(frame, t_apply, {"action": "param_set", "name": ch.name, "old": ch.old, "new": ch.new})
            ex.event(
                EVENT_INFO,
                "param_set",
                f"{ch.name}: {ch.old:g} -> {ch.new:g} (ground), in force from frame {frame}",
                t_ns=t_apply,
                task="mavlink",
            )
        self.replies.append((param_value(self.params, a.name), reply_to))

    def _uplink(self, frame: int, t_ns: int, body: dict[str, Any]) -> None:
        self.tel.put(pack_json(REC_UPLINK, t_ns, {"frame": frame, **body}))

    # -- sending ---------------------------------------------------------------------------------------------
    def _next_message(self) -> Message | None:
        if self.replies:
            m, self._dest = self.replies.popleft()
            return m
        self._dest = None
        if self.telemetry_q:
            return self.telemetry_q.popleft()
        if self._chunks:
            return self._chunks.popleft()
        if self.text_q:
            level, text = self.text_q.popleft()
            chunks = text_chunks(text)
            sev = SEVERITY.get(level, 6)
            if len(chunks) == 1:
                return ("STATUSTEXT", (sev, chunks[0], 0, 0))
            self._text_id = self._text_id % 0xFFFF + 1
            for i, c in enumerate(chunks):
                self._chunks.append(("STATUSTEXT", (sev, c, self._text_id, i)))
            return self._chunks.popleft()
        if self.param_stream:
            self._dest = self._stream_to
            return param_value(self.params, self.params.names[self.param_stream.popleft()])
        return None

    def _send(self, deadline_ns: int, max_n: int) -> None:
        try:
            for _ in range(max_n):
                m = self._next_message()
                if m is None:
                    return
                self._tx(m)
                if time.perf_counter_ns() >= deadline_ns:
                    return
        finally:
            self._flush()

    def _timesync_reply(self, tc1: int, ts1: int, target_system: int, target_component: int) -> _TimesyncReply:
        return _TimesyncReply(
            self.mav.timesync_encode(tc1, ts1), TIMESYNC_REPLY.pack(tc1, ts1, target_system, target_component)
        )

    def _tx(self, m: Message) -> None:
        if self.peer is None:
            return  # udpin, no ground station yet: nothing packed, so no sequence number used
        name, args = m
        enc = self._encoders.get(name)
        if enc is None:
            enc = self._encoders[name] = getattr(self.mav, f"{name.lower()}_encode")
        buf = bytes(enc(*args).pack(self.mav))
        # pymavlink advances seq only in MAVLink.send(), which the link does not use (one datagram a frame):
        # as send() does, after packing; a ground station counts a gap in seq as lost packets
        self.mav.seq = (self.mav.seq + 1) % 256
        dest = self._dest or self.peer
        # an answer to another ground station than the stream's (udpin) goes in a datagram of its own
        if len(self._out) + len(buf) > DATAGRAM or (dest is not self._out_to and dest != self._out_to):
            self._flush()
        self._out_to = dest
        # MAVLink over UDP is a byte stream cut into datagrams: ground stations parse several packets in one
        self._out += buf
        self._out_packets.append(buf)

    def _flush(self) -> None:
        if not self._out_packets:
            return
        packets = self._out_packets
        try:
            self.sock.sendto(self._out, self._out_to)
        except OSError:
            self.stats["send_errors"] += 1  # buffer full, nobody listening (ICMP), ...: dropped, never waited for
        else:
            self.stats["tx_packets"] += len(packets)
            self.stats["tx_bytes"] += len(self._out)
            self.stats["tx_datagrams"] += 1
            for buf in packets:
                self._record(MAV_TX, buf)
        self._out = bytearray()
        self._out_packets = []

    def _record(self, direction: int, packet: bytes) -> None:
        self.tel.buffer.extend(pack_mavlink(self._now, direction, packet))

    # -- hold (lockstep) -------------------------------------------------------------------------------------
    def _hold(self, k: int) -> None:
        """Serve the ground, sim time frozen, until it resumes or aborts (or hold_max_s of wall time)."""
        self._hold_pending = False
        ex = self.ex
        start = time.monotonic()
        t_in = time.perf_counter_ns()
        next_beat = 0.0
        beat = heartbeat(self.task.mav_type, MAV_STATE_STANDBY, CUSTOM_MODE_HOLD)
        while self.handler.held and ex.stop_reason is None:
            now = time.monotonic()
            if self.hold_max_s and now - start > self.hold_max_s:
                self.handler.held = False
                frame = k + 1
                self._uplink(frame, frame * ex.period_ns, {"action": "resume"})
                ex.event(
                    EVENT_WARNING,
                    "hold_timeout",
                    f"hold ended by itself after {self.hold_max_s:g} s of wall time (mavlink.hold_max_s)",
                    t_ns=frame * ex.period_ns,
                    task="mavlink",
                )
                break
            if now >= next_beat:
                next_beat = now + 1.0
                self.replies.append((beat, None))
                self.tel.flush()  # the logger hears from us: a hold is not a hung run
            self._send(time.perf_counter_ns() + 20_000_000, QUEUE)
            with contextlib.suppress(OSError, ValueError):
                select.select([self.sock], [], [], 0.05)
            self._receive(k, QUEUE)
        self._held_ns = time.perf_counter_ns() - t_in
        self._send(time.perf_counter_ns() + 20_000_000, QUEUE)

    # -- end -------------------------------------------------------------------------------------------------
    def close(self, t_ns: int) -> None:
        """The run is over: a last HEARTBEAT (POWEROFF, or FLIGHT_TERMINATION after an abort), what is queued."""
        self._now = t_ns
        state = MAV_STATE_FLIGHT_TERMINATION if self._aborted else MAV_STATE_POWEROFF
        self.telemetry_q.clear()  # stale now
        self.replies.append((heartbeat(self.task.mav_type, state, CUSTOM_MODE_ENDED, armed=False), None))
        with contextlib.suppress(Exception):
            self._send(time.perf_counter_ns() + 100_000_000, 2 * QUEUE)
        self.ex.post_frame = None
        self.ex.event_tap = None
        self.sock.close()

    def summary(self) -> dict[str, Any]:
        """What the run's summary.json says of the link (post_frame_us: the hook's wall time per frame)."""
        n = self._post_calls
        out: dict[str, Any] = {"url": self.url, **self.stats, "parameters": len(self.params)}
        if n:
            cum = 0
            p50 = p99 = None
            for tenth, c in enumerate(self._hist):
                cum += c
                if p50 is None and cum >= 0.5 * n:
                    p50 = tenth / 10
                if p99 is None and cum >= 0.99 * n:
                    p99 = tenth / 10
                    break
            out["post_frame_us"] = {
                "calls": n,
                "mean": round(self._post_sum_ns / n / 1000, 2),
                "p50": p50,
                "p99": p99,
                "max": round(self._post_max_ns / 1000, 1),
            }
        return out
