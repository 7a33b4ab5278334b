"""bus/hub.py Hub in a background thread, with bus/node.py BusNode clients on a socket in tmp_path.

Every socket read has a timeout, so a hub that misbehaves fails a test instead of hanging it.
Nothing sleeps: ordering is forced with round trips (the hub handles one connection's packets in
order, and a CONTROL reply means everything sent before it on that connection has been handled).
"""

from __future__ import annotations

import contextlib
import io
import os
import socket
import stat
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from bus import model as bus_model
from bus.hub import Hub, HubError
from bus.node import BusConnectionError, BusNode
from bus.timing import frame_duration_ns
from bus.wire import (
    FLAG_EXTENDED,
    FRAME_HEADER,
    MAX_PACKET,
    PACKET_HEADER,
    PKT_CONTROL,
    PKT_FRAMES,
    PKT_HELLO,
    PKT_NODE,
    PKT_WELCOME,
    TQ_NOW,
    Frame,
    iter_frames,
    pack_frames,
    pack_json,
    unpack_json,
)

TIMEOUT = 3.0
D8 = frame_duration_ns(8)  # 135 000 ns at 1 Mbit/s
D8X = frame_duration_ns(8, True)


def recv_type(sock: Any, ptype: int, timeout: float = TIMEOUT, skipped: list[bytes] | None = None) -> bytes:
    """Next packet of type ``ptype`` (others are skipped, or collected in ``skipped``)."""
    deadline = time.monotonic() + timeout
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            raise AssertionError(f"no packet of type {ptype} within {timeout} s")
        sock.settimeout(left)
        pkt = sock.recv(MAX_PACKET)
        if not pkt:
            raise AssertionError("the hub closed the connection")
        if pkt[0] == ptype:
            return bytes(pkt)
        if skipped is not None:
            skipped.append(bytes(pkt))


def recv_frames(node: BusNode, timeout: float = TIMEOUT) -> tuple[int, list[Frame]]:
    pkt = recv_type(node.sock, PKT_FRAMES, timeout)
    return pkt[1], list(iter_frames(pkt))


def control(node: BusNode, op: str, timeout: float = TIMEOUT, **kw: Any) -> dict[str, Any]:
    """A CONTROL request and its reply (the reply is the first CONTROL with the same op)."""
    node.control(op, **kw)
    while True:
        reply = unpack_json(recv_type(node.sock, PKT_CONTROL, timeout))
        if reply.get("op") == op and ("ok" in reply or op == "stats"):
            return reply


class Bus:
    def __init__(self, path: Path, **kw: Any) -> None:
        self.path = path
        self.log = io.StringIO()
        self.hub = Hub(path, log=self.log, **kw)
        self.thread = threading.Thread(target=self.hub.serve_forever, name="hub", daemon=True)
        self.thread.start()
        self.nodes: list[BusNode] = []
        self.socks: list[socket.socket] = []

    def node(self, name: str, **kw: Any) -> BusNode:
        n = BusNode(self.path, name, connect_timeout_s=TIMEOUT, **kw)
        n.settimeout(TIMEOUT)
        self.nodes.append(n)
        return n

    def raw(self) -> socket.socket:
        s = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        s.settimeout(TIMEOUT)
        s.connect(str(self.path))
        self.socks.append(s)
        return s

    def wake(self) -> None:
        """Connect once so the hub's poll returns at once (it polls with a 0.5 s timeout)."""
        with contextlib.suppress(OSError), socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET) as s:
            s.connect(str(self.path))

    def stop(self) -> None:
        self.hub.stop()
        self.wake()
        self.thread.join(timeout=5.0)
        if not self.thread.is_alive() and self.hub.clients:
            # The loop died (an xfail'ed bug): release its sockets the way the hub itself would have.
            with contextlib.suppress(Exception):
                self.hub._close_all()
        for n in self.nodes:
            n.close()
        for s in self.socks:
            s.close()
        assert not self.thread.is_alive(), "the hub did not stop"


@pytest.fixture
def bus(tmp_path: Path) -> Iterator[Bus]:
    b = Bus(tmp_path / "bus.sock")
    try:
        yield b
    finally:
        b.stop()


def frame(tq: int, can_id: int, data: bytes = bytes(8), flags: int = 0) -> tuple[int, int, int, bytes]:
    return (tq, can_id, flags, data)


# -- frames -----------------------------------------------------------------------------------------


