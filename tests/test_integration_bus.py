"""The virtual bus from the outside: a standalone hub, python-can tools attached unmodified, bad frames."""

from __future__ import annotations

import contextlib
import json
import os
import pty
import select
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest
from conftest import LATERAL, REPO, fswemu, load_json, start_fswemu, stop, wait_for

from tools.runlog.reader import iter_messages


@pytest.fixture
def hub(tmp_path: Path):  # type: ignore[no-untyped-def]
    path = tmp_path / "bus.sock"
    proc = start_fswemu("hub", str(path))
    try:
        wait_for(path.exists, 10, "the hub socket")
        yield path, proc
    finally:
        stop(proc)


def test_hub_socket_is_private(hub: tuple[Path, subprocess.Popen[str]]) -> None:
    path, _ = hub
    assert path.stat().st_mode & 0o777 == 0o600


def _cpu_ticks(pid: int) -> int:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return int(fields[11]) + int(fields[12])  # utime + stime


def _wait_until_idle(pid: int, quiet_s: float, timeout_s: float) -> None:
    """Until the process has used no CPU for ``quiet_s`` (or ``timeout_s`` has passed)."""
    end = time.monotonic() + timeout_s
    last, since = _cpu_ticks(pid), time.monotonic()
    while time.monotonic() < end:
        time.sleep(0.05)
        now = _cpu_ticks(pid)
        if now != last:
            last, since = now, time.monotonic()
        elif time.monotonic() - since >= quiet_s:
            return


def test_unmodified_python_can_logger_records_a_run(tmp_path: Path, hub: tuple[Path, subprocess.Popen[str]]) -> None:
    path, _ = hub
    asc = tmp_path / "bus.asc"
    logger = subprocess.Popen(
        [sys.executable, "-m", "can.logger", "-i", "fswemu", "-c", str(path), "-f", str(asc)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
    )
    try:
        wait_for(asc.exists, 20, "can.logger to open its file")
        time.sleep(0.3)
        out = tmp_path / "run"
        r = fswemu("run", str(LATERAL), "--out", str(out), "--duration", "2", "--channel", str(path), "-q")
        assert r.returncode == 0, r.stderr
        s = load_json(out / "summary.json")
        assert s["pids"]["hub"] is None  # the run joined the existing hub
        expected = s["bus"]["frames"]

        def counted() -> int:
            lines = asc.read_text().splitlines() if asc.exists() else []
            return sum(1 for ln in lines if " Rx " in ln)

        time.sleep(1.0)
        # Frames it has read but not yet written are lost on SIGINT: on a loaded machine the logger
        # can still be writing a second after the run, so stop it only once it has gone idle.
        _wait_until_idle(logger.pid, quiet_s=0.5, timeout_s=20.0)
    finally:
        stop(logger)  # SIGINT: can.logger closes its file cleanly
    assert counted() == expected == 1406
    rows = [ln.split() for ln in asc.read_text().splitlines() if " Rx " in ln]
    assert rows[0][2] == "10"  # SYNC first; stamps are simulation time (ASC writes them relative to the first)
    assert float(rows[1][0]) - float(rows[0][0]) == pytest.approx(135e-6)  # one 8-byte frame at 1 Mbit/s
    assert float(rows[-1][0]) == pytest.approx(1.99 + 945e-6 - 135e-6)  # FRAME_DONE 199: 7th frame of its tick


def test_malformed_frames_are_counted_logged_and_survived(
    tmp_path: Path, hub: tuple[Path, subprocess.Popen[str]]
) -> None:
    path, _ = hub
    out = tmp_path / "run"
    run = start_fswemu("run", str(LATERAL), "--out", str(out), "--duration", "150", "--channel", str(path), "-q")
    try:
        wait_for(lambda: (out / "run.mcap").exists() and (out / "run.mcap").stat().st_size > 100_000, 30,
                 "the run to start")
        with can.Bus(interface="fswemu", channel=str(path)) as bus:
            bus.send(can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False))  # unknown ID
            bus.send(can.Message(arbitration_id=0x100, data=b"\x01\x02\x03", is_extended_id=False))  # AIR_RATES, DLC 3
            bus.send(can.Message(arbitration_id=0x1ABCDE, data=b"", is_extended_id=True))  # unknown extended ID
        _o, err = run.communicate(timeout=120)
    finally:
        stop(run)
    assert run.returncode == 0, err
    s = load_json(out / "summary.json")
    c = s["counters"]
    assert c["malformed_frames"] == 3
    assert c["unknown_id_frames"] == 2 and c["bad_length_frames"] == 1
    assert s["frames"] == 15_000  # the flight software never stopped
    events = [json.loads(d) for _t, _l, d in iter_messages(out / "run.mcap", ["/fsw/events"])]
    names = [e["name"] for e in events]
    assert names.count("unknown_id") == 2 and names.count("bad_length") == 1
    bad = next(e for e in events if e["name"] == "bad_length")
    assert "AIR_RATES" in bad["message"] and "3 data bytes" in bad["message"]


