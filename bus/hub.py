"""The user-space CAN hub: one Unix SOCK_SEQPACKET socket per bus, every node a connection.

The hub is the wire. It times each frame with the bus model (arbitration, worst-case stuffed
duration), stamps delivery time, a sequence number and the sender, and forwards each packet
whole to every other node. Monitors (loggers, python-can tools) get the same frames batched,
so a slow monitor never slows the nodes: its backlog is queued in memory.

Single-threaded epoll loop; all sockets non-blocking. Nothing here reads a clock for simulation
purposes: frame times come from the senders (simulation ns). The only wall-clock use is the
1 ms idle timer that flushes monitor batches when traffic pauses.
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import signal
import socket
import stat
import sys
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bus.faults import OWNER, FaultError, parse_fault
from bus.hubfaults import BusFaultEngine, check_babble
from bus.model import BusModel
from bus.wire import (
    FIRST_AUTO_NODE_ID,
    MAX_PACKET,
    PACKET_HEADER,
    PACKET_HEADER_SIZE,
    PKT_BYE,
    PKT_CONTROL,
    PKT_FRAMES,
    PKT_HELLO,
    PKT_NODE,
    PKT_WELCOME,
    WireError,
    pack_json,
    unpack_json,
)

RUN_NODES = ("fsw", "plant")  # the nodes of a run (flight_sw/process.py, sim_plant/process.py)

MONITOR_BATCH_BYTES = 32 * 1024
MONITOR_BACKLOG_LIMIT = 1 << 30  # bytes queued for one slow monitor before frames are dropped
IDLE_FLUSH_S = 0.001
# How long the hub waits for the owner of a node fault (plant, flight software) to say whether it armed it, before
# answering the requester that it was handed over unconfirmed (a node of an older fswemu never answers). Wall time:
# a control request's I/O timeout, not simulated time.
INJECT_ANSWER_S = 1.0
SOCKET_BUFFER = 4 * 1024 * 1024


class HubError(RuntimeError):
    pass


@dataclass
class Client:
    sock: socket.socket
    fd: int
    node_id: int = 0
    name: str = "?"
    role: str = ""  # "" until HELLO; "node" or "monitor"
    receive_own: bool = False
    is_node: bool = False
    reset: bool = False  # the peer has closed; what it sent is still being read
    outq: deque[bytes] = field(default_factory=deque)
    out_bytes: int = 0
    batch: bytearray = field(default_factory=bytearray)
    batch_count: int = 0
    dropped: int = 0


class Hub:
    def __init__(
        self,
        path: str | Path,
        *,
        bitrate: int = 1_000_000,
        data_bitrate: int = 2_000_000,
        exit_when_empty: bool = False,
        log: Any = None,
        handshake_ids: frozenset[int] | None = None,
    ) -> None:
        self.path = Path(path)
        self.model = BusModel(bitrate, data_bitrate)
        if handshake_ids is None:
            # whoever started this hub, bus faults must leave the lockstep handshake alone, or a bus_off of a node
            # takes its FRAME_DONE (or SYNC) with it and the lockstep waits for ever; a run with another catalogue
            # says its own IDs when it arms a fault (the inject request's handshake_ids)
            from bus.catalogue import builtin_handshake_ids

            handshake_ids = builtin_handshake_ids()
        self._handshake_ids = handshake_ids
        self.faults = BusFaultEngine(self.model, handshake_ids)
        self.run_started = False  # a run's start broadcast went out, and its flight software or plant is on
        self.exit_when_empty = exit_when_empty
        self.clients: dict[int, Client] = {}
        self.nodes_seen = 0
        self.next_node_id = FIRST_AUTO_NODE_ID  # below it: ids nodes ask for (fsw, plant)
        self.seq = 0
        self.running = False
        self._nodes: list[Client] = []
        self._monitors: list[Client] = []
        self._batched = 0  # monitors with a non-empty batch
        # node faults handed to their owner, awaiting its answer: request number -> (requester, its id, deadline, owner)
        self._awaiting: dict[int, tuple[Client, Any, float, str]] = {}
        self._inject_seq = 0
        self._log = log if log is not None else sys.stderr
        self._ep = select.epoll()
        self._listener = self._listen()

    # -- setup ------------------------------------------------------------------------------
    def _listen(self) -> socket.socket:
        if self.path.exists() or self.path.is_symlink():
            if not stat.S_ISSOCK(self.path.lstat().st_mode):
                raise HubError(f"{self.path} exists and is not a socket")
            probe = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
            try:
                probe.connect(str(self.path))
            except OSError:
                self.path.unlink()  # stale socket of a hub that died
            else:
                raise HubError(f"{self.path}: a hub is already serving this channel")
            finally:
                probe.close()
        s = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        old = os.umask(0o177)  # the socket is created 0600: only this user may join the bus
        try:
            s.bind(str(self.path))
        except OSError as exc:  # no such directory, no permission, a path longer than AF_UNIX takes
            s.close()
            raise HubError(f"{self.path}: cannot create the bus socket there ({exc.strerror or exc})") from None
        finally:
            os.umask(old)
        os.chmod(self.path, 0o600)
        s.listen(64)
        s.setblocking(False)
        self._ep.register(s.fileno(), select.EPOLLIN)
        return s

    # -- main loop --------------------------------------------------------------------------
    def serve_forever(self) -> None:
        """The loop. The FRAMES path is inlined and allocation-free: it is the bus's critical path."""
        self.running = True
        poll = self._ep.poll
        lfd = self._listener.fileno()
        clients = self.clients
        buf = bytearray(MAX_PACKET)
        mv = memoryview(buf)
        stamp = self.model.stamp
        hsize = PACKET_HEADER_SIZE
        batch_limit = MAX_PACKET - PACKET_HEADER_SIZE
        batch_flush = MONITOR_BATCH_BYTES
        while self.running:
            if self._awaiting:  # rare: a node fault handed over, its owner's answer awaited
                self._expire_awaiting()
            events = poll(IDLE_FLUSH_S if self._batched else 0.05 if self._awaiting else 0.5)
            if not events:
                if self._batched:
                    self._flush_monitors()
                continue
            for fd, ev in events:
                c = clients.get(fd)
                if c is None:
                    if fd == lfd:
                        self._accept()
                    continue
                if ev & select.EPOLLOUT:
                    self._drain(c)
                    if not ev & (select.EPOLLIN | select.EPOLLHUP | select.EPOLLERR):
                        continue
                try:
                    n = c.sock.recv_into(buf)
                except BlockingIOError:
                    continue
                except ConnectionResetError:
                    # A peer that closes with unread data in its own queue makes Linux report ECONNRESET
                    # *before* the packets it sent last. Those are still queued: keep reading to EOF.
                    c.reset = True
                    continue
                except OSError:
                    n = 0
                if n == 0:
                    self._drop_client(c, "disconnected")
                    continue
                if buf[0] != PKT_FRAMES or not c.is_node:
                    try:
                        self._handle(c, bytes(mv[:n]))
                    except WireError as exc:
                        self._say(f"hub: bad packet from {c.name} (node {c.node_id}): {exc}")
                    continue
                if self.faults.armed:
                    self._forward_with_faults(c, mv, n)
                    continue
                # ---- FRAMES fast path: time every frame on the wire, stamp it, forward whole.
                node = c.node_id
                seq = stamp(buf, n, node, self.seq)
                if seq < 0:
                    self._say(f"hub: malformed FRAMES packet from {c.name} (node {node}) dropped")
                    continue
                self.seq = seq
                count = buf[2] | (buf[3] << 8)
                pkt = mv[:n]
                for x in self._nodes:
                    if x is not c or x.receive_own:
                        if x.reset:
                            continue
                        if x.outq:
                            self._send(x, bytes(pkt))
                        else:
                            try:
                                x.sock.send(pkt)
                            except OSError:
                                self._send(x, bytes(pkt))
                monitors = self._monitors
                if monitors:
                    # The common case inlined: the monitor's batch has room for this packet's records.
                    records = mv[hsize:n]
                    nrec = n - hsize
                    for x in monitors:
                        b = x.batch
                        if not b or x.batch_count + count > 0xFFFF or len(b) + nrec > batch_limit:
                            self._batch(x, records, count)
                            continue
                        b += records
                        x.batch_count += count
                        if len(b) >= batch_flush:
                            self._flush_monitor(x)
        self._close_all()

    def stop(self) -> None:
        self.running = False

    def _forward_with_faults(self, c: Client, mv: memoryview, n: int) -> None:
        """The slow path while a bus fault is armed: the fault engine rewrites the packet first."""
        try:
            packets = self.faults.process(mv, n, c.node_id)
        except WireError as exc:
            self._say(f"hub: malformed FRAMES packet from {c.name} (node {c.node_id}) dropped: {exc}")
            return
        for snd, pkt in packets:
            if snd < 0:  # the controller's own state (bus-off): to that node only, not on the wire
                target = -1 - snd
                for x in self._nodes:
                    if x.node_id == target:
                        self._send(x, bytes(pkt))
                continue
            count = pkt[2] | (pkt[3] << 8)
            if count == 0:
                continue
            seq = self.model.stamp(pkt, len(pkt), snd, self.seq)
            if seq < 0:
                continue
            self.seq = seq
            data = bytes(pkt)
            for x in self._nodes:
                if x.node_id != snd or x.receive_own:
                    self._send(x, data)
            for x in self._monitors:
                self._batch(x, data[PACKET_HEADER_SIZE:], count)
        self._fault_notices()

    def _fault_notices(self) -> None:
        notices = self.faults.notices
        if not notices:
            return
        self.faults.notices = []
        for note in notices:
            pkt = pack_json(PKT_CONTROL, note)
            for x in self._monitors:
                self._flush_monitor(x)  # the notice stays in order with the frames
                self._send(x, pkt)

    def _expire_awaiting(self) -> None:
        now = time.monotonic()
        for r, (requester, rid, deadline, owner) in list(self._awaiting.items()):
            if now >= deadline:
                del self._awaiting[r]
                self._answer(requester, rid, {"op": "inject", "ok": True, "owner": owner, "unconfirmed": True})

    def _answer(self, requester: Client, rid: Any, reply: dict[str, Any]) -> None:
        if requester.fd not in self.clients:
            return  # the requester has gone meanwhile
        if rid is not None:
            reply["id"] = rid
        self._send(requester, pack_json(PKT_CONTROL, reply))

    def _inject_result(self, req: dict[str, Any]) -> None:
        """A node's answer to a fault handed to it: passed to whoever asked (the node gets no reply)."""
        r = req.get("req")
        entry = self._awaiting.pop(r, None) if isinstance(r, int) else None
        if entry is None:
            return  # answered already (the deadline passed), or not ours
        requester, rid, _deadline, owner = entry
        reply: dict[str, Any] = {"op": "inject", "ok": bool(req.get("ok")), "owner": owner}
        for key in ("error", "at_s"):
            if key in req:
                reply[key] = req[key]
        self._answer(requester, rid, reply)

    def _inject(self, req: dict[str, Any], c: Client | None = None) -> dict[str, Any] | None:
        """A fault request: bus faults are armed here; the others go to the nodes, which own them."""
        raw = req.get("fault")
        if not isinstance(raw, dict):
            raise WireError("inject needs a 'fault' object")
        hs = req.get("handshake_ids")
        if hs is not None and (
            not isinstance(hs, list) or any(isinstance(x, bool) or not isinstance(x, int) or x < 0 for x in hs)
        ):
            return {"op": "inject", "ok": False, "error": "inject: handshake_ids must be a list of CAN IDs"}
        try:
            fault = parse_fault(raw, "inject")
            check_babble(self.model, fault, "inject")
        except FaultError as exc:
            return {"op": "inject", "ok": False, "error": str(exc)}
        owner = OWNER[fault.kind]
        on_bus = {x.name for x in self._nodes}
        if not on_bus & set(RUN_NODES):
            # a fault is armed for a run, in its simulated time: one armed on an idle bus would hit the next run
            # at a time of the last one
            return {
                "op": "inject",
                "ok": False,
                "error": "no run on this bus (no flight software or plant on it); start one with "
                "'fswemu run SCENARIO --channel PATH', then inject",
            }
        if owner != "hub" and owner not in on_bus:
            why = f"{fault.kind} is the {owner}'s, and no {owner} is on the bus"
            return {"op": "inject", "ok": False, "error": why}
        if self.run_started and fault.at_ns is not None and fault.at_ns < self.model.free_at_ns:
            return {
                "op": "inject",
                "ok": False,
                "error": f"at {fault.at_ns / 1e9:g} s is past: the bus is at {self.model.free_at_ns / 1e9:g} s "
                "(leave --at out to start the fault now)",
            }
        if owner != "hub":
            # the owner checks it against what only it knows (its messages, its frames) and answers: the requester
            # hears that answer (None here: no reply yet), or "unconfirmed" after INJECT_ANSWER_S
            self._inject_seq += 1
            pkt = pack_json(PKT_CONTROL, {"op": "inject", "fault": raw, "req": self._inject_seq})
            for x in self._nodes:
                self._send(x, pkt)
            if c is None:
                return {"op": "inject", "ok": True, "owner": owner}
            self._awaiting[self._inject_seq] = (c, req.get("id"), time.monotonic() + INJECT_ANSWER_S, owner)
            return None
        key = None
        node_id = None
        if "message" in fault.params:
            cid = req.get("can_id")
            if not isinstance(cid, int) or isinstance(cid, bool):
                return {"op": "inject", "ok": False, "error": f"inject {fault.kind}: the request needs can_id"}
            key = cid | (1 << 31) if req.get("extended") else cid
        if fault.kind == "bus_off":
            names = {x.name: x.node_id for x in self._nodes}
            node_id = names.get(str(fault.params["node"]))
            if node_id is None:
                known = ", ".join(sorted(names))
                return {"op": "inject", "ok": False, "error": f"bus_off: no node {fault.params['node']!r} ({known})"}
        if fault.at_ns is not None and any(
            a.fault == fault and a.key == key and a.node_id == node_id for a in self.faults.faults
        ):
            # a retried request (its answer lost) would act twice: a burst at double rate, frames held twice
            why = f"{fault.describe()} is already armed: an identical fault is not armed twice"
            return {"op": "inject", "ok": False, "error": why}
        if hs is not None:  # the run's own catalogue's SYNC and FRAME_DONE (another DBC may move them)
            self.faults.handshake = frozenset(hs)
        # armed before the start (a scenario's faults): "at once" is the run's time 0, not the last run's end
        armed = self.faults.add(fault, key=key, node_id=node_id, now_ns=None if self.run_started else 0)
        return {"op": "inject", "ok": True, "owner": "hub", "at_s": (armed.fault.at_ns or 0) / 1e9}

    def _accept(self) -> None:
        while True:
            try:
                s, _ = self._listener.accept()
            except BlockingIOError:
                return
            s.setblocking(False)
            with contextlib.suppress(OSError):
                s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SOCKET_BUFFER)
            c = Client(sock=s, fd=s.fileno())
            self.clients[c.fd] = c
            self._ep.register(c.fd, select.EPOLLIN)

    def _handle(self, c: Client, pkt: bytes) -> None:
        ptype = pkt[0]
        if ptype == PKT_FRAMES:
            raise WireError("FRAMES before HELLO as a node")
        if ptype == PKT_HELLO:
            self._hello(c, unpack_json(pkt))
        elif ptype == PKT_CONTROL:
            self._control(c, unpack_json(pkt))
        elif ptype == PKT_BYE:
            self._drop_client(c, "left")
        else:
            raise WireError(f"unknown packet type {ptype}")

    def _batch(self, c: Client, records: bytes | memoryview, count: int) -> None:
        if c.batch_count + count > 0xFFFF or len(c.batch) + len(records) > MAX_PACKET - PACKET_HEADER_SIZE:
            self._flush_monitor(c)
        if not c.batch:
            self._batched += 1
        c.batch += records
        c.batch_count += count
        if len(c.batch) >= MONITOR_BATCH_BYTES:
            self._flush_monitor(c)

    def _flush_monitor(self, c: Client) -> None:
        if not c.batch:
            return
        pkt = PACKET_HEADER.pack(PKT_FRAMES, 0, c.batch_count) + bytes(c.batch)
        c.batch.clear()
        self._batched -= 1
        n = c.batch_count
        c.batch_count = 0
        if c.out_bytes > MONITOR_BACKLOG_LIMIT:
            c.dropped += n
            return
        self._send(c, pkt)

    def _flush_monitors(self) -> None:
        for c in list(self.clients.values()):
            if c.batch:
                self._flush_monitor(c)

    def _send(self, c: Client, pkt: bytes) -> None:
        if c.reset:
            return
        if c.outq:
            c.outq.append(pkt)
            c.out_bytes += len(pkt)
            return
        try:
            c.sock.send(pkt)
        except BlockingIOError:
            c.outq.append(pkt)
            c.out_bytes += len(pkt)
            self._ep.modify(c.fd, select.EPOLLIN | select.EPOLLOUT)
        except OSError as exc:
            if exc.errno in (errno.EPIPE, errno.ECONNRESET, errno.ENOTCONN):
                self._peer_closed(c)
            else:
                raise

    def _peer_closed(self, c: Client) -> None:
        """The peer has closed its end. What it sent before closing may still be queued for us, so
        stop sending to it but keep reading until EOF, when it is dropped."""
        c.reset = True
        c.outq.clear()
        c.out_bytes = 0
        with contextlib.suppress(OSError, ValueError):
            self._ep.modify(c.fd, select.EPOLLIN)

    def _drain(self, c: Client) -> None:
        while c.outq:
            pkt = c.outq[0]
            try:
                c.sock.send(pkt)
            except BlockingIOError:
                return
            except OSError:
                self._peer_closed(c)
                return
            c.outq.popleft()
            c.out_bytes -= len(pkt)
        if c.fd in self.clients:
            self._ep.modify(c.fd, select.EPOLLIN)

    # -- membership and control ---------------------------------------------------------------
    def _hello(self, c: Client, hello: dict[str, Any]) -> None:
        role = hello.get("role", "node")
        if role not in ("node", "monitor"):
            raise WireError(f"HELLO role {role!r} is not 'node' or 'monitor'")
        if c.role:
            raise WireError("second HELLO on one connection")
        c.role = role
        c.name = str(hello.get("name", "?"))[:64]
        c.receive_own = bool(hello.get("receive_own", False))
        if role == "node":
            want = hello.get("node_id")
            taken = {x.node_id: x.name for x in self.clients.values() if x.is_node}
            if want is not None:
                # A fixed id (the run orchestrator gives fsw and plant theirs) keeps the sender byte of
                # every frame the same from run to run, whatever order the processes happen to join in.
                if not isinstance(want, int) or not 1 <= want <= 255:
                    return self._refuse(c, f"node id {want!r} is not an integer in 1..255")
                if want in taken:
                    return self._refuse(c, f"node id {want} is already used by {taken[want]!r}")
                c.node_id = want
            else:
                while self.next_node_id in taken:
                    self.next_node_id += 1
                if self.next_node_id > 255:
                    return self._refuse(c, "more than 255 nodes on one bus")
                c.node_id = self.next_node_id
                self.next_node_id += 1
            c.is_node = True
            self.nodes_seen += 1
        self._roster()
        names = {str(x.node_id): x.name for x in self.clients.values() if x.role == "node"}
        self._send(
            c,
            pack_json(
                PKT_WELCOME,
                {
                    "node_id": c.node_id,
                    "bitrate": self.model.bitrate,
                    "data_bitrate": self.model.data_bitrate,
                    "nodes": names,
                    "pid": os.getpid(),
                },
            ),
        )
        self._announce({"event": "joined", "node_id": c.node_id, "name": c.name, "role": role}, skip=c)

    def _refuse(self, c: Client, why: str) -> None:
        self._say(f"hub: refused {c.name!r}: {why}")
        self._send(c, pack_json(PKT_WELCOME, {"refused": why}))
        c.role = ""
        c.name = ""

    def _announce(self, obj: dict[str, Any], skip: Client | None = None) -> None:
        pkt = pack_json(PKT_NODE, obj)
        for x in list(self.clients.values()):
            if x is skip or not x.role:
                continue
            if x.role == "monitor":
                self._flush_monitor(x)  # membership news stays in order with the frames
            self._send(x, pkt)

    def _control(self, c: Client, req: dict[str, Any]) -> None:
        op = req.get("op")
        if op == "shutdown":
            self.running = False
            reply: dict[str, Any] = {"op": "shutdown", "ok": True}
        elif op == "flush":
            self._flush_monitor(c)
            reply = {"op": "flush", "ok": True, "seq": self.seq}
        elif op == "broadcast":
            # Run control (e.g. the start signal with the realtime epoch) to every other client.
            msg = req.get("message")
            if not isinstance(msg, dict):
                raise WireError("broadcast needs a 'message' object")
            if msg.get("op") == "start":
                # a run starts its simulated time at 0: a bus that carried one before must not carry its
                # "free at" time over (the next run's first SYNC would wait behind the last run's end)
                self.model.restart()
                self.run_started = True
            pkt = pack_json(PKT_CONTROL, msg)
            for x in list(self.clients.values()):
                if x is not c and x.role:
                    if x.role == "monitor":
                        self._flush_monitor(x)
                    self._send(x, pkt)
            if c.role == "monitor":
                self._flush_monitor(c)  # what the sender was owed comes before the answer: before from after
            reply = {"op": "broadcast", "ok": True, "seq": self.seq}
        elif op == "inject":
            answer = self._inject(req, c)
            if answer is None:
                return  # the owner's answer goes back when it comes (_inject_result)
            reply = answer
        elif op == "inject_result":
            self._inject_result(req)
            return
        elif op == "stats":
            st = self.model.stats
            reply = {
                "op": "stats",
                "frames": st.frames,
                "busy_ns": st.busy_ns,
                "seq": self.seq,
                "first_tq_ns": st.first_tq_ns,
                "last_end_ns": st.last_end_ns,
                "dropped_for_monitors": {x.name: x.dropped for x in self.clients.values() if x.dropped},
            }
        else:
            raise WireError(f"unknown control op {op!r}")
        if "id" in req:
            reply["id"] = req["id"]
        self._send(c, pack_json(PKT_CONTROL, reply))

    def _drop_client(self, c: Client, why: str) -> None:
        if self.clients.pop(c.fd, None) is None:
            return
        if c.batch:
            self._batched -= 1
        self._roster()
        with contextlib.suppress(OSError, ValueError):
            self._ep.unregister(c.fd)
        if c.role == "monitor" and c.batch:
            with contextlib.suppress(OSError):
                c.sock.setblocking(True)
                c.sock.send(PACKET_HEADER.pack(PKT_FRAMES, 0, c.batch_count) + bytes(c.batch))
        c.sock.close()
        if c.role:
            self._announce({"event": "left", "node_id": c.node_id, "name": c.name, "role": c.role, "why": why})
        if c.name in RUN_NODES and not any(x.name in RUN_NODES for x in self._nodes):
            # the run is over: its faults end with it (the next run on this hub starts clean)
            self.faults.faults.clear()
            self.faults.handshake = self._handshake_ids  # a run's own IDs were its own
            self.run_started = False
        if c.dropped:
            self._say(f"hub: monitor {c.name} fell behind; {c.dropped} frames were not delivered to it")
        if (
            self.exit_when_empty
            and c.role == "node"
            and self.nodes_seen
            and not any(x.role == "node" for x in self.clients.values())
        ):
            self.running = False

    def _roster(self) -> None:
        self._nodes = [x for x in self.clients.values() if x.role == "node"]
        self._monitors = [x for x in self.clients.values() if x.role == "monitor"]

    def _close_all(self) -> None:
        self._flush_monitors()
        for c in list(self.clients.values()):
            # A monitor that is behind gets its backlog before the hub goes: nothing recorded is lost.
            if c.outq:
                with contextlib.suppress(OSError):
                    c.sock.setblocking(True)
                    c.sock.settimeout(5.0)
                    while c.outq:
                        c.sock.send(c.outq.popleft())
            with contextlib.suppress(OSError):
                c.sock.close()
        self.clients.clear()
        with contextlib.suppress(OSError):
            self._listener.close()
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()
        self._ep.close()

    def _say(self, text: str) -> None:
        with contextlib.suppress(Exception):
            print(text, file=self._log, flush=True)