def test_welcome_gives_ids_and_bitrates(bus: Bus) -> None:
    a = bus.node("a")
    b = bus.node("b")
    assert a.node_id == 16 and b.node_id == 17  # 1..15 are kept for fixed ids (fsw, plant)
    assert a.bitrate == 1_000_000 and a.data_bitrate == 2_000_000
    assert b.nodes == {16: "a", 17: "b"}
    assert b.hub_pid == os.getpid()
    joined = unpack_json(recv_type(a.sock, PKT_NODE))
    assert joined == {"event": "joined", "node_id": 17, "name": "b", "role": "node"}


def test_fixed_node_ids_are_honoured_and_auto_ids_go_around_them(bus: Bus) -> None:
    # fswemu run gives the flight software and the plant fixed ids, so the sender byte of every frame
    # does not depend on which process joined first.
    a = bus.node("a")
    p = bus.node("plant", node_id=2)
    f = bus.node("fsw", node_id=17)  # a fixed id in the automatic range: the next automatic one skips it
    b = bus.node("b")
    assert (a.node_id, p.node_id, f.node_id, b.node_id) == (16, 2, 17, 18)
    with pytest.raises(BusConnectionError, match=r"node id 2 is already used by 'plant'"):
        bus.node("other", node_id=2)
    with pytest.raises(BusConnectionError, match=r"node id 0 is not an integer in 1\.\.255"):
        bus.node("zero", node_id=0)
    c = bus.node("c")  # the refused clients left no trace
    assert c.node_id == 19
    assert c.nodes == {16: "a", 2: "plant", 17: "fsw", 18: "b", 19: "c"}


def test_frames_reach_the_other_node_stamped(bus: Bus) -> None:
    a = bus.node("a")
    b = bus.node("b")
    a.send_frames([frame(1_000_000, 0x100, b"\x01" * 8), frame(1_000_000, 0x101, b"\x02" * 8)])
    sender, frames = recv_frames(b)
    assert sender == a.node_id
    assert [f.can_id for f in frames] == [0x100, 0x101]
    assert [f.t_ns for f in frames] == [1_000_000 + D8, 1_000_000 + 2 * D8]  # end of frame, back to back
    assert [f.tq_ns for f in frames] == [1_000_000, 1_000_000]
    assert [f.seq for f in frames] == [1, 2]
    assert {f.sender for f in frames} == {a.node_id}
    assert [f.data for f in frames] == [b"\x01" * 8, b"\x02" * 8]
    # The next packet continues the sequence, and waits for the wire if it is still busy.
    a.send_frames([frame(1_000_000 + D8, 0x102, bytes(4))])
    _, (f3,) = recv_frames(b)
    assert f3.seq == 3
    assert f3.t_ns == 1_000_000 + 2 * D8 + frame_duration_ns(4)


def test_seq_is_shared_by_all_senders(bus: Bus) -> None:
    a = bus.node("a")
    b = bus.node("b")
    a.send_frames([frame(0, 0x10), frame(0, 0x11)])
    _, got = recv_frames(b)
    b.send_frames([frame(10_000_000, 0x20)])
    sender, (f,) = recv_frames(a)
    assert [g.seq for g in got] == [1, 2]
    assert sender == b.node_id and f.sender == b.node_id
    assert f.seq == 3 and f.t_ns == 10_000_000 + D8


def test_sender_does_not_get_its_own_frames(bus: Bus) -> None:
    a = bus.node("a")
    b = bus.node("b")
    a.send_frames([frame(0, 0x100)])
    recv_frames(b)
    b.send_frames([frame(1_000_000, 0x200)])
    # Had a been sent its own packet, it would be the first FRAMES packet a reads.
    sender, frames = recv_frames(a)
    assert sender == b.node_id and [f.can_id for f in frames] == [0x200]


def test_receive_own(bus: Bus) -> None:
    a = bus.node("a", receive_own=True)
    b = bus.node("b")
    a.send_frames([frame(0, 0x100)])
    sender, frames = recv_frames(a)
    assert sender == a.node_id and frames[0].t_ns == D8
    _, frames_b = recv_frames(b)
    assert frames_b == frames


def test_out_of_order_packet_is_delivered_in_arbitration_order(bus: Bus) -> None:
    a = bus.node("a")
    b = bus.node("b")
    ext_same_base = (0x100 << 18) | 0x5
    a.send_frames(
        [
            frame(0, 0x300, b"3" * 8),
            frame(0, ext_same_base, b"x" * 8, FLAG_EXTENDED),
            frame(0, 0x100, b"1" * 8),
            frame(0, 0x200, b"2" * 8),
        ]
    )
    _, frames = recv_frames(b)
    assert [f.can_id for f in frames] == [0x100, ext_same_base, 0x200, 0x300]
    assert [f.data[:1] for f in frames] == [b"1", b"x", b"2", b"3"]
    assert [f.t_ns for f in frames] == [D8, D8 + D8X, 2 * D8 + D8X, 3 * D8 + D8X]
    assert [f.seq for f in frames] == [1, 2, 3, 4]


