"""python-can interface ``fswemu``: any python-can or cantools tool on the user-space bus.

Registered under the ``can.interface`` entry point, so that::

    can.Bus(interface="fswemu", channel="/path/to/bus.sock")
    python -m can.logger -i fswemu -c /path/to/bus.sock -f run.asc
    cantools monitor -i fswemu -c /path/to/bus.sock bus/catalogue.dbc

work unchanged. Message timestamps are simulation time in seconds (the hub's delivery time),
so a log taken in lockstep lines up with the run's MCAP. Frames sent from python-can are queued
"now" in bus time and timed by the hub like any other node's.
"""

from __future__ import annotations

import contextlib
import select
from collections import deque
from typing import Any

import can
from can import BusABC, CanInitializationError, CanOperationError, Message

from bus.node import BusConnectionError, BusNode
from bus.timing import FD_LENGTHS
from bus.wire import (
    FLAG_BRS,
    FLAG_ERROR,
    FLAG_ESI,
    FLAG_EXTENDED,
    FLAG_FD,
    FLAG_REMOTE,
    FRAME_HEADER,
    FRAME_HEADER_SIZE,
    PACKET_HEADER_SIZE,
    PKT_FRAMES,
    TQ_NOW,
    pack_frames,
)


class FswemuBus(BusABC):
    """A node on an fswemu hub. ``channel`` is the hub's socket path."""

    def __init__(
        self,
        channel: Any = None,
        receive_own_messages: bool = False,
        name: str = "python-can",
        fd: bool = True,
        monitor: bool | str = False,
        **kwargs: Any,
    ) -> None:
        if not channel:
            raise CanInitializationError("the fswemu interface needs channel=<hub socket path>")
        self.channel_info = f"fswemu hub {channel}"
        self.channel = str(channel)
        # a monitor only listens: the hub batches its frames and holds a slow one's backlog apart from the nodes
        # (a string from a command line's --monitor=true)
        self._monitor = monitor if isinstance(monitor, bool) else str(monitor).lower() in ("1", "true", "yes")
        try:
            self._node = BusNode(
                self.channel, name, role="monitor" if self._monitor else "node", receive_own=receive_own_messages
            )
        except BusConnectionError as exc:
            raise CanInitializationError(str(exc)) from exc
        self._sock = self._node.sock
        self._sock.setblocking(False)
        self._pending: deque[Message] = deque()
        self._fd = fd
        super().__init__(channel=channel, **kwargs)
        self._can_protocol = can.CanProtocol.CAN_FD if fd else can.CanProtocol.CAN_20

    def fileno(self) -> int:
        return self._sock.fileno()

    def _recv_internal(self, timeout: float | None) -> tuple[Message | None, bool]:
        if self._pending:
            return self._pending.popleft(), False
        try:
            ready, _, _ = select.select([self._sock], [], [], timeout)
        except (OSError, ValueError) as exc:
            raise CanOperationError(f"fswemu bus: {exc}") from exc
        if not ready:
            return None, False
        while True:
            try:
                pkt = self._sock.recv(65536)
            except BlockingIOError:
                break
            except OSError as exc:
                raise CanOperationError(f"fswemu bus: {exc}") from exc
            if not pkt:
                raise CanOperationError(f"fswemu bus: the hub at {self.channel} closed the bus")
            if pkt[0] == PKT_FRAMES:
                self._pending.extend(self._messages(pkt))
        if self._pending:
            return self._pending.popleft(), False
        return None, False

    def _messages(self, pkt: bytes) -> list[Message]:
        out = []
        count = pkt[2] | (pkt[3] << 8)
        off = PACKET_HEADER_SIZE
        for _ in range(count):
            if off + FRAME_HEADER_SIZE > len(pkt):
                break
            t_ns, _tq, _seq, can_id, flags, length, sender, _r = FRAME_HEADER.unpack_from(pkt, off)
            off += FRAME_HEADER_SIZE
            data = pkt[off : off + length]
            off += length
            out.append(
                Message(
                    timestamp=t_ns / 1e9,
                    arbitration_id=can_id,
                    is_extended_id=bool(flags & FLAG_EXTENDED),
                    is_remote_frame=bool(flags & FLAG_REMOTE),
                    is_error_frame=bool(flags & FLAG_ERROR),
                    is_fd=bool(flags & FLAG_FD),
                    bitrate_switch=bool(flags & FLAG_BRS),
                    error_state_indicator=bool(flags & FLAG_ESI),
                    dlc=length,
                    data=data,
                    channel=self.channel,
                    is_rx=sender != self._node.node_id,  # our own, echoed with receive_own_messages
                )
            )
        return out

    def send(self, msg: Message, timeout: float | None = None) -> None:
        if self._is_shutdown:
            raise CanOperationError(f"fswemu bus: {self.channel} is shut down")
        if self._monitor:
            raise CanOperationError("fswemu bus: opened as a monitor (monitor=True), which only listens")
        # what no CAN controller puts on a wire is refused here, by name, not forwarded to every node
        top = 0x1FFFFFFF if msg.is_extended_id else 0x7FF
        if not 0 <= msg.arbitration_id <= top:
            kind = "29-bit" if msg.is_extended_id else "11-bit"
            raise CanOperationError(f"arbitration id {msg.arbitration_id:#x} is not a {kind} CAN identifier")
        if not msg.is_fd and (msg.bitrate_switch or msg.error_state_indicator):
            raise CanOperationError("bit rate switch and error state indicator exist in CAN FD frames only")
        if msg.is_fd and msg.is_remote_frame:
            raise CanOperationError("CAN FD has no remote frames")
        flags = (
            (FLAG_EXTENDED if msg.is_extended_id else 0)
            | (FLAG_REMOTE if msg.is_remote_frame else 0)
            | (FLAG_ERROR if msg.is_error_frame else 0)
            | (FLAG_FD if msg.is_fd else 0)
            | (FLAG_BRS if msg.bitrate_switch else 0)
            | (FLAG_ESI if msg.error_state_indicator else 0)
        )
        if msg.is_fd and not self._fd:
            raise CanOperationError("CAN FD frame on a bus opened with fd=False")
        data = bytes(msg.data) if not msg.is_remote_frame else b""
        limit = 64 if msg.is_fd else 8
        if len(data) > limit:
            raise CanOperationError(
                f"{len(data)} data bytes: at most {limit} in a {'CAN FD' if msg.is_fd else 'classic'} frame"
            )
        if msg.is_fd and len(data) not in FD_LENGTHS:
            raise CanOperationError(f"{len(data)} data bytes: a CAN FD frame carries one of {FD_LENGTHS}")
        try:
            self._sock.setblocking(True)
            if timeout is not None:
                self._sock.settimeout(timeout)
            self._sock.send(pack_frames(self._node.node_id, [(TQ_NOW, msg.arbitration_id, flags, data)]))
        except TimeoutError as exc:
            raise can.CanOperationError("fswemu bus: send timed out") from exc
        except OSError as exc:
            raise CanOperationError(f"fswemu bus: {exc}") from exc
        finally:
            self._sock.setblocking(False)

    def shutdown(self) -> None:
        super().shutdown()
        with contextlib.suppress(OSError):
            self._sock.setblocking(True)
        self._node.close()

    @staticmethod
    def _detect_available_configs() -> list[can.typechecking.AutoDetectedConfig]:
        return []


__all__ = ["FswemuBus"]