def test_python_can_round_trip_through_the_hub(hub: tuple[Path, subprocess.Popen[str]]) -> None:
    path, _ = hub
    with can.Bus(interface="fswemu", channel=str(path)) as a, can.Bus(interface="fswemu", channel=str(path)) as b:
        a.send(can.Message(arbitration_id=0x200, data=bytes(range(8)), is_extended_id=False))
        a.send(can.Message(arbitration_id=0x18DAF110, data=bytes(range(12)), is_extended_id=True, is_fd=True,
                           bitrate_switch=True))
        m1 = b.recv(timeout=5)
        m2 = b.recv(timeout=5)
        assert m1 is not None and m2 is not None
        assert (m1.arbitration_id, bytes(m1.data), m1.is_extended_id) == (0x200, bytes(range(8)), False)
        assert m2.is_fd and m2.bitrate_switch and m2.is_extended_id and bytes(m2.data) == bytes(range(12))
        assert m2.timestamp > m1.timestamp  # the second frame waited for the first on the wire
        assert a.recv(timeout=0.2) is None  # no echo unless receive_own_messages
        assert m1.is_rx
    with can.Bus(interface="fswemu", channel=str(path), receive_own_messages=True) as own:
        own.send(can.Message(arbitration_id=0x201, data=bytes(8), is_extended_id=False))
        echo = own.recv(timeout=5)
        assert echo is not None and echo.arbitration_id == 0x201 and not echo.is_rx  # our own frame, not received
    with pytest.raises(can.CanOperationError, match="is shut down"):
        own.send(can.Message(arbitration_id=0x201, data=bytes(8), is_extended_id=False))
    # a listener that joins as a monitor: batched, its backlog apart from the nodes', and it cannot send
    with can.Bus(interface="fswemu", channel=str(path), monitor=True) as tap, \
            can.Bus(interface="fswemu", channel=str(path)) as talker:
        talker.send(can.Message(arbitration_id=0x202, data=bytes(8), is_extended_id=False))
        heard = tap.recv(timeout=5)
        assert heard is not None and heard.arbitration_id == 0x202 and heard.is_rx
        with pytest.raises(can.CanOperationError, match="opened as a monitor"):
            tap.send(can.Message(arbitration_id=0x203, data=bytes(8), is_extended_id=False))


