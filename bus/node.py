"""A bus node's connection to the hub: join, send one packet per instant, receive packets.

Used by the plant and the flight-software processes (and the benchmarks). It knows the wire
format and nothing of messages or time: callers give simulation-time stamps.
"""

from __future__ import annotations

import contextlib
import socket
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from bus.wire import (
    MAX_PACKET,
    PKT_BYE,
    PKT_CONTROL,
    PKT_HELLO,
    PKT_WELCOME,
    WireError,
    pack_frames,
    pack_json,
    unpack_json,
)

SOCKET_BUFFER = 4 * 1024 * 1024


class BusConnectionError(ConnectionError):
    pass


# How long a run's processes wait for the hub to answer their HELLO: it is up already (the runner waited for it),
# but on a loaded machine (a test suite and a compiler beside it) its answer has taken over 5 s.
BUS_CONNECT_TIMEOUT_S = 30.0


class BusNode:
    """One participant on a hub channel (role 'node') or a passive tap (role 'monitor')."""

    def __init__(
        self,
        channel: str | Path,
        name: str,
        *,
        role: str = "node",
        receive_own: bool = False,
        node_id: int | None = None,
        connect_timeout_s: float = 5.0,
    ) -> None:
        self.channel = str(channel)
        self.name = name
        self.role = role
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        with contextlib.suppress(OSError):
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SOCKET_BUFFER)
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, SOCKET_BUFFER)
        self.sock.settimeout(connect_timeout_s)
        try:
            self.sock.connect(self.channel)
        except FileNotFoundError:
            self.sock.close()
            raise BusConnectionError(
                f"no bus at {self.channel} (is a hub running? start one with 'fswemu hub PATH')"
            ) from None
        except OSError as exc:
            self.sock.close()
            raise BusConnectionError(f"cannot join the bus at {self.channel}: {exc.strerror or exc}") from None
        hello: dict[str, object] = {"name": name, "role": role, "receive_own": receive_own}
        if node_id is not None:
            hello["node_id"] = node_id
        self.sock.sendall(pack_json(PKT_HELLO, hello))
        try:
            reply = self.sock.recv(MAX_PACKET)
        except TimeoutError:
            self.sock.close()
            raise BusConnectionError(f"the hub at {self.channel} did not answer within {connect_timeout_s} s") from None
        if not reply or reply[0] != PKT_WELCOME:
            self.sock.close()
            raise BusConnectionError(f"the hub at {self.channel} refused {name!r}")
        welcome = unpack_json(reply)
        if "refused" in welcome:
            self.sock.close()
            raise BusConnectionError(f"the hub at {self.channel} refused {name!r}: {welcome['refused']}")
        self.node_id: int = int(welcome["node_id"])
        self.bitrate: int = int(welcome["bitrate"])
        self.data_bitrate: int = int(welcome["data_bitrate"])
        self.hub_pid: int = int(welcome.get("pid", 0))
        self.nodes: dict[int, str] = {int(k): v for k, v in welcome.get("nodes", {}).items()}
        self.nodes[self.node_id] = name
        self.sock.settimeout(None)
        self._send = self.sock.send
        self._recv = self.sock.recv

    def fileno(self) -> int:
        return self.sock.fileno()

    def send_frames(self, frames: Sequence[tuple[int, int, int, bytes]]) -> None:
        """One packet: (tq_ns, can_id, flags, data) of every frame queued at one instant."""
        self._send(pack_frames(self.node_id, frames))

    def send_packet(self, packet: bytes) -> None:
        self._send(packet)

    def recv_packet(self) -> bytes:
        """Next packet (blocking unless the socket has a timeout); b'' when the hub has gone."""
        try:
            return self._recv(MAX_PACKET)
        except ConnectionResetError:
            return b""

    def wait_for_start(self, timeout_s: float = 60.0) -> dict[str, Any]:
        """Block until the run's start signal (a broadcast CONTROL 'start'); returns it."""
        self.sock.settimeout(timeout_s)
        try:
            while True:
                pkt = self._recv(MAX_PACKET)
                if not pkt:
                    raise BusConnectionError("the hub closed the bus before the run started")
                if pkt[0] == PKT_CONTROL:
                    msg = unpack_json(pkt)
                    if msg.get("op") == "start":
                        return msg
        except TimeoutError:
            raise BusConnectionError(f"no start signal within {timeout_s:g} s") from None
        finally:
            self.sock.settimeout(None)

    def control(self, op: str, **kw: Any) -> None:
        self._send(pack_json(PKT_CONTROL, {"op": op, **kw}))

    def settimeout(self, timeout: float | None) -> None:
        self.sock.settimeout(timeout)

    def close(self) -> None:
        """Leave politely: say BYE, and read what is still queued for us first, so that the hub is not
        told 'connection reset' (Linux reports that before the last packets this node sent)."""
        with contextlib.suppress(OSError):
            self._send(pack_json(PKT_BYE, {}))
        with contextlib.suppress(OSError):
            self.sock.setblocking(False)
            while self.sock.recv(MAX_PACKET):
                pass
        with contextlib.suppress(OSError):
            self.sock.close()


__all__ = ["BusConnectionError", "BusNode", "WireError"]