def test_packet_is_ordered_by_queue_time_first(bus: Bus) -> None:
    a = bus.node("a")
    b = bus.node("b")
    a.send_frames([frame(2_000_000, 0x100), frame(1_000_000, 0x700)])
    _, frames = recv_frames(b)
    assert [(f.can_id, f.tq_ns, f.t_ns) for f in frames] == [(0x700, 1_000_000, 1_000_000 + D8),
                                                              (0x100, 2_000_000, 2_000_000 + D8)]


def test_tq_now_is_the_bus_current_time(bus: Bus) -> None:
    a = bus.node("a")
    b = bus.node("b")
    a.send_frames([frame(5_000_000, 0x100)])
    _, (f1,) = recv_frames(b)
    assert f1.t_ns == 5_000_000 + D8
    a.send_frames([frame(TQ_NOW, 0x101), frame(TQ_NOW, 0x102)])
    _, (f2, f3) = recv_frames(b)
    assert f2.tq_ns == 5_000_000 + D8 and f3.tq_ns == 5_000_000 + D8
    assert f2.t_ns == 5_000_000 + 2 * D8 and f3.t_ns == 5_000_000 + 3 * D8


def test_tq_now_on_an_idle_bus(bus: Bus) -> None:
    a = bus.node("a")
    b = bus.node("b")
    a.send_frames([frame(TQ_NOW, 0x101)])
    _, (f,) = recv_frames(b)
    assert f.tq_ns == 0 and f.t_ns == D8


def test_empty_frames_packet_is_forwarded(bus: Bus) -> None:
    a = bus.node("a")
    b = bus.node("b")
    a.send_frames([])
    sender, frames = recv_frames(b)
    assert sender == a.node_id and frames == []


def test_stats(bus: Bus) -> None:
    a = bus.node("a")
    b = bus.node("b")
    a.send_frames([frame(1_000_000, 0x100), frame(1_000_000, 0x101, flags=FLAG_EXTENDED)])
    recv_frames(b)
    st = control(a, "stats", id=42)
    assert st["frames"] == 2
    assert st["busy_ns"] == D8 + D8X
    assert st["seq"] == 2
    assert st["first_tq_ns"] == 1_000_000
    assert st["last_end_ns"] == 1_000_000 + D8 + D8X
    assert st["id"] == 42


def test_malformed_frames_packet_is_dropped(bus: Bus) -> None:
    a = bus.node("a")
    b = bus.node("b")
    a.send_packet(pack_frames(a.node_id, [frame(0, 0x100)]) + b"junk")
    a.send_frames([frame(0, 0x101)])
    _, frames = recv_frames(b)
    assert [f.can_id for f in frames] == [0x101]
    assert frames[0].seq == 1  # the dropped packet used no sequence numbers
    assert "malformed FRAMES packet" in bus.log.getvalue()


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
def test_torn_out_of_order_packet_is_dropped_not_fatal(bus: Bus) -> None:
    a = bus.node("a")
    b = bus.node("b")
    torn = pack_frames(a.node_id, [frame(0, 0x200), frame(0, 0x100)])[:-3]
    a.send_packet(torn)
    a.send_frames([frame(0, 0x101)])
    _, frames = recv_frames(b, timeout=1.5)
    assert [f.can_id for f in frames] == [0x101]
    assert bus.thread.is_alive()


def _guard_reorder(monkeypatch: pytest.MonkeyPatch, limit: int = 20) -> list[int]:
    """Wrap the hub's reorder step so that a reorder that never converges cannot hang the test run.

    Counts the passes for one packet; past ``limit`` it masks standard IDs to 11 bits in the buffer,
    which lets the timing loop finish. The returned list holds the largest pass count seen.
    """
    orig = bus_model._reorder
    state = {"n": 0, "buf": 0}
    worst = [0]

    def guarded(buf: bytearray, n: int, count: int, now: int) -> bool:
        key = hash(bytes(buf[:n]))
        state["n"] = state["n"] + 1 if state["buf"] == key else 1
        state["buf"] = key
        worst[0] = max(worst[0], state["n"])
        if state["n"] > limit:
            off = PACKET_HEADER.size
            for _ in range(count):
                f = list(FRAME_HEADER.unpack_from(buf, off))
                if not f[4] & FLAG_EXTENDED:
                    f[3] &= 0x7FF
                FRAME_HEADER.pack_into(buf, off, *f)
                off += FRAME_HEADER.size + f[5]
        return orig(buf, n, count, now)

    monkeypatch.setattr(bus_model, "_reorder", guarded)
    return worst