def test_select_and_asyncio_notifier_see_every_frame_of_a_packet(hub: tuple[Path, subprocess.Popen[str]]) -> None:
    """Frames that came in one packet (a monitor's batch, a node's frames of one instant) wake select() on the
    bus, and can.Notifier's asyncio reader (one recv(0) a wake-up), until the last one is returned."""
    import asyncio

    from bus.node import BusNode
    from bus.wire import TQ_NOW

    path, _ = hub
    ids = list(range(0x300, 0x305))
    with can.Bus(interface="fswemu", channel=str(path)) as rx, can.Bus(interface="fswemu", channel=str(path)) as rx2:
        src = BusNode(path, "five-at-once")
        try:
            src.send_frames([(TQ_NOW, i, 0, bytes(8)) for i in ids])  # one packet of five frames
            got = []
            while True:
                ready, _, _ = select.select([rx], [], [], 2.0)
                if not ready:
                    break
                m = rx.recv(0)
                if m is not None:
                    got.append(m.arbitration_id)
                    if len(got) == len(ids):
                        break
            assert got == ids

            async def listen() -> list[int]:
                reader = can.AsyncBufferedReader()
                notifier = can.Notifier(rx2, [reader], loop=asyncio.get_running_loop())
                try:
                    return [(await asyncio.wait_for(reader.get_message(), 5.0)).arbitration_id for _ in ids]
                finally:
                    notifier.stop()

            assert asyncio.run(listen()) == ids
        finally:
            src.close()


def test_python_can_when_the_hub_goes_away_or_the_bus_is_shut_down(tmp_path: Path) -> None:
    """The frames that arrived before the hub went away are returned before the error that says so; shutdown()
    from another thread ends a recv() waiting there with 'is shut down', not a hub failure."""
    import threading

    path = tmp_path / "bus.sock"
    proc = start_fswemu("hub", str(path))
    try:
        wait_for(path.exists, 10, "the hub socket")
        with can.Bus(interface="fswemu", channel=str(path), receive_own_messages=True) as bus:
            for i in (0x10, 0x11):
                bus.send(can.Message(arbitration_id=i, data=b"a", is_extended_id=False))
            wait_for(lambda: select.select([bus], [], [], 0)[0] != [], 10, "the echoes")
            stop(proc)  # the hub goes away with the echoes read by nobody yet
            assert [m.arbitration_id for m in (bus.recv(5), bus.recv(5))] == [0x10, 0x11]  # type: ignore[union-attr]
            with pytest.raises(can.CanOperationError, match="closed the bus"):
                bus.recv(5)
            with pytest.raises(can.CanOperationError, match="closed the bus"):
                bus.send(can.Message(arbitration_id=0x12, data=b"a", is_extended_id=False))
            assert bus.state == can.BusState.ERROR
        path = tmp_path / "bus2.sock"
        proc = start_fswemu("hub", str(path))
        wait_for(path.exists, 10, "the hub socket")
        waiting = can.Bus(interface="fswemu", channel=str(path))
        outcome: list[object] = []

        def receive() -> None:
            try:
                outcome.append(waiting.recv(timeout=None))
            except can.CanOperationError as exc:
                outcome.append(exc)

        t = threading.Thread(target=receive, daemon=True)
        t.start()
        time.sleep(0.3)
        waiting.shutdown()
        t.join(10)
        assert not t.is_alive()
        assert len(outcome) == 1 and "is shut down" in str(outcome[0])
    finally:
        stop(proc)


