"""Bus faults, applied where the wire is: the hub rewrites FRAMES packets while a fault is in force.

Pure packet arithmetic (no sockets, no clocks): the hub hands each FRAMES packet to
``BusFaultEngine.process`` when a fault is armed and forwards what comes back. Time is the frames'
own simulation time (their queue time), so a scenario's fault hits the same frames in every run.

- drop: the message's frames never reach the wire (lost in the sender's transmit path).
- corrupt: each frame of the message fails its CRC ``attempts`` times: every failed attempt is
  an error frame on the wire (CAN_ERR_PROT, CRC sequence), then the controller's automatic
  retransmission gets through. Receivers see the error frames and a late frame.
- delay: the message's frames are held back ``delay_ms`` and delivered in a later packet.
- babble: a babbling node floods the wire with back-to-back frames of ID ``id`` for the fault's
  duration; with the hub's first-come wire model every frame queued in the window waits for the
  burst to end (exact for the top-priority ID 0x000, pessimistic for a lower-priority babbler).
- bus_off: the node's controller is bus-off: none of its frames reach the wire, and the node
  itself gets the controller's bus-off error frame (CAN_ERR_BUSOFF), then CAN_ERR_RESTARTED.

The lockstep handshake (SYNC, FRAME_DONE) is left alone by drop/corrupt/delay/bus_off: it is the
simulation's, not the flight computer's (bus.faults.HANDSHAKE_MESSAGES).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from bus.faults import Fault, FaultError
from bus.model import BusModel
from bus.wire import (
    FLAG_ERROR,
    FLAG_EXTENDED,
    FRAME_HEADER,
    FRAME_HEADER_SIZE,
    MAX_FRAMES_PER_PACKET,
    PACKET_HEADER,
    PACKET_HEADER_SIZE,
    PKT_FRAMES,
    TQ_NOW,
    WireError,
)

# SocketCAN error-frame classes (linux/can/error.h), so python-can tools read them as error frames.
CAN_ERR_PROT = 0x08
CAN_ERR_BUSOFF = 0x40
CAN_ERR_RESTARTED = 0x100
CAN_ERR_PROT_LOC_CRC_SEQ = 0x08
BABBLER_NODE_ID = 15  # a fixed id (below the auto range) so babble frames have the same sender in every run
MAX_BABBLE_FRAMES = 200_000  # the burst is built at once: a bound on the hub's memory (27 s at 1 Mbit/s)

Rec = tuple[int, int, int, bytes]  # (tq_ns, can_id, flags, data)


@dataclass
class ArmedFault:
    fault: Fault
    key: int | None = None  # message key (can_id | 1 << 31 if extended) for message faults
    node_id: int | None = None  # bus_off
    started: bool = False
    ended: bool = False
    hits: int = 0
    held: list[tuple[int, int, Rec]] = field(default_factory=list)  # delay: (release tq, sender, frame)

    @property
    def start_ns(self) -> int:
        return self.fault.at_ns or 0

    @property
    def end_ns(self) -> int:
        f = self.fault
        return (f.at_ns or 0) + f.duration_ns

    def covers(self, tq: int) -> bool:
        f = self.fault
        if f.duration_ns == 0:
            return not self.ended and tq >= self.start_ns  # one occurrence: the first frame from at_s on
        return self.start_ns <= tq < self.end_ns


def babble_frames(model: BusModel, fault: Fault) -> int:
    """Back-to-back frames a babble of ``fault``'s duration puts on a bus of ``model``'s bit rate."""
    cid = int(fault.params["id"])
    d = model.duration_ns(8, FLAG_EXTENDED if cid > 0x7FF else 0)
    return max(1, fault.duration_ns // d)


def check_babble(model: BusModel, fault: Fault, where: str) -> None:
    """Refuse a babble longer than the hub builds (MAX_BABBLE_FRAMES), rather than cutting it short unsaid."""
    if fault.kind != "babble":
        return
    n = babble_frames(model, fault)
    if n > MAX_BABBLE_FRAMES:
        d = model.duration_ns(8, FLAG_EXTENDED if int(fault.params["id"]) > 0x7FF else 0)
        longest = MAX_BABBLE_FRAMES * d / 1e9
        raise FaultError(
            f"{where}: duration_s = {fault.duration_ns / 1e9:g} is a babble of {n} frames; the hub builds at most "
            f"{MAX_BABBLE_FRAMES} ({longest:g} s at {model.bitrate} bit/s)"
        )


def _key(can_id: int, flags: int) -> int:
    return can_id | (1 << 31) if flags & FLAG_EXTENDED else can_id


def parse_records(buf: bytes | bytearray | memoryview, n: int) -> list[Rec]:
    count = buf[2] | (buf[3] << 8)
    off = PACKET_HEADER_SIZE
    out = []
    for _ in range(count):
        if off + FRAME_HEADER_SIZE > n:
            raise WireError("FRAMES packet ends inside a frame header")
        _t, tq, _s, can_id, flags, length, _snd, _r = FRAME_HEADER.unpack_from(buf, off)
        off += FRAME_HEADER_SIZE
        if off + length > n:
            raise WireError(f"frame {can_id:#x} claims {length} data bytes beyond the packet end")
        out.append((tq, can_id, flags, bytes(buf[off : off + length])))
        off += length
    if off != n:
        raise WireError("FRAMES packet has trailing bytes")
    return out


def build_packet(sender: int, recs: list[Rec], *, local: bool = False) -> bytearray:
    """A FRAMES packet; ``local``: a controller's own report, not on the wire, so delivered at its queue time."""
    out = bytearray(PACKET_HEADER.pack(PKT_FRAMES, sender, len(recs)))
    for tq, can_id, flags, data in recs:
        out += FRAME_HEADER.pack(tq if local else 0, tq, 0, can_id, flags, len(data), sender, 0)
        out += data
    return out