def test_reorder_converges_for_ordinary_packets(bus: Bus, monkeypatch: pytest.MonkeyPatch) -> None:
    worst = _guard_reorder(monkeypatch)
    a = bus.node("a")
    b = bus.node("b")
    a.send_frames([frame(0, 0x300), frame(0, 0x100), frame(0, 0x200), frame(TQ_NOW, 0x050), frame(0, 0x7FF)])
    _, frames = recv_frames(b)
    assert [f.can_id for f in frames] == [0x050, 0x100, 0x200, 0x300, 0x7FF]  # idle bus: TQ_NOW is 0 too
    assert worst[0] <= 2


def test_oversized_standard_id_does_not_hang_the_hub(bus: Bus, monkeypatch: pytest.MonkeyPatch) -> None:
    worst = _guard_reorder(monkeypatch)
    a = bus.node("a")
    b = bus.node("b")
    a.send_frames([frame(0, 0x800), frame(0, 0x001)])
    a.send_frames([frame(1_000_000, 0x002)])
    got: list[int] = []
    while 0x002 not in got:
        got.extend(f.can_id for f in recv_frames(b)[1])
    assert worst[0] <= 2, f"the reorder step ran {worst[0]} times for one packet"


def test_frames_before_hello_are_refused(bus: Bus) -> None:
    b = bus.node("b")
    s = bus.raw()
    s.send(pack_frames(0, [frame(0, 0x100)]))
    # A CONTROL round trip on the same connection: the FRAMES packet has been handled by then.
    s.send(pack_json(PKT_CONTROL, {"op": "stats"}))
    reply = unpack_json(recv_type(s, PKT_CONTROL))
    assert reply["frames"] == 0
    assert "FRAMES before HELLO" in bus.log.getvalue()
    a = bus.node("a")
    a.send_frames([frame(0, 0x300)])
    _, frames = recv_frames(b)
    assert [f.can_id for f in frames] == [0x300]


def test_bad_hello_is_logged_and_second_hello_refused(bus: Bus) -> None:
    s = bus.raw()
    s.send(pack_json(PKT_HELLO, {"name": "x", "role": "spy"}))
    s.send(pack_json(PKT_CONTROL, {"op": "stats"}))
    recv_type(s, PKT_CONTROL)
    assert "'spy'" in bus.log.getvalue()
    t = bus.raw()
    t.send(pack_json(PKT_HELLO, {"name": "twice"}))
    assert unpack_json(recv_type(t, PKT_WELCOME))["node_id"] == 16
    t.send(pack_json(PKT_HELLO, {"name": "twice"}))
    t.send(pack_json(PKT_CONTROL, {"op": "stats"}))
    recv_type(t, PKT_CONTROL)
    assert "second HELLO" in bus.log.getvalue()


def test_unknown_control_op_is_logged(bus: Bus) -> None:
    a = bus.node("a")
    a.control("dance")
    st = control(a, "stats")
    assert st["op"] == "stats"
    assert "unknown control op 'dance'" in bus.log.getvalue()


# -- monitors -----------------------------------------------------------------------------------


def test_monitor_gets_the_same_frames_batched(bus: Bus) -> None:
    m = bus.node("logger", role="monitor")
    assert m.node_id == 0
    a = bus.node("a")
    b = bus.node("b")
    a.send_frames([frame(0, 0x100), frame(0, 0x101)])
    _, at_b = recv_frames(b)
    b.send_frames([frame(1_000_000, 0x200, bytes(2))])
    _, at_a = recv_frames(a)
    # A flush request returns the monitor's batch before the reply.
    skipped: list[bytes] = []
    m.control("flush")
    reply = unpack_json(recv_type(m.sock, PKT_CONTROL, skipped=skipped))
    assert reply["ok"] and reply["seq"] == 3
    got: list[Frame] = []
    for pkt in skipped:
        if pkt[0] == PKT_FRAMES:
            assert pkt[1] == 0  # batches come from the hub
            got.extend(iter_frames(pkt))
    assert got == at_b + at_a


def test_monitor_batch_is_flushed_when_traffic_pauses(bus: Bus) -> None:
    m = bus.node("logger", role="monitor")
    a = bus.node("a")
    a.send_frames([frame(0, 0x100)])
    a.send_frames([frame(0, 0x101)])
    got: list[Frame] = []
    while len(got) < 2:
        got.extend(recv_frames(m)[1])
    assert [f.can_id for f in got] == [0x100, 0x101]
    assert [f.seq for f in got] == [1, 2]
    assert [f.sender for f in got] == [a.node_id, a.node_id]