def test_python_can_bitrate_and_state_are_the_hubs(hub: tuple[Path, subprocess.Popen[str]]) -> None:
    """A bit rate the hub does not fly is refused by name (the bus model times frames at the hub's); the state
    is ACTIVE for a node, PASSIVE for a monitor, and setting it (can.logger --active / --passive) makes the bus
    that; python-can's command lines pass the plugin's own options as --bus-kwargs monitor=true."""
    from bus.node import BusNode

    path, _ = hub
    with pytest.raises(can.CanInitializationError, match="runs at bitrate 1000000 bit/s, not 500000"):
        can.Bus(interface="fswemu", channel=str(path), bitrate=500000)
    with pytest.raises(can.CanInitializationError, match="runs at data_bitrate 2000000 bit/s, not 5000000"):
        can.Bus(interface="fswemu", channel=str(path), data_bitrate=5000000)
    with can.Bus(interface="fswemu", channel=str(path), bitrate=1000000, data_bitrate=2000000) as node, \
            can.Bus(interface="fswemu", channel=str(path), monitor=True) as tap, \
            can.Bus(interface="fswemu", channel=str(path)) as talker:
        assert (node.state, tap.state) == (can.BusState.ACTIVE, can.BusState.PASSIVE)
        node.state = can.BusState.ACTIVE
        talker.send(can.Message(arbitration_id=0x210, data=bytes(8), is_extended_id=False))
        wait_for(lambda: select.select([node], [], [], 0)[0] != [], 10, "the frame")
        node.state = can.BusState.PASSIVE  # joins anew as a monitor, the frame already here kept
        assert node.state == can.BusState.PASSIVE
        with pytest.raises(can.CanOperationError, match="opened as a monitor"):
            node.send(can.Message(arbitration_id=0x211, data=bytes(8), is_extended_id=False))
        talker.send(can.Message(arbitration_id=0x212, data=bytes(8), is_extended_id=False))
        first, second = node.recv(5), node.recv(5)
        assert first is not None and second is not None and (first.arbitration_id, second.arbitration_id) == (
            0x210, 0x212,
        )
        tap.state = can.BusState.ACTIVE
        tap.send(can.Message(arbitration_id=0x213, data=bytes(8), is_extended_id=False))
        heard = talker.recv(5)
        assert heard is not None and heard.arbitration_id == 0x213
    for args in (["--active"], ["--passive"], ["--bus-kwargs", "monitor=true"]):
        logger = subprocess.Popen(
            [sys.executable, "-m", "can.logger", "-i", "fswemu", "-c", str(path), *args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        try:
            assert logger.stdout is not None
            line = ""
            ready, _, _ = select.select([logger.stdout], [], [], 20)
            while ready and "Connected to" not in line:
                line = logger.stdout.readline()
                if not line:
                    break
            assert "Connected to FswemuBus" in line, f"{args}: {logger.stderr.read() if logger.poll() else ''}"
            probe = BusNode(path, "probe")  # the nodes the hub lists: a monitor is not one
            probe.close()
            assert ("python-can" in probe.nodes.values()) == (args == ["--active"]), args
        finally:
            stop(logger)

def test_a_frame_no_can_controller_could_send_is_refused_and_never_stops_the_hub(
    hub: tuple[Path, subprocess.Popen[str]],
) -> None:
    from bus.wire import FLAG_FD, TQ_NOW, pack_frames

    path, proc = hub
    with can.Bus(interface="fswemu", channel=str(path)) as a, can.Bus(interface="fswemu", channel=str(path)) as b:
        with pytest.raises(can.CanOperationError, match="a CAN FD frame carries one of"):
            a.send(can.Message(arbitration_id=0x10, data=bytes(9), is_fd=True))
        for bad, says in (
            (can.Message(arbitration_id=0x1234, is_extended_id=False), "0x1234 is not a 11-bit CAN identifier"),
            (can.Message(arbitration_id=0x3FFFFFFF, is_extended_id=True), "is not a 29-bit CAN identifier"),
            (can.Message(arbitration_id=-1, is_extended_id=False, check=False), "-0x1 is not a 11-bit"),
            (can.Message(arbitration_id=0x10, bitrate_switch=True), "exist in CAN FD frames only"),
            (can.Message(arbitration_id=0x10, is_fd=True, is_remote_frame=True, check=False), "no remote frames"),
        ):
            with pytest.raises(can.CanOperationError, match=says):
                a.send(bad)
        assert a.protocol == can.CanProtocol.CAN_FD
        # the same frame past the plugin, straight on the hub's socket: dropped as malformed, the hub serves on
        a._sock.send(pack_frames(a._node.node_id, [(TQ_NOW, 0x10, FLAG_FD, bytes(9))]))  # type: ignore[attr-defined]
        a.send(can.Message(arbitration_id=0x200, data=bytes(8), is_extended_id=False))
        m = b.recv(timeout=5)
        assert m is not None and m.arbitration_id == 0x200 and proc.poll() is None


def test_cantools_monitor_attaches_to_a_running_bus(tmp_path: Path, hub: tuple[Path, subprocess.Popen[str]]) -> None:
    path, _ = hub
    cantools_bin = shutil.which("cantools", path=str(Path(sys.executable).parent))
    assert cantools_bin, "cantools is a pinned dependency"
    out = tmp_path / "run"
    run = start_fswemu("run", str(LATERAL), "--out", str(out), "--duration", "60", "--channel", str(path), "-q",
                       "--mode", "realtime")
    pid, fd = pty.fork()
    if pid == 0:  # child: cantools monitor on a terminal of its own
        os.environ["TERM"] = "xterm"
        os.execv(cantools_bin, [cantools_bin, "monitor", "-i", "fswemu", "-c", str(path),
                                str(REPO / "bus" / "catalogue.dbc")])
    seen = b""
    try:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not (b"ACCEL_CMD" in seen and b"AIR_RATES" in seen):
            r, _, _ = select.select([fd], [], [], 0.5)
            if r:
                try:
                    seen += os.read(fd, 65536)
                except OSError:
                    break
        os.write(fd, b"q")
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGTERM)
        os.waitpid(pid, 0)
        os.close(fd)
        stop(run)
    assert b"ACCEL_CMD" in seen and b"AIR_RATES" in seen


@pytest.mark.skipif(not Path("/sys/class/net/vcan0").exists(), reason="no SocketCAN vcan0 on this kernel (user-space "
                    "hub only); see docs/bus.md for running the flight software on vcan0")
def test_socketcan_vcan0_with_python_can() -> None:
    with can.Bus(interface="socketcan", channel="vcan0", receive_own_messages=True) as b:
        b.send(can.Message(arbitration_id=0x7F0, data=b"\0" * 8, is_extended_id=False))
        assert b.recv(timeout=2) is not None


def test_salvage_of_a_log_cut_mid_run(tmp_path: Path, lateral_run: Path) -> None:
    src = lateral_run / "run.mcap"
    data = src.read_bytes()
    cut = tmp_path / "crashed.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    r = fswemu("info", str(cut), "--json")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["complete"] is False and info["topics"]["/fsw/frame"] > 0
    fixed = tmp_path / "fixed.mcap"
    r = fswemu("salvage", str(cut), str(fixed))
    assert r.returncode == 0, r.stderr
    r2 = fswemu("info", str(fixed), "--json")
    info2 = json.loads(r2.stdout)
    assert info2["complete"] is True
    assert info2["topics"] == info["topics"]
    assert "scenario.toml" in info2["attachments"]
    r3 = fswemu("salvage", str(REPO / "README.md"), str(tmp_path / "x.mcap"))
    assert r3.returncode == 2 and "README.md" in r3.stderr


def test_runs_one_after_another_on_one_hub_are_the_same_run(
    tmp_path: Path, hub: tuple[Path, subprocess.Popen[str]]
) -> None:
    # a hub serves run after run: each starts its simulated time at 0, so the same scenario and seed give the
    # same bus traffic on it as on a hub of its own (the second run's SYNC waited behind the first's end)
    path, _proc = hub
    traffic = []
    for k in range(2):
        out = tmp_path / f"run{k}"
        r = fswemu("run", str(LATERAL), "--out", str(out), "--duration", "2", "--channel", str(path), "-q")
        assert r.returncode == 0, r.stderr
        frames = [json.loads(d) for _t, _l, d in iter_messages(out / "run.mcap", ["/can/frames"])]
        traffic.append([(f["t_ns"], f["id"], f["data"]) for f in frames])
    assert traffic[0] and traffic[1] == traffic[0]
    assert traffic[1][0][0] == 135_000  # the first SYNC at the end of its own 135 µs on the wire


def test_a_second_run_on_a_busy_hub_is_refused(tmp_path: Path, hub: tuple[Path, subprocess.Popen[str]]) -> None:
    path, _proc = hub
    first = start_fswemu("run", str(LATERAL), "--out", str(tmp_path / "a"), "--duration", "600", "--channel", str(path),
                         "-q")
    try:
        wait_for(lambda: (tmp_path / "a" / "run.json").exists(), 30, "the first run to start")
        time.sleep(1.0)
        r = fswemu("run", str(LATERAL), "--out", str(tmp_path / "b"), "--duration", "2", "--channel", str(path), "-q",
                   timeout=60)
        assert r.returncode == 1 and "already carries a run" in r.stderr and "one run per bus" in r.stderr
    finally:
        stop(first)


def test_a_hub_on_another_bit_rate_than_the_scenario_is_refused(tmp_path: Path) -> None:
    # the hub times every frame: at 20 kbit/s a lateral run's sensors came 3.7 s late, and its summary's load
    # was computed at the scenario's 1 Mbit/s (9.5 %); the run does not start on such a bus
    path = tmp_path / "slow.sock"
    proc = start_fswemu("hub", str(path), "--bitrate", "20000")
    try:
        wait_for(path.exists, 10, "the hub socket")
        r = fswemu("run", str(LATERAL), "--out", str(tmp_path / "o"), "--duration", "1", "--channel", str(path), "-q")
        assert r.returncode == 2 and "Traceback" not in r.stderr
        assert "that hub runs at 20000 bit/s (data phase 2000000), the scenario's [bus] at 1000000" in r.stderr
        assert not (tmp_path / "o" / "run.mcap").exists()
        r = fswemu("run", str(LATERAL), "--out", str(tmp_path / "o"), "--duration", "1", "--channel", str(path), "-q",
                   "--set", "bus.bitrate=20000")
        assert r.returncode == 0, r.stderr
    finally:
        stop(proc)


SPAMMER = """
import sys, time, can
with can.Bus(interface="fswemu", channel=sys.argv[1]) as bus:
    end = time.monotonic() + 30  # ends by itself
    while time.monotonic() < end:
        bus.send(can.Message(arbitration_id=0x7F0, data=bytes(8), is_extended_id=False))
        time.sleep(0.001)
"""


def test_frames_from_before_a_run_are_not_in_its_log(tmp_path: Path, hub: tuple[Path, subprocess.Popen[str]]) -> None:
    # another client talks on a hub that carried a 5 s run: what it sent before the next run's start carries the
    # bus's earlier time (~5 s) and is not that run's traffic; a 1 s run's log holds only its own second
    path, _proc = hub
    r = fswemu("run", str(LATERAL), "--out", str(tmp_path / "first"), "--duration", "5", "--channel", str(path), "-q")
    assert r.returncode == 0, r.stderr
    spam = subprocess.Popen([sys.executable, "-c", SPAMMER, str(path)], cwd=REPO, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(1.0)
        out = tmp_path / "second"
        r = fswemu("run", str(LATERAL), "--out", str(out), "--duration", "1", "--channel", str(path), "-q")
        assert r.returncode == 0, r.stderr
    finally:
        stop(spam)
    t = [json.loads(d)["t_ns"] for _t, _l, d in iter_messages(out / "run.mcap", ["/can/frames"])]
    assert t and min(t) >= 0 and max(t) < 1_100_000_000
    events = [json.loads(d) for _t, _l, d in iter_messages(out / "run.mcap", ["/run/events"])]
    (before,) = [e for e in events if e["name"] == "frames_before_start"]
    assert int(before["message"].split()[0]) > 0 and "are not in this log" in before["message"]


def test_a_data_phase_slower_than_the_nominal_rate_is_refused(tmp_path: Path) -> None:
    r = fswemu("hub", str(tmp_path / "b.sock"), "--bitrate", "1000000", "--data-bitrate", "500000", timeout=30)
    assert r.returncode == 2 and "--data-bitrate 500000 is below --bitrate 1000000" in r.stderr
    assert not (tmp_path / "b.sock").exists()
