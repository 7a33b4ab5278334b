"""The telemetry link: how the flight software and the plant hand their log records to the logger.

Logging must stay off the critical path, so a producer only packs a fixed-layout binary record
(one ``struct.pack``) into a buffer and sends the buffer in one write every so often; the
logger process turns records into MCAP messages. A record is ``<I length>`` followed by the
payload, whose first byte is the record type below. Events and other rare records carry JSON.

The producer decides when to flush (the executive does it on simulation-time boundaries, so a
crash loses at most that span); ``close`` always flushes.
"""

from __future__ import annotations

import contextlib
import json
import socket
import struct
from collections.abc import Iterator
from typing import Any

# Record types (first payload byte).
REC_HELLO = 1  # JSON: who is talking and how to read its records
REC_TIMING = 2  # one task activation
REC_FRAME = 3  # one minor frame
REC_EVENT = 4  # JSON event
REC_COUNTERS = 5  # JSON snapshot of the executive counters
REC_FINAL = 6  # JSON end-of-run statistics of the producer
REC_TRUTH = 10  # plant truth sample: model index, t_ns, float64 values
REC_ORBIT = 11  # JSON plant results (e.g. injection orbit)
REC_MAVLINK = 12  # one MAVLink packet of the ground link: t_ns, direction, the packet's bytes (MAVLINK_HEAD)
REC_UPLINK = 13  # JSON: a ground command as the flight software applied it (frame, action, ...)

LEN = struct.Struct("<I")
# type, frame, task index, t_sched, t_start, wall_ns, cpu_ns, target_ns, budget_ns, flags
TIMING = struct.Struct("<IBIHqqqqqIB")
# type, frame, t_sched, t_start, t_ready, wall_ns, cpu_ns, target_ns, activations, flags, last_seq, inputs
# (inputs is 32-bit: a babbling node puts far more than 65,535 frames into one minor frame)
FRAME = struct.Struct("<IBIqqqqqqHBII")
JSON_HEAD = struct.Struct("<IBq")  # length, type, t_ns; JSON body follows
TRUTH_HEAD = struct.Struct("<IBBq")  # length, type, model index, t_ns; float64 values follow
MAVLINK_HEAD = struct.Struct("<IBqB")  # length, type, t_ns, direction (MAV_TX / MAV_RX); the raw packet follows

# The same layouts without the length prefix, for the reading side.
TIMING_BODY = struct.Struct("<BIHqqqqqIB")
FRAME_BODY = struct.Struct("<BIqqqqqqHBII")
JSON_BODY = struct.Struct("<Bq")
TRUTH_BODY = struct.Struct("<BBq")
MAVLINK_BODY = struct.Struct("<BqB")
MAV_TX = 0  # flight software -> ground
MAV_RX = 1  # ground -> flight software

TIMING_LEN = TIMING.size - LEN.size
FRAME_LEN = FRAME.size - LEN.size

# TIMING flags
ACT_OVERRUN = 0x01  # execution time over budget
ACT_STALE = 0x02  # at least one declared input was stale
ACT_INJECTED = 0x04  # an injected fault changed this activation
ACT_SAFE_SKIPPED = 0x08  # not run: safe mode, non-essential
ACT_TARGET_OVERRUN = 0x10  # over budget on the onboard computer (simulated in lockstep, this host in realtime)
ACT_SLICE = 0x20  # a continuation slice of a resumable activity (not a release)
ACT_MORE = 0x40  # the task left work unfinished: it continues in the next minor frame
ACT_DEADLINE_MISSED = 0x80  # a release found the previous job unfinished (its deadline passed)
# FRAME flags
FRM_OVERRUN = 0x01  # the frame's work took longer than the minor frame
FRM_SKIPPED = 0x02  # slot skipped by the lateness policy
FRM_SAFE_MODE = 0x04
FRM_CATCH_UP = 0x08  # run late, as part of a multi-slot catch-up
FRM_BARRIER_MISS = 0x10  # lockstep: an expected input frame did not come with the SYNC
FRM_TARGET_OVERRUN = 0x20  # longer than the minor frame on the onboard computer


def pack_json(rtype: int, t_ns: int, obj: Any) -> bytes:
    body = json.dumps(obj, separators=(",", ":"), allow_nan=True).encode()
    return JSON_HEAD.pack(JSON_HEAD.size - LEN.size + len(body), rtype, t_ns) + body


def pack_mavlink(t_ns: int, direction: int, packet: bytes) -> bytes:
    """One ground-link packet as sent or received: decoding is the logger's work, off the flight software."""
    return MAVLINK_HEAD.pack(MAVLINK_HEAD.size - LEN.size + len(packet), REC_MAVLINK, t_ns, direction) + packet


def truth_packer(model_index: int, n_values: int) -> Any:
    """A packer of one model's truth records: (t_ns, values) -> bytes, with the layout fixed once."""
    st = struct.Struct(f"<IBBq{n_values}d")
    length = st.size - LEN.size

    def pack(t_ns: int, values: list[float] | tuple[float, ...]) -> bytes:
        return st.pack(length, REC_TRUTH, model_index, t_ns, *values)

    return pack


class TelemetryLink:
    """Producer end. ``path`` None: a link that drops everything (runs without a logger)."""

    def __init__(self, path: str | None, *, flush_bytes: int = 256 * 1024) -> None:
        self._buf = bytearray()
        self.flush_bytes = flush_bytes
        self.bytes_sent = 0
        self._sock: socket.socket | None = None
        if path:
            s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            with contextlib.suppress(OSError):
                s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 * 1024 * 1024)
            s.connect(path)
            self._sock = s

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    @property
    def buffer(self) -> bytearray:
        """Append packed records here directly (the hot path avoids a method call)."""
        return self._buf

    def put(self, record: bytes) -> None:
        self._buf += record
        if len(self._buf) >= self.flush_bytes:
            self.flush()

    def flush(self) -> None:
        if not self._buf:
            return
        if self._sock is not None:
            try:
                self._sock.sendall(self._buf)
                self.bytes_sent += len(self._buf)
            except OSError:
                self._sock = None  # the logger has gone; keep running, there is nobody to tell
        self._buf.clear()

    def close(self) -> None:
        self.flush()
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self._sock.shutdown(socket.SHUT_WR)
                self._sock.close()
            self._sock = None


class RecordReader:
    """Consumer end: feed it bytes as they come off the socket, iterate complete records."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self._pos = 0

    def feed(self, data: bytes) -> None:
        if self._pos:
            del self._buf[: self._pos]
            self._pos = 0
        self._buf += data

    def __iter__(self) -> Iterator[bytes]:
        buf = self._buf
        pos = self._pos
        end = len(buf)
        unpack = LEN.unpack_from
        try:
            while pos + 4 <= end:
                (n,) = unpack(buf, pos)
                if pos + 4 + n > end:
                    break
                rec = bytes(buf[pos + 4 : pos + 4 + n])
                pos += 4 + n
                yield rec
        finally:
            self._pos = pos

    @property
    def pending_bytes(self) -> int:
        return len(self._buf) - self._pos