def test_monitor_hears_membership(bus: Bus) -> None:
    m = bus.node("logger", role="monitor")
    a = bus.node("a")
    ev = unpack_json(recv_type(m.sock, PKT_NODE))
    assert ev == {"event": "joined", "node_id": a.node_id, "name": "a", "role": "node"}
    a.close()
    ev = unpack_json(recv_type(m.sock, PKT_NODE))
    assert ev["event"] == "left" and ev["name"] == "a"


def test_membership_news_stays_in_order_with_the_frames(bus: Bus) -> None:
    m = bus.node("logger", role="monitor")
    a = bus.node("a")
    recv_type(m.sock, PKT_NODE)  # a joined
    a.send_frames([frame(0, 0x100)])
    a.close()
    kinds = []
    while PKT_NODE not in kinds:
        m.sock.settimeout(TIMEOUT)
        kinds.append(m.sock.recv(MAX_PACKET)[0])
    assert kinds == [PKT_FRAMES, PKT_NODE]


# -- membership -----------------------------------------------------------------------------------


def test_leaving_node_is_announced(bus: Bus) -> None:
    a = bus.node("a")
    b = bus.node("b")
    recv_type(a.sock, PKT_NODE)  # b joined
    b.close()
    ev = unpack_json(recv_type(a.sock, PKT_NODE))
    assert ev == {"event": "left", "node_id": b.node_id, "name": "b", "role": "node", "why": "left"}


def test_disconnect_without_bye_is_announced(bus: Bus) -> None:
    a = bus.node("a")
    s = bus.raw()
    s.send(pack_json(PKT_HELLO, {"name": "rude"}))
    rid = unpack_json(recv_type(s, PKT_WELCOME))["node_id"]
    recv_type(a.sock, PKT_NODE)  # rude joined
    s.close()
    ev = unpack_json(recv_type(a.sock, PKT_NODE))
    assert ev["event"] == "left" and ev["node_id"] == rid and ev["why"] == "disconnected"


def test_exit_when_empty(tmp_path: Path) -> None:
    bus = Bus(tmp_path / "e.sock", exit_when_empty=True)
    try:
        m = bus.node("logger", role="monitor")
        a = bus.node("a")
        b = bus.node("b")
        a.close()
        recv_type(b.sock, PKT_NODE, skipped=[])  # a left
        assert control(b, "stats")["op"] == "stats"  # still serving with b on the bus
        b.close()
        bus.thread.join(timeout=TIMEOUT)
        assert not bus.thread.is_alive(), "the hub did not stop after the last node left"
        assert not bus.path.exists()
        m.close()
    finally:
        bus.stop()


def test_monitor_leaving_does_not_end_an_exit_when_empty_hub(tmp_path: Path) -> None:
    bus = Bus(tmp_path / "m.sock", exit_when_empty=True)
    try:
        m = bus.node("logger", role="monitor")
        m.close()
        s = bus.raw()
        s.send(pack_json(PKT_CONTROL, {"op": "stats"}))
        assert unpack_json(recv_type(s, PKT_CONTROL))["frames"] == 0
        assert bus.thread.is_alive()
    finally:
        bus.stop()


def test_shutdown_control(tmp_path: Path) -> None:
    bus = Bus(tmp_path / "s.sock")
    try:
        a = bus.node("a")
        assert control(a, "shutdown")["ok"] is True
        bus.thread.join(timeout=TIMEOUT)
        assert not bus.thread.is_alive()
        assert not bus.path.exists()
        assert a.recv_packet() == b""  # the hub has gone
    finally:
        bus.stop()


def test_stop_is_noticed(tmp_path: Path) -> None:
    bus = Bus(tmp_path / "t.sock")
    bus.hub.stop()
    bus.thread.join(timeout=2.0)  # the hub polls with a 0.5 s timeout
    assert not bus.thread.is_alive()
    assert not bus.path.exists()


# -- the socket ---------------------------------------------------------------------------------------


def test_second_hub_on_the_same_path(bus: Bus) -> None:
    with pytest.raises(HubError, match="already serving"):
        Hub(bus.path, log=io.StringIO())
    # The first hub is unharmed.
    a = bus.node("a")
    assert a.node_id == 16


@pytest.mark.parametrize(
    ("name", "why"), [("no/such/dir/bus.sock", "No such file or directory"), ("x" * 120, "AF_UNIX path too long")]
)
def test_a_path_where_no_socket_can_be_made_is_a_hub_error(tmp_path: Path, name: str, why: str) -> None:
    with pytest.raises(HubError, match=f"cannot create the bus socket there \\({why}\\)"):
        Hub(tmp_path / name, log=io.StringIO())


