"""A simulated ATI Net F/T on 127.0.0.1: answers RDT requests (start/stop streaming,
software bias) and streams one record per plant step with the plant's handle force."""

from __future__ import annotations

import contextlib
import socket
import threading

from controller.hardware.netft import (
    CMD_SET_SOFTWARE_BIAS,
    CMD_START_REALTIME,
    CMD_STOP,
    RDT_HEADER,
    RECORD,
    REQUEST,
)


class SimNetFT:
    """Listens on ``127.0.0.1:port`` (0: any free port, see :attr:`address`)."""

    def __init__(self, port: int = 0) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.address: tuple[str, int] = self.sock.getsockname()
        self.client: tuple[str, int] | None = None
        self.streaming = False
        self.frozen = False  # a stuck sensor: stops sending, says nothing
        self.bias = (0, 0, 0, 0, 0, 0)
        self.counts = (0, 0, 0, 0, 0, 0)
        self.rdt_sequence = 0
        self.ft_sequence = 0
        self.commands: list[int] = []
        self._halt = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="sim-netft", daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        self.sock.settimeout(0.2)
        while not self._halt.is_set():
            try:
                data, peer = self.sock.recvfrom(64)
            except (TimeoutError, OSError):
                continue
            if len(data) != REQUEST.size:
                continue
            header, command, _count = REQUEST.unpack(data)
            if header != RDT_HEADER:
                continue
            self.commands.append(command)
            if command == CMD_START_REALTIME:
                self.client, self.streaming = peer, True
                self.send()  # the first record at once
            elif command == CMD_STOP:
                self.streaming = False
            elif command == CMD_SET_SOFTWARE_BIAS:
                self.bias = self.counts

    def update(self, counts: tuple[int, int, int, int, int, int]) -> None:
        """A new measurement (raw counts, before the software bias); sent when streaming."""
        self.counts = counts
        self.ft_sequence += 1
        self.send()

    def send(self) -> None:
        client = self.client
        if not self.streaming or self.frozen or client is None:
            return
        self.rdt_sequence += 1
        values = [c - b for c, b in zip(self.counts, self.bias, strict=True)]
        record = RECORD.pack(self.rdt_sequence, self.ft_sequence, 0, *values)
        with contextlib.suppress(OSError):
            self.sock.sendto(record, client)

    def close(self) -> None:
        self._halt.set()
        self._thread.join(timeout=1.0)
        self.sock.close()
