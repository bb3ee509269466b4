"""A CAN bus between processes on one machine: python-can frames as UDP datagrams on
127.0.0.1, one socket per member, every frame sent to each peer.

The HIL bench runs its simulated drives in a process of their own (as a real bench's
drives are separate hardware): python-can's virtual bus lives in one interpreter, and
python-can's ``udp_multicast`` needs a multicast-capable loopback, which a container's
often is not. A datagram holds one frame: the sender's wall-clock stamp (s, the same
clock for every process of the machine, as the virtual bus stamps a frame when sent), the
arbitration id, flags, the data length and up to 64 data bytes.
"""

from __future__ import annotations

import select
import socket
import struct
import time
from collections.abc import Sequence

import can

_HEAD = struct.Struct("<dIBB")  # stamp s, arbitration id, flags, length
_EXTENDED, _REMOTE, _ERROR, _FD = 1, 2, 4, 8


def pack(msg: can.Message, stamp: float) -> bytes:
    flags = (
        (_EXTENDED if msg.is_extended_id else 0)
        | (_REMOTE if msg.is_remote_frame else 0)
        | (_ERROR if msg.is_error_frame else 0)
        | (_FD if msg.is_fd else 0)
    )
    data = bytes(msg.data)
    return _HEAD.pack(stamp, msg.arbitration_id, flags, msg.dlc) + data


def unpack(datagram: bytes, channel: str) -> can.Message | None:
    """The frame of ``datagram``; ``None`` for a datagram that is not one (counted by the
    bus, never raised into canopen's notifier)."""
    if len(datagram) < _HEAD.size or len(datagram) > _HEAD.size + 64:
        return None
    stamp, arbitration_id, flags, dlc = _HEAD.unpack_from(datagram)
    data = datagram[_HEAD.size :]
    try:
        return can.Message(
            timestamp=stamp,
            arbitration_id=arbitration_id,
            is_extended_id=bool(flags & _EXTENDED),
            is_remote_frame=bool(flags & _REMOTE),
            is_error_frame=bool(flags & _ERROR),
            is_fd=bool(flags & _FD),
            dlc=dlc,
            data=data,
            channel=channel,
            is_rx=True,
            check=True,
        )
    except (ValueError, TypeError):
        return None


class UdpCanBus(can.BusABC):
    """One member of a loopback UDP CAN bus: bound to ``127.0.0.1:port`` (0: any free
    port, see :attr:`port`), sending every frame to each of ``peers`` (ports). Frames
    from anyone else are dropped (:attr:`refused`), as are datagrams that are no frame
    (:attr:`malformed`)."""

    def __init__(
        self,
        channel: str = "udpcan",
        *,
        port: int = 0,
        peers: Sequence[int] = (),
        can_filters: can.typechecking.CanFilters | None = None,
        **kwargs: object,
    ) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self._sock.bind(("127.0.0.1", port))
        self._sock.setblocking(False)
        self.port: int = self._sock.getsockname()[1]
        self.peers: list[int] = list(peers)
        self.channel_info = f"UDP CAN bus on 127.0.0.1:{self.port}"
        self._channel = channel
        self.malformed = 0
        self.refused = 0
        super().__init__(channel, can_filters=can_filters, **kwargs)

    def connect(self, peers: Sequence[int]) -> None:
        """Send to ``peers`` from now on (the other members' :attr:`port`)."""
        self.peers = list(peers)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        datagram = pack(msg, time.time())
        for peer in self.peers:
            try:
                self._sock.sendto(datagram, ("127.0.0.1", peer))
            except BlockingIOError:  # the peer's buffer is full: a lost frame, as on CAN
                continue
            except OSError as exc:
                raise can.CanOperationError(f"{self.channel_info}: {exc}") from exc

    def pending(self) -> bool:
        """A frame waits to be read."""
        readable, _, _ = select.select([self._sock], [], [], 0.0)
        return bool(readable)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        end = None if timeout is None else time.monotonic() + timeout
        while True:
            try:
                datagram, (host, peer) = self._sock.recvfrom(_HEAD.size + 64)
            except BlockingIOError:
                left = None if end is None else max(0.0, end - time.monotonic())
                if left == 0.0:
                    return None, False
                try:
                    readable, _, _ = select.select([self._sock], [], [], left)
                except (OSError, ValueError):  # shut down meanwhile
                    return None, False
                if not readable:
                    return None, False
                continue
            except OSError:  # shut down: nothing more comes (no busy loop in a notifier)
                time.sleep(min(0.05, timeout if timeout is not None else 0.05))
                return None, False
            if host != "127.0.0.1" or (self.peers and peer not in self.peers):
                self.refused += 1
                continue
            msg = unpack(datagram, self._channel)
            if msg is None:
                self.malformed += 1
                continue
            return msg, False

    def fileno(self) -> int:
        return self._sock.fileno()

    def shutdown(self) -> None:
        super().shutdown()
        self._sock.close()