def test_fswemu_hub_on_a_bad_path_says_so_in_one_line_and_serves_nothing(tmp_path: Path) -> None:
    from conftest import fswemu

    r = fswemu("hub", str(tmp_path / "missing" / "bus.sock"), timeout=30)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[-1].startswith("fswemu hub: ")
    assert "serving" not in r.stderr and "Traceback" not in r.stderr


def test_path_that_is_not_a_socket(tmp_path: Path) -> None:
    p = tmp_path / "file.sock"
    p.write_text("x")
    with pytest.raises(HubError, match="not a socket"):
        Hub(p, log=io.StringIO())
    assert p.read_text() == "x"


def test_stale_socket_is_replaced(tmp_path: Path) -> None:
    p = tmp_path / "stale.sock"
    s = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    s.bind(str(p))
    s.close()  # a socket file with nobody listening: a hub that died
    bus = Bus(p)
    try:
        assert bus.node("a").node_id == 16
    finally:
        bus.stop()


def test_socket_mode_is_0600_and_umask_restored(tmp_path: Path) -> None:
    before = os.umask(0o022)
    os.umask(before)
    bus = Bus(tmp_path / "mode.sock")
    try:
        mode = os.stat(bus.path).st_mode
        assert stat.S_ISSOCK(mode)
        assert stat.S_IMODE(mode) == 0o600
        after = os.umask(0o022)
        os.umask(after)
        assert after == before
    finally:
        bus.stop()


def test_no_hub(tmp_path: Path) -> None:
    with pytest.raises(BusConnectionError, match="no bus at"):
        BusNode(tmp_path / "none.sock", "a", connect_timeout_s=1.0)


# -- control broadcast ---------------------------------------------------------------------------


def test_control_broadcast_reaches_the_other_clients(bus: Bus) -> None:
    m = bus.node("logger", role="monitor")
    a = bus.node("a")
    b = bus.node("b")
    reply = control(a, "broadcast", message={"op": "start", "epoch_ns": 123}, id=7)
    assert reply == {"op": "broadcast", "ok": True, "seq": 0, "id": 7}
    assert b.wait_for_start(TIMEOUT) == {"op": "start", "epoch_ns": 123}
    assert unpack_json(recv_type(m.sock, PKT_CONTROL)) == {"op": "start", "epoch_ns": 123}
    # The sender's own next CONTROL is the next reply, not its broadcast.
    assert control(a, "stats")["op"] == "stats"


def test_broadcast_without_message_is_refused(bus: Bus) -> None:
    a = bus.node("a")
    b = bus.node("b")
    a.control("broadcast")
    assert control(a, "stats")["op"] == "stats"
    assert "broadcast needs a 'message' object" in bus.log.getvalue()
    skipped: list[bytes] = []
    b.control("stats")
    recv_type(b.sock, PKT_CONTROL, skipped=skipped)  # b's first CONTROL is its own reply
    assert not [p for p in skipped if p[0] == PKT_CONTROL]


def test_header_of_forwarded_packet(bus: Bus) -> None:
    a = bus.node("a")
    b = bus.node("b")
    # The sender byte of the packet header is the hub's, whatever the node wrote.
    a.send_packet(pack_frames(99, [frame(0, 0x100)]))
    pkt = recv_type(b.sock, PKT_FRAMES)
    ptype, sender, count = PACKET_HEADER.unpack_from(pkt, 0)
    assert (ptype, sender, count) == (PKT_FRAMES, a.node_id, 1)
    assert next(iter_frames(pkt)).sender == a.node_id


def test_bridge_copies_frames_both_ways_to_a_python_can_bus(bus: Bus) -> None:
    """fswemu bridge with python-can's in-process 'virtual' interface standing in for SocketCAN."""
    import threading

    import can

    from bus.bridge import Bridge

    far = can.Bus(interface="virtual", channel="fswemu-bridge-test")
    near = can.Bus(interface="virtual", channel="fswemu-bridge-test")
    stop = threading.Event()
    br = Bridge(str(bus.path), near)
    t = threading.Thread(target=br.serve, args=(stop,), daemon=True)
    t.start()
    node = bus.node("fsw")
    try:
        node.send_frames([(0, 0x200, 0, b"\x01\x02\x03\x04\x05\x06\x07\x08")])
        m = far.recv(timeout=5)
        assert m is not None and m.arbitration_id == 0x200 and bytes(m.data) == bytes(range(1, 9))
        far.send(can.Message(arbitration_id=0x123, data=b"\xaa", is_extended_id=False))
        _, frames = recv_frames(node)
        assert [(f.can_id, f.data) for f in frames] == [(0x123, b"\xaa")]
        assert frames[0].sender == br.node.node_id
    finally:
        stop.set()
        t.join(timeout=5)
        far.shutdown()
        near.shutdown()
    assert br.to_can == 1 and br.to_hub == 1


