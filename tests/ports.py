"""Ports for the tests' listeners, handed out without a race.

Binding port 0 and releasing it (the usual trick) races: the kernel may give that very
port to the next outgoing connection of any process (a Zenoh client's, a browser's) before
the test binds it. These ports come from below Linux's ephemeral range (32768–60999 by
default, ``/proc/sys/net/ipv4/ip_local_port_range``), which the kernel never hands out on
its own, one after the other in this process, each checked free on TCP and UDP; each test
process starts in a block of its own (by its pid), so test runs side by side rarely meet.
"""

from __future__ import annotations

import itertools
import os
import socket
import threading

_LOW, _HIGH = 20_000, 32_000  # below the ephemeral range
_BLOCK = 400
_lock = threading.Lock()
_start = _LOW + (os.getpid() % ((_HIGH - _LOW) // _BLOCK)) * _BLOCK
_next = itertools.chain(range(_start, _HIGH), range(_LOW, _start))


def _free(port: int) -> bool:
    for kind in (socket.SOCK_STREAM, socket.SOCK_DGRAM):
        with socket.socket(socket.AF_INET, kind) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                return False
    return True


def free_port() -> int:
    """A port on 127.0.0.1 free now and never handed out by the kernel by itself."""
    with _lock:
        for port in _next:
            if _free(port):
                return port
    raise RuntimeError(f"no free port left in {_LOW}–{_HIGH} for this test process")