class BusFaultEngine:
    """The faults the hub has been given, and the packet rewriting that applies them."""

    def __init__(self, model: BusModel, handshake_ids: frozenset[int] = frozenset()) -> None:
        self.model = model
        self.handshake = handshake_ids  # message keys bus faults never touch
        self.faults: list[ArmedFault] = []
        self.notices: list[dict[str, Any]] = []  # fault start/end, for the monitors (the log)
        self._babble_ctr = 0

    @property
    def armed(self) -> bool:
        return bool(self.faults)

    def add(
        self, fault: Fault, *, key: int | None = None, node_id: int | None = None, now_ns: int | None = None
    ) -> ArmedFault:
        if fault.at_ns is None:
            # run time: from the wire's now (``now_ns``: before a run's start, its time 0)
            fault = fault.at(self.model.free_at_ns if now_ns is None else now_ns)
        a = ArmedFault(fault, key, node_id)
        self.faults.append(a)
        return a

    def _notice(self, a: ArmedFault, state: str, t_ns: int, text: str) -> None:
        self.notices.append({"op": "fault", "state": state, "t_ns": t_ns, "fault": a.fault.as_dict(), "text": text})

    def process(self, buf: bytes | bytearray | memoryview, n: int, sender: int) -> list[tuple[int, bytearray]]:
        """The packets to put on the wire instead of ``buf[:n]`` from ``sender``: (sender id, packet) pairs,
        in order. Error frames for a bus-off node come back with sender -1 - node id (deliver to it only)."""
        recs = parse_records(buf, n)
        now = self.model.free_at_ns
        recs = [(now if tq == TQ_NOW else tq, cid, fl, d) for tq, cid, fl, d in recs]
        t_first = min((r[0] for r in recs), default=now)
        out: list[tuple[int, bytearray]] = []
        # Release delayed frames that are due before this packet's instant, in their own packet.
        for a in self.faults:
            if a.held:
                due = [h for h in a.held if h[0] <= t_first]
                if due:
                    a.held = [h for h in a.held if h[0] > t_first]
                    by_sender: dict[int, list[Rec]] = {}
                    for _t, snd, rec in due:
                        by_sender.setdefault(snd, []).append(rec)
                    for snd, rs in by_sender.items():
                        out.append((snd, build_packet(snd, rs)))
        kept: list[Rec] = []
        for rec in recs:
            tq, can_id, flags, data = rec
            key = _key(can_id, flags)
            keep = True
            extra_before: list[Rec] = []
            for a in self.faults:
                f = a.fault
                if not a.started and tq >= a.start_ns:
                    a.started = True
                    self._start(a, tq, out)
                if not a.covers(tq) or key in self.handshake:
                    continue
                kind = f.kind
                if kind in ("drop", "corrupt", "delay") and key != a.key:
                    continue
                if kind == "bus_off" and sender != a.node_id:
                    continue
                if kind == "babble":
                    continue
                a.hits += 1
                if f.duration_ns == 0:
                    a.ended = True
                if kind in ("drop", "bus_off"):
                    keep = False
                elif kind == "corrupt":
                    err = bytes([0, 0, CAN_ERR_PROT, CAN_ERR_PROT_LOC_CRC_SEQ, 0, 0, 0, 0])
                    extra_before += [(tq, CAN_ERR_PROT, FLAG_ERROR, err)] * int(f.params["attempts"])
                elif kind == "delay":
                    release = tq + round(float(f.params["delay_ms"]) * 1e6)
                    a.held.append((release, sender, (release, can_id, flags, data)))
                    keep = False
            kept += extra_before
            if keep:
                kept.append(rec)
        if kept:
            out.append((sender, build_packet(sender, kept)))
        self._expire(max((r[0] for r in recs), default=now), out)
        return out

    def _start(self, a: ArmedFault, tq: int, out: list[tuple[int, bytearray]]) -> None:
        f = a.fault
        self._notice(a, "start", a.start_ns, f"injected {f.describe()}")
        if f.kind == "babble":
            # The whole burst at once: back-to-back frames from the window's start to its end.
            cid = int(f.params["id"])
            flags = FLAG_EXTENDED if cid > 0x7FF else 0  # an identifier past 11 bits is a 29-bit frame's
            d = self.model.duration_ns(8, flags)
            # a safety net only: check_babble refuses a longer one before it is armed
            n = min(MAX_BABBLE_FRAMES, babble_frames(self.model, f))
            recs = [(a.start_ns + i * d, cid, flags, bytes(8)) for i in range(n)]
            a.hits = n
            step = MAX_FRAMES_PER_PACKET  # a packet is one datagram of at most 64 KiB
            for i in range(0, n, step):
                out.append((BABBLER_NODE_ID, build_packet(BABBLER_NODE_ID, recs[i : i + step])))
        elif f.kind == "bus_off" and a.node_id is not None:
            err = bytes(8)
            out.append((-1 - a.node_id, build_packet(0, [(a.start_ns, CAN_ERR_BUSOFF, FLAG_ERROR, err)], local=True)))

    def _expire(self, t_ns: int, out: list[tuple[int, bytearray]]) -> None:
        still = []
        for a in self.faults:
            f = a.fault
            done = a.ended or (f.duration_ns > 0 and t_ns >= a.end_ns)
            if done and not a.held:
                if a.started:
                    end = a.end_ns if f.duration_ns else t_ns
                    self._notice(a, "end", end, f"fault over: {f.kind}, {a.hits} frame(s) hit")
                    if f.kind == "bus_off" and a.node_id is not None:
                        err = bytes(8)
                        out.append(
                            (-1 - a.node_id, build_packet(0, [(end, CAN_ERR_RESTARTED, FLAG_ERROR, err)], local=True))
                        )
                continue
            still.append(a)
        self.faults = still