def test_a_bridge_whose_can_side_fails_stops_whole_and_says_why(bus: Bus) -> None:
    import threading

    import can

    from bus.bridge import Bridge
    from bus.wire import FLAG_ERROR, FLAG_ESI, FLAG_FD

    far = can.Bus(interface="virtual", channel="fswemu-bridge-fail")
    near = can.Bus(interface="virtual", channel="fswemu-bridge-fail")
    br = Bridge(str(bus.path), near)
    t = threading.Thread(target=br.serve, daemon=True)
    t.start()
    node = bus.node("fsw")
    try:
        # an error frame and an FD frame's ESI cross the bridge as what they are
        node.send_frames([(0, 0x4, FLAG_ERROR, bytes(8)), (0, 0x300, FLAG_FD | FLAG_ESI, bytes(12))])
        err, esi = far.recv(timeout=5), far.recv(timeout=5)
        assert err is not None and err.is_error_frame
        assert esi is not None and esi.is_fd and esi.error_state_indicator
        near.shutdown()  # the python-can side goes away under the bridge
        t.join(timeout=5)
        assert not t.is_alive() and br.error is not None and "the python-can bus failed" in br.error
    finally:
        far.shutdown()
        with contextlib.suppress(Exception):
            near.shutdown()


@pytest.mark.parametrize(("flag", "value"), [("--bitrate", "0"), ("--bitrate", "5"), ("--data-bitrate", "0")])
def test_fswemu_hub_refuses_a_bit_rate_the_scenarios_would_refuse(tmp_path: Path, flag: str, value: str) -> None:
    from conftest import fswemu

    r = fswemu("hub", str(tmp_path / "bus.sock"), flag, value, timeout=30)
    assert r.returncode == 2 and f"argument {flag}: {value}: must be 10,000 to" in r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "bus.sock").exists()


@pytest.mark.parametrize("value", ["-5", "0", "2000000"])
def test_fswemu_bridge_refuses_a_bit_rate_no_can_controller_runs_at(tmp_path: Path, value: str) -> None:
    from conftest import fswemu

    r = fswemu("bridge", str(tmp_path / "bus.sock"), "--interface", "virtual", "--bitrate", value, timeout=30)
    assert r.returncode == 2 and f"argument --bitrate: {value}: must be 10,000 to" in r.stderr
    assert "Traceback" not in r.stderr


# -- faults belong to a run ----------------------------------------------------------------------


def _inject(node: BusNode, **fault: Any) -> dict[str, Any]:
    return control(node, "inject", fault=fault, can_id=0x100)


def test_a_fault_is_refused_on_a_bus_without_a_run_and_ends_with_its_run(bus: Bus) -> None:
    tool = bus.node("fswemu-inject", role="monitor")
    other = bus.node("python-can")
    reply = _inject(tool, kind="drop", message="AIR_RATES", duration_s=0.2)
    assert not reply["ok"] and "no run on this bus" in reply["error"]
    plant = bus.node("plant")
    crash = control(tool, "inject", fault={"kind": "overrun", "task": "lateral_law", "extra_us": 10})
    assert not crash["ok"] and crash["error"] == "overrun is the fsw's, and no fsw is on the bus"
    fsw = bus.node("fsw")
    # armed before the start, "at once" is the run's time 0, whatever an earlier run left on the wire
    bus.hub.model.free_at_ns = 3_000_000_000
    reply = _inject(tool, kind="drop", message="AIR_RATES", duration_s=0.2)
    assert reply["ok"] and reply["at_s"] == 0
    control(fsw, "broadcast", message={"op": "start", "epoch_ns": 0})
    plant.send_packet(pack_frames(plant.node_id, [frame(1_000_000_000, 0x200)]))
    recv_frames(fsw)
    past = _inject(tool, kind="drop", message="AIR_RATES", at_s=0.5)
    assert not past["ok"] and "at 0.5 s is past: the bus is at 1.00013 s" in past["error"]
    assert _inject(tool, kind="drop", message="AIR_RATES", at_s=1.5)["ok"]
    assert len(bus.hub.faults.faults) == 1  # the first ended with the frame at 1 s
    fsw.close()
    plant.close()
    control(other, "stats")  # a round trip: both leaves are handled
    assert bus.hub.faults.faults == [] and not bus.hub.run_started


