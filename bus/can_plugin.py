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
import os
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
        # (a string from a command line's --bus-kwargs monitor=true)
        self._monitor = monitor if isinstance(monitor, bool) else str(monitor).lower() in ("1", "true", "yes")
        self._name = name
        self._receive_own = receive_own_messages
        try:
            self._node = BusNode(
                self.channel, name, role="monitor" if self._monitor else "node", receive_own=receive_own_messages
            )
        except BusConnectionError as exc:
            raise CanInitializationError(str(exc)) from exc
        # the hub's bus model times every frame at its own rates: a bit rate asked for and not flown is refused
        for key, flag, have in (
            ("bitrate", "--bitrate", self._node.bitrate),
            ("data_bitrate", "--data-bitrate", self._node.data_bitrate),
        ):
            want = kwargs.get(key)
            if want is None:
                continue
            try:
                same = int(want) == have
            except (TypeError, ValueError):
                same = False
            if not same:
                self._node.close()
                raise CanInitializationError(
                    f"the hub at {self.channel} runs at {key} {have} bit/s, not {want!r} "
                    f"(start it with 'fswemu hub PATH {flag} N', or leave {key} out)"
                )
        self._sock = self._node.sock
        self._sock.setblocking(False)
        # One packet carries several frames (a monitor's batch, a node's frames of one instant): those not yet
        # returned wait here, and ``_flag`` (an eventfd) is readable while they do. fileno() is an epoll of the
        # socket and the flag, so that select() on the bus, and asyncio's add_reader in can.Notifier (one recv(0)
        # a wake-up), see frames already read as well as those still in the socket.
        self._pending: deque[Message] = deque()
        self._flag = os.eventfd(0, os.EFD_NONBLOCK | os.EFD_CLOEXEC)
        self._flagged = False
        self._ready = select.epoll()
        self._ready.register(self._sock.fileno(), select.EPOLLIN)
        self._ready.register(self._flag, select.EPOLLIN)
        self._ended: str | None = None  # why the hub connection is over; raised once the frames before it are out
        self._fd = fd
        super().__init__(channel=channel, **kwargs)
        self._can_protocol = can.CanProtocol.CAN_FD if fd else can.CanProtocol.CAN_20

    @property
    def state(self) -> can.BusState:
        """ERROR once the hub has gone, PASSIVE for a monitor (it only listens), else ACTIVE."""
        if self._ended is not None:
            return can.BusState.ERROR
        return can.BusState.PASSIVE if self._monitor else can.BusState.ACTIVE

    @state.setter
    def state(self, new_state: can.BusState) -> None:
        """PASSIVE: listen only, as a monitor (can.logger --passive); ACTIVE: a node again. The hub knows the
        role from the connection, so a change joins anew: the frames already received are kept."""
        if new_state == self.state:
            return
        if self._ended is not None or self._is_shutdown or new_state not in (can.BusState.ACTIVE, can.BusState.PASSIVE):
            raise CanOperationError(f"fswemu bus: cannot go {new_state.name} from {self.state.name}")
        monitor = new_state == can.BusState.PASSIVE
        try:
            role = "monitor" if monitor else "node"
            node = BusNode(self.channel, self._name, role=role, receive_own=self._receive_own)
        except BusConnectionError as exc:
            raise CanOperationError(f"fswemu bus: {exc}") from exc
        # what the old connection has already received is delivered first (the new one may repeat the last
        # moment's frames: a duplicate rather than a gap)
        self._read_socket()
        self._ended = None  # the old connection's end, not the bus's
        if self._pending and not self._flagged:
            os.eventfd_write(self._flag, 1)
            self._flagged = True
        self._ready.unregister(self._sock.fileno())
        self._node.close()
        self._node, self._sock, self._monitor = node, node.sock, monitor
        self._sock.setblocking(False)
        self._ready.register(self._sock.fileno(), select.EPOLLIN)

    def fileno(self) -> int:
        return -1 if self._is_shutdown else self._ready.fileno()

    def _pop(self) -> Message:
        msg = self._pending.popleft()
        if self._pending:
            if not self._flagged:
                with contextlib.suppress(OSError):  # shut down meanwhile, from another thread
                    os.eventfd_write(self._flag, 1)
                self._flagged = True
        elif self._flagged:
            with contextlib.suppress(OSError):
                os.eventfd_read(self._flag)
            self._flagged = False
        return msg

    def _recv_internal(self, timeout: float | None) -> tuple[Message | None, bool]:
        if self._pending:
            return self._pop(), False
        if self._ended is not None:
            raise CanOperationError(self._ended)
        try:
            # the flag too: nothing is pending here, so it is readable only when shutdown() wakes this wait
            ready, _, _ = select.select([self._sock.fileno(), self._flag], [], [], timeout)
        except (OSError, ValueError) as exc:
            raise CanOperationError(self._why_over(f"fswemu bus: {exc}")) from exc
        if self._is_shutdown:
            raise CanOperationError(self._why_over(""))
        if not ready:
            return None, False
        self._read_socket()
        # the frames that came before the end are delivered first: a logger stopping on the error has them all
        if self._pending:
            return self._pop(), False
        if self._ended is not None:
            raise CanOperationError(self._ended)
        return None, False

    def _read_socket(self) -> None:
        """Every packet the socket holds now into ``_pending``; the end of the connection into ``_ended``."""
        while True:
            try:
                pkt = self._sock.recv(65536)
            except BlockingIOError:
                return
            except OSError as exc:
                self._ended = self._why_over(f"fswemu bus: {exc}")
                return
            if not pkt:
                self._ended = self._why_over(f"fswemu bus: the hub at {self.channel} closed the bus")
                return
            if pkt[0] == PKT_FRAMES:
                self._pending.extend(self._messages(pkt))

    def _why_over(self, text: str) -> str:
        # shutdown() from another thread ends a recv() waiting here: that is no failure of the hub
        return f"fswemu bus: {self.channel} is shut down" if self._is_shutdown else text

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
        except (TimeoutError, BlockingIOError) as exc:  # BlockingIOError: timeout=0 and the hub's queue full
            raise can.CanOperationError("fswemu bus: send timed out") from exc
        except (BrokenPipeError, ConnectionResetError) as exc:
            self._ended = f"fswemu bus: the hub at {self.channel} closed the bus"
            raise CanOperationError(self._ended) from exc
        except OSError as exc:
            raise CanOperationError(f"fswemu bus: {exc}") from exc
        finally:
            self._sock.setblocking(False)

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        with contextlib.suppress(OSError):
            os.eventfd_write(self._flag, 1)  # a recv() waiting in another thread returns: "is shut down"
        with contextlib.suppress(OSError):
            self._sock.setblocking(True)
        self._node.close()
        self._ready.close()
        with contextlib.suppress(OSError):
            os.close(self._flag)

    @staticmethod
    def _detect_available_configs() -> list[can.typechecking.AutoDetectedConfig]:
        return []


__all__ = ["FswemuBus"]
