"""An ATI Net F/T compatible force/torque sensor over its RDT protocol (UDP, port 49152).

RDT (ATI document 9620-05-NET FT, "Raw Data Transfer"): a request is 8 bytes, big-endian
``uint16 header = 0x1234, uint16 command, uint32 sample_count`` (0 = stream until told to
stop); commands 0x0000 stop streaming, 0x0002 start real-time streaming, 0x0042 set the
software bias. Each record is 36 bytes, big-endian ``uint32 rdt_sequence, uint32
ft_sequence, uint32 status, int32 Fx, Fy, Fz, Tx, Ty, Tz`` in counts (divide by the
sensor's counts per force / per torque).

:class:`NetFT` is polled once per tick, never blocks: it drains the socket to the newest
record. Freshness is the caller's contract with the law: :meth:`NetFT.read` raises
:class:`StaleForce` once ``stale_ticks`` polls in a row brought no new record, so the law
never runs on a stale force. Another sensor (CAN, analogue) offers the same ``read``.
"""

from __future__ import annotations

import contextlib
import socket
import struct
from typing import NamedTuple, Protocol

RDT_PORT = 49152
RDT_HEADER = 0x1234
CMD_STOP = 0x0000
CMD_START_REALTIME = 0x0002
CMD_SET_SOFTWARE_BIAS = 0x0042
REQUEST = struct.Struct(">HHI")
RECORD = struct.Struct(">III6i")


class ForceSample(NamedTuple):
    """One record: sequence numbers, status word and the six channels in counts."""

    rdt_sequence: int
    ft_sequence: int
    status: int
    counts: tuple[int, int, int, int, int, int]


class StaleForce(RuntimeError):  # noqa: N818 (a condition, as RigFault)
    """No new force reading for too many ticks, or the sensor reports an error."""


class ForceSensor(Protocol):
    """What the rig driver needs from a force sensor."""

    def start(self) -> None: ...

    def read(self) -> ForceSample:
        """The newest sample; raises :class:`StaleForce` when it is too old."""
        ...

    def close(self) -> None: ...


class NetFT:
    """The client of one Net F/T (``address``, ``port``)."""

    def __init__(self, address: str, port: int = RDT_PORT, *, stale_ticks: int = 2) -> None:
        self.address = (address, port)
        self.stale_ticks = stale_ticks
        self._sock: socket.socket | None = None
        self.latest: ForceSample | None = None
        self._since_new = 0
        self._armed = False
        self._checking = False
        self.records = 0
        self.malformed = 0

    @property
    def armed(self) -> bool:
        """Freshness is checked (from the first new record after arming: the rig powered)."""
        return self._armed

    @armed.setter
    def armed(self, on: bool) -> None:
        self._armed = on
        self._checking = self._checking and on

    def open(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 16)
        sock.connect(self.address)
        sock.setblocking(False)
        self._sock = sock

    def _send(self, command: int, count: int = 0) -> None:
        if self._sock is None:
            self.open()
        assert self._sock is not None
        self._sock.send(REQUEST.pack(RDT_HEADER, command, count))

    def start(self) -> None:
        """Start real-time streaming (endless)."""
        self._send(CMD_START_REALTIME, 0)

    def bias(self) -> None:
        """Ask the sensor to zero its readings at the present load (software bias)."""
        self._send(CMD_SET_SOFTWARE_BIAS, 0)

    def stop(self) -> None:
        self._send(CMD_STOP, 0)

    def wait_first(self, timeout: float = 1.0) -> ForceSample:
        """Block until a record arrives (at start-up, before the loop)."""
        assert self._sock is not None
        self._sock.settimeout(timeout)
        try:
            while True:
                try:
                    data = self._sock.recv(512)
                except TimeoutError:
                    raise StaleForce(
                        f"force sensor at {self.address[0]}:{self.address[1]} sends nothing "
                        f"within {timeout:g} s of the start command"
                    ) from None
                if len(data) >= RECORD.size:
                    sample = self._decode(data)
                    self.latest = sample
                    return sample
        finally:
            self._sock.setblocking(False)

    @staticmethod
    def _decode(data: bytes) -> ForceSample:
        r = RECORD.unpack_from(data, len(data) - RECORD.size)  # the newest of a batch
        return ForceSample(r[0], r[1], r[2], (r[3], r[4], r[5], r[6], r[7], r[8]))

    def read(self) -> ForceSample:
        """Drain the socket; the newest record, or :class:`StaleForce`."""
        sock = self._sock
        assert sock is not None
        newest: bytes | None = None
        while True:
            try:
                data = sock.recv(512)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # ICMP port unreachable: nothing listens there
                raise StaleForce(f"force sensor unreachable ({exc.strerror or exc})") from None
            if len(data) >= RECORD.size and len(data) % RECORD.size == 0:
                newest = data
            else:
                self.malformed += 1
        if newest is not None:
            sample = self._decode(newest)
            if self.latest is None or sample.rdt_sequence != self.latest.rdt_sequence:
                self.latest = sample
                self.records += 1
                self._since_new = 0
                self._checking = self._armed
                if sample.status & 0x80000000:  # the sensor's error summary bit
                    raise StaleForce(f"force sensor reports status 0x{sample.status:08X}")
                return sample
        self._since_new += 1
        if self.latest is None:
            raise StaleForce("no force reading yet")
        if self._checking and self._since_new > self.stale_ticks:
            raise StaleForce(
                f"force reading {self._since_new} ticks old (limit {self.stale_ticks}; last RDT "
                f"sequence {self.latest.rdt_sequence})"
            )
        return self.latest

    def close(self) -> None:
        if self._sock is not None:
            with contextlib.suppress(OSError):
                self.stop()
            self._sock.close()
            self._sock = None