def test_a_node_fault_s_owner_answers_the_requester_through_the_hub(bus: Bus) -> None:
    # the plant refuses what it cannot act on (a message it does not send): the requester hears it, not only the log
    tool = bus.node("fswemu-inject", role="monitor")
    plant = bus.node("plant")
    bus.node("fsw")
    tool.control("inject", fault={"kind": "stale", "message": "ROBOT_JOINTS"}, id="t1")
    forwarded = unpack_json(recv_type(plant.sock, PKT_CONTROL, TIMEOUT))
    assert forwarded["op"] == "inject" and isinstance(forwarded["req"], int)
    plant.control("inject_result", req=forwarded["req"], ok=False, owner="plant", error="does not send it")
    reply = unpack_json(recv_type(tool.sock, PKT_CONTROL, TIMEOUT))
    assert reply == {"op": "inject", "ok": False, "owner": "plant", "error": "does not send it", "id": "t1"}
    # an owner that never answers (an older node): handed over, said to be unconfirmed, after the hub's wait
    tool.control("inject", fault={"kind": "stale", "message": "AIR_RATES"}, id="t2")
    reply = unpack_json(recv_type(tool.sock, PKT_CONTROL, TIMEOUT))
    assert reply == {"op": "inject", "ok": True, "owner": "plant", "unconfirmed": True, "id": "t2"}
    assert not bus.hub._awaiting
    late = unpack_json(recv_type(plant.sock, PKT_CONTROL, TIMEOUT))  # the second request, answered too late
    plant.control("inject_result", req=late["req"], ok=True, owner="plant", at_s=0.0)
    tool.control("stats", id="s")
    assert unpack_json(recv_type(tool.sock, PKT_CONTROL, TIMEOUT))["op"] == "stats"  # the late answer went nowhere


def test_an_identical_bus_fault_is_not_armed_twice(bus: Bus) -> None:
    # a retried request (its answer lost) armed the same fault again: a babble at double rate, frames dropped twice
    tool = bus.node("fswemu-inject", role="monitor")
    bus.node("plant")
    bus.node("fsw")
    assert _inject(tool, kind="drop", message="AIR_RATES", at_s=1.5, duration_s=0.2)["ok"]
    again = _inject(tool, kind="drop", message="AIR_RATES", at_s=1.5, duration_s=0.2)
    assert not again["ok"] and "is already armed: an identical fault is not armed twice" in again["error"]
    assert _inject(tool, kind="drop", message="AIR_RATES", at_s=1.6, duration_s=0.2)["ok"]  # another window
    assert len(bus.hub.faults.faults) == 2


def test_a_hub_started_without_handshake_ids_keeps_bus_faults_off_the_built_in_handshake(bus: Bus) -> None:
    # 'fswemu hub' passes none: a bus_off of a node must not take its FRAME_DONE (or SYNC) off the bus
    from bus.catalogue import load_catalogue

    cat = load_catalogue()
    assert bus.hub.faults.handshake == {cat.message("SYNC").frame_id, cat.message("FRAME_DONE").frame_id}
    tool = bus.node("fswemu-inject", role="monitor")
    plant = bus.node("plant")
    fsw = bus.node("fsw")
    assert control(tool, "inject", fault={"kind": "bus_off", "node": "fsw", "at_s": 0.0, "duration_s": 1.0})["ok"]
    control(fsw, "broadcast", message={"op": "start", "epoch_ns": 0})
    fsw.send_packet(pack_frames(fsw.node_id, [frame(1000, cat.message("FRAME_DONE").frame_id), frame(1000, 0x300)]))
    _n, got = recv_frames(plant)
    assert [f.can_id for f in got] == [cat.message("FRAME_DONE").frame_id]  # the flight frame is lost, not the answer


def test_an_inject_request_may_name_the_run_s_handshake_and_it_ends_with_the_run(bus: Bus) -> None:
    default = bus.hub.faults.handshake
    tool = bus.node("fswemu-inject", role="monitor")
    plant = bus.node("plant")
    bad = control(tool, "inject", fault={"kind": "sync_lost"}, handshake_ids="16")
    assert not bad["ok"] and bad["error"] == "inject: handshake_ids must be a list of CAN IDs"
    drop = {"kind": "drop", "message": "AIR_RATES"}
    reply = control(tool, "inject", fault=drop, can_id=0x100, handshake_ids=[17, 2033])
    assert reply["ok"] and bus.hub.faults.handshake == {17, 2033}
    plant.close()
    control(tool, "stats")  # a round trip: the leave is handled
    assert bus.hub.faults.handshake == default


def test_a_babble_longer_than_the_hub_builds_is_refused_not_cut(bus: Bus) -> None:
    tool = bus.node("fswemu-inject", role="monitor")
    bus.node("plant")
    reply = control(tool, "inject", fault={"kind": "babble", "duration_s": 100.0})
    assert not reply["ok"] and "duration_s = 100 is a babble of 740740 frames; the hub builds at most" in reply["error"]
    assert control(tool, "inject", fault={"kind": "babble", "duration_s": 20.0})["ok"]
