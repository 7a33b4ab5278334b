"""The bus model: when each frame is on the wire, and how busy the wire is (pure, no I/O).

Frames queued at the same instant arbitrate by identifier (lower wins; standard before extended
for equal base IDs, as on a real bus where the IDE bit is recessive). The wire is one shared
resource: a frame starts at max(queued time, end of the previous frame) and is delivered at its
end. Durations use worst-case bit stuffing (bus/timing.py), so measured load and latency are the
same quantities the response-time analysis bounds.

Limitation, by design of the forwarding hub: a packet is timed when it reaches the hub. Frames of
a later packet never pre-empt frames of an earlier one that are still waiting for the wire, even
if their identifier is lower and they were queued before those started. In lockstep this only
matters when the bus is loaded past the point where one tick's traffic fits inside one tick.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from bus.timing import frame_duration_ns
from bus.wire import FLAG_BRS, FLAG_EXTENDED, FLAG_FD, FRAME_HEADER_SIZE, PACKET_HEADER_SIZE, TQ_NOW

# Views into a frame record (bus/wire.py): (tq, can_id, flags, length) read from offset 8,
# (t_ns, tq, seq) written at offset 0, the sender byte at 26.
_FRAME_TIMING = struct.Struct("<q4xIBB")
_FRAME_STAMP = struct.Struct("<qqI")
_FRAME_TQ = struct.Struct("<q")


def arbitration_rank(can_id: int, flags: int) -> int:
    """Arbitration rank as one int: base ID first; at equal base a standard frame (IDE=0) wins."""
    if flags & FLAG_EXTENDED:
        return (((can_id >> 18) & 0x7FF) << 19) | (1 + (can_id & 0x3FFFF))
    return (can_id & 0x7FF) << 19


@dataclass
class BusStats:
    frames: int = 0
    busy_ns: int = 0
    first_tq_ns: int | None = None
    last_end_ns: int = 0

    def load_pct(self, span_ns: int | None = None) -> float:
        span = span_ns if span_ns is not None else self.last_end_ns - (self.first_tq_ns or 0)
        return 100.0 * self.busy_ns / span if span > 0 else 0.0


class BusModel:
    def __init__(self, bitrate: int = 1_000_000, data_bitrate: int = 2_000_000) -> None:
        if bitrate <= 0 or data_bitrate <= 0:
            raise ValueError("bit rates must be positive")
        self.bitrate = bitrate
        self.data_bitrate = data_bitrate
        self.free_at_ns = 0
        self.stats = BusStats()
        self._durations: dict[tuple[int, int], int] = {}
        self._by_key: dict[int, int] = {}  # (length << 8 | flags) -> duration, for the packet path

    def restart(self) -> None:
        """A new run on this bus: its simulated time starts at 0 again, and so do its statistics."""
        self.free_at_ns = 0
        self.stats = BusStats()

    def duration_ns(self, length: int, flags: int) -> int:
        key = (length, flags & (FLAG_EXTENDED | FLAG_FD | FLAG_BRS))
        d = self._durations.get(key)
        if d is None:
            d = frame_duration_ns(
                length,
                bool(flags & FLAG_EXTENDED),
                bool(flags & FLAG_FD),
                bool(flags & FLAG_BRS),
                self.bitrate,
                self.data_bitrate,
            )
            self._durations[key] = d
        return d

    @staticmethod
    def arbitration_key(can_id: int, flags: int) -> tuple[int, int]:
        """Sort key of arbitration: the 11-bit base ID first; at equal base, standard (IDE=0) wins."""
        if flags & FLAG_EXTENDED:
            return ((can_id >> 18) & 0x7FF, 1 + (can_id & 0x3FFFF))
        return (can_id & 0x7FF, 0)

    def transmit(self, tq_ns: int, length: int, flags: int) -> int:
        """Put one frame on the wire; returns its delivery time (end of frame)."""
        start = tq_ns if tq_ns > self.free_at_ns else self.free_at_ns
        end = start + self.duration_ns(length, flags)
        self.free_at_ns = end
        st = self.stats
        st.frames += 1
        st.busy_ns += end - start
        if st.first_tq_ns is None:
            st.first_tq_ns = tq_ns
        st.last_end_ns = end
        return end

    def stamp(self, buf: bytearray, n: int, node: int, seq: int) -> int:
        """Time every frame of the FRAMES packet ``buf[:n]`` on the wire and stamp it in place.

        Writes each frame's delivery time, queue time (TQ_NOW: the bus's now), sequence number and the
        sender; returns the last sequence number used, or -1 (buffer untouched) for a malformed packet.
        One pass assumes the sender listed the frames in arbitration order (ours do); if it did not,
        the packet is put in wire order and timed again. The hub and the in-process bus both use this,
        so a Monte Carlo case and a three-process run time frames identically.
        """
        count = buf[2] | (buf[3] << 8)
        buf[1] = node
        free0 = self.free_at_ns
        unpack_hdr = _FRAME_TIMING.unpack_from
        pack_stamp = _FRAME_STAMP.pack_into
        durations = self._by_key
        while True:
            s = seq
            free_at = free0
            off = PACKET_HEADER_SIZE
            busy = 0
            prev_tq = -(1 << 62)
            prev_arb = -1
            reordered = False
            for _ in range(count):
                if off + FRAME_HEADER_SIZE > n:
                    return -1
                tq, can_id, flags, length = unpack_hdr(buf, off + 8)
                if tq == TQ_NOW:
                    tq = free0
                arb = (can_id & 0x7FF) << 19 if not flags & FLAG_EXTENDED else arbitration_rank(can_id, flags)
                if tq < prev_tq or (tq == prev_tq and arb < prev_arb):
                    if not _reorder(buf, n, count, free0):
                        return -1
                    reordered = True
                    break
                prev_tq = tq
                prev_arb = arb
                d = durations.get((length << 8) | flags)
                if d is None:
                    try:
                        d = durations[(length << 8) | flags] = self.duration_ns(length, flags)
                    except ValueError:  # no such frame (a 9-byte CAN FD frame): the packet is malformed
                        return -1
                free_at = (tq if tq > free_at else free_at) + d
                busy += d
                s = (s + 1) & 0xFFFFFFFF
                pack_stamp(buf, off, free_at, tq, s)
                buf[off + 26] = node
                off += FRAME_HEADER_SIZE + length
            if reordered:
                continue
            if off != n:
                return -1
            self.free_at_ns = free_at
            st = self.stats
            st.frames += count
            st.busy_ns += busy
            st.last_end_ns = free_at
            if st.first_tq_ns is None and count:
                st.first_tq_ns = _FRAME_TQ.unpack_from(buf, PACKET_HEADER_SIZE + 8)[0]
            return s


def _reorder(buf: bytearray, n: int, count: int, now: int) -> bool:
    """Arbitration among frames pending together: put the packet's frames in wire order.

    Returns False (and leaves the buffer alone) when the packet does not hold ``count`` whole
    frames exactly; the caller drops it.
    """
    recs = []
    off = PACKET_HEADER_SIZE
    for _ in range(count):
        if off + FRAME_HEADER_SIZE > n:
            return False
        tq, can_id, flags, length = _FRAME_TIMING.unpack_from(buf, off + 8)
        size = FRAME_HEADER_SIZE + length
        if off + size > n:
            return False
        recs.append(((now if tq == TQ_NOW else tq, arbitration_rank(can_id, flags)), bytes(buf[off : off + size])))
        off += size
    if off != n:
        return False
    recs.sort(key=lambda r: r[0])
    buf[PACKET_HEADER_SIZE:n] = b"".join(r[1] for r in recs)  # same length: the buffer is not resized
    return True
