"""Bridge between an fswemu hub and any python-can bus (SocketCAN vcan0/can0, a USB adapter, ...).

``fswemu bridge PATH --interface socketcan --can-channel vcan0`` joins the hub as a node and
copies frames both ways, so tools and real controllers on a SocketCAN (or other) bus see the
emulated flight software's traffic, and their frames reach it. It is a realtime construct: the
other side has no simulation time, so frames coming from it are queued at the bus's current time.
"""

from __future__ import annotations

import contextlib
import select
import threading
from typing import Any

import can

from bus.node import BusConnectionError, BusNode
from bus.wire import (
    FLAG_BRS,
    FLAG_ERROR,
    FLAG_ESI,
    FLAG_EXTENDED,
    FLAG_FD,
    FLAG_REMOTE,
    PKT_FRAMES,
    TQ_NOW,
    iter_frames,
    pack_frames,
)


def _flags(msg: can.Message) -> int:
    return (
        (FLAG_EXTENDED if msg.is_extended_id else 0)
        | (FLAG_REMOTE if msg.is_remote_frame else 0)
        | (FLAG_ERROR if msg.is_error_frame else 0)
        | (FLAG_FD if msg.is_fd else 0)
        | (FLAG_BRS if msg.bitrate_switch else 0)
        | (FLAG_ESI if msg.error_state_indicator else 0)
    )


class Bridge:
    def __init__(self, channel: str, bus: can.BusABC, name: str = "bridge") -> None:
        self.node = BusNode(channel, name)
        self.bus = bus
        self.running = False
        self.to_can = 0
        self.to_hub = 0
        self.error: str | None = None  # why the bridge stopped, when one side failed
        self._failed = threading.Event()
        self._lock = threading.Lock()

    def _fail(self, why: str) -> None:
        if self.error is None:
            self.error = why
        self._failed.set()

    def _from_can(self) -> None:
        try:
            while self.running:
                msg = self.bus.recv(timeout=0.2)
                if msg is None:
                    continue
                data = b"" if msg.is_remote_frame else bytes(msg.data)
                pkt = pack_frames(self.node.node_id, [(TQ_NOW, msg.arbitration_id, _flags(msg), data)])
                with self._lock:
                    self.node.send_packet(pkt)
                self.to_hub += 1
        except (can.CanError, OSError) as exc:
            # one side gone: the bridge stops whole, not half (a thread's traceback, the hub side still copying)
            self._fail(f"the python-can bus failed: {exc}")
        except BusConnectionError as exc:
            self._fail(f"the hub failed: {exc}")

    def serve(self, stop: threading.Event | None = None) -> None:
        """Copy frames until the hub goes away (or ``stop`` is set)."""
        self.running = True
        reader = threading.Thread(target=self._from_can, name="bridge-from-can", daemon=True)
        reader.start()
        sock = self.node.sock
        try:
            while (stop is None or not stop.is_set()) and not self._failed.is_set():
                ready, _, _ = select.select([sock], [], [], 0.2)
                if not ready:
                    continue
                pkt = self.node.recv_packet()
                if not pkt:
                    break
                if pkt[0] != PKT_FRAMES:
                    continue
                for f in iter_frames(pkt):
                    msg = can.Message(
                        arbitration_id=f.can_id,
                        data=f.data,
                        is_extended_id=bool(f.flags & FLAG_EXTENDED),
                        is_remote_frame=bool(f.flags & FLAG_REMOTE),
                        is_error_frame=bool(f.flags & FLAG_ERROR),
                        is_fd=bool(f.flags & FLAG_FD),
                        bitrate_switch=bool(f.flags & FLAG_BRS),
                        error_state_indicator=bool(f.flags & FLAG_ESI),
                        dlc=len(f.data),
                    )
                    try:
                        self.bus.send(msg)
                    except (can.CanError, OSError) as exc:
                        self._fail(f"the python-can bus failed: {exc}")
                        break
                    self.to_can += 1
        finally:
            self.running = False
            reader.join(timeout=1.0)
            with contextlib.suppress(Exception):
                self.node.close()


class BridgeError(RuntimeError):
    """The bridge stopped because one of its sides failed (the message says which, and why)."""


def run_bridge(channel: str, interface: str, can_channel: str, **bus_kwargs: Any) -> int:
    bus = can.Bus(interface=interface, channel=can_channel, **bus_kwargs)
    bridge: Bridge | None = None
    try:
        bridge = Bridge(channel, bus, name=f"bridge-{interface}")
        bridge.serve()
    except KeyboardInterrupt:
        pass
    finally:
        with contextlib.suppress(Exception):
            bus.shutdown()
    if bridge is not None and bridge.error is not None:
        raise BridgeError(f"{bridge.error} ({bridge.to_can} frames to {interface}, {bridge.to_hub} to the hub)")
    return 0