def run_hub(
    path: str | Path,
    *,
    bitrate: int = 1_000_000,
    data_bitrate: int = 2_000_000,
    exit_when_empty: bool = False,
    ready_fd: int | None = None,
    handshake_ids: frozenset[int] | None = None,
    on_ready: Callable[[], None] | None = None,
) -> int:
    """Serve until SIGTERM/SIGINT, a shutdown request, or (exit_when_empty) the last node leaving.

    ``on_ready()`` runs once the socket is listening (a HubError before it means nothing was served)."""
    hub = Hub(
        path,
        bitrate=bitrate,
        data_bitrate=data_bitrate,
        exit_when_empty=exit_when_empty,
        handshake_ids=handshake_ids,
    )

    def _stop(_sig: int, _frm: Any) -> None:
        hub.stop()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    if ready_fd is not None:
        try:
            os.write(ready_fd, b"ready\n")
        except BrokenPipeError:  # the run that started this hub gave up waiting for it: nobody will come
            hub._close_all()
            raise HubError("the run that started this hub stopped waiting for it; not serving") from None
        finally:
            os.close(ready_fd)
    if on_ready is not None:
        on_ready()
    hub.serve_forever()
    return 0


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m bus.hub", description="fswemu user-space CAN hub")
    ap.add_argument("path", help="Unix socket path of the bus")
    ap.add_argument("--bitrate", type=int, default=1_000_000)
    ap.add_argument("--data-bitrate", type=int, default=2_000_000)
    ap.add_argument("--exit-when-empty", action="store_true", help="stop when the last node has left")
    ap.add_argument(
        "--handshake-ids",
        default="",
        help="comma-separated CAN IDs of the lockstep handshake (SYNC, FRAME_DONE), which bus faults leave alone "
        "(default: the built-in catalogue's)",
    )
    ap.add_argument("--ready-fd", type=int, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    try:
        return run_hub(
            a.path,
            bitrate=a.bitrate,
            data_bitrate=a.data_bitrate,
            exit_when_empty=a.exit_when_empty,
            ready_fd=a.ready_fd,
            handshake_ids=frozenset(int(x, 0) for x in a.handshake_ids.split(",") if x.strip()) or None,
        )
    except HubError as exc:
        print(f"fswemu hub: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
