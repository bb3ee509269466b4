"""The HIL bench in a process of its own, as a real bench's drives are hardware of their own.

In one interpreter the simulated drives and the controller's loop share the interpreter
lock: every SYNC is three thread hand-overs (loop → the bench's notifier → the
controller's notifier → loop), each of which can wait for the lock on a loaded machine.
Here the drives, the plant and the simulated Net F/T run in a child process (a fresh
interpreter: the parent may already run Zenoh's threads), joined to the controller by a
:class:`~controller.hardware.twin.udpcan.UdpCanBus` on 127.0.0.1 and the sensor's own UDP
protocol. The controller's side is the same canopen stack on a python-can bus; it cannot
tell the difference. The child outlives a frozen controller (the drives' heartbeat
consumers keep watching) and ends with its parent (its stdin closes).

A few handles reach into the child as JSON lines over its stdin and stdout (the true hand,
faults to inject, the SYNC statistics); tests that need the devices' insides use
:class:`~controller.hardware.twin.bench.HilBench` in-process.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import select
import subprocess
import sys
import threading
from typing import IO, Any

import numpy as np

from controller.hardware.rigfile import RigFile
from controller.hardware.twin.udpcan import UdpCanBus

#: s, how long the child may take to import, compile and bring its devices up
START_TIMEOUT_S = 120.0
#: s, how long a handle waits for the child's answer
CALL_TIMEOUT_S = 10.0


class BenchError(RuntimeError):
    """The bench's process failed to start or to answer."""


def _send(out: IO[str], *message: Any) -> None:
    out.write(json.dumps(message) + "\n")
    out.flush()


def serve(rig: RigFile, patient: str, seed: int, controller_port: int) -> int:
    """The child: the bench on a UDP CAN bus, answering the parent's calls (JSON lines on
    stdin, answers on stdout) until it says ``close`` or goes (stdin closes)."""
    from controller.hardware.twin.bench import HilBench

    out = os.fdopen(os.dup(sys.stdout.fileno()), "w")
    sys.stdout = sys.stderr  # nothing else may write into the answers
    bus = UdpCanBus("hil-bench", peers=[controller_port])
    try:
        bench = HilBench(rig, patient=patient, seed=seed, bus=bus)
    except Exception as exc:  # reported to the parent in words
        _send(out, "error", f"{type(exc).__name__}: {exc}")
        bus.shutdown()
        return 1
    _send(out, "ready", bus.port, list(bench.sensor_address))
    try:
        for line in sys.stdin:
            try:
                name, args = json.loads(line)
            except ValueError:
                _send(out, "error", "not a call")
                continue
            if name == "close":
                _send(out, "ok", None)
                break
            try:
                _send(out, "ok", _call(bench, name, args))
            except Exception as exc:
                _send(out, "error", f"{type(exc).__name__}: {exc}")
    finally:  # the parent is gone or done: so is the robot's power
        bench.close()
        bus.shutdown()
    return 0


def _call(bench: Any, name: str, args: tuple[Any, ...]) -> Any:
    if name == "hand":
        return [float(v) for v in bench.hand()]
    if name == "speed":
        return bench.speed()
    if name == "sync_jitter_us":
        return bench.sync_jitter_us()
    if name == "counters":
        return {
            "steps": bench.steps,
            "free_steps": bench.free_steps,
            "beats": bench.beats,
            "beat_delay_s": bench.beat_delay,
            "malformed": bench.bus.malformed,
        }
    if name == "drive_fault":
        axis, code = args
        bench.drives[int(axis)].fault(int(code))
        return None
    if name == "drive_states":
        return [d.state for d in bench.drives]
    if name == "freeze_sensor":
        bench.sensor.frozen = bool(args[0])
        return None
    raise ValueError(f"no bench handle {name!r}")


class BenchProcess:
    """The simulated devices of ``rig`` in a child process. Give :attr:`controller_bus`
    and :attr:`sensor_address` to the controller's driver, as with :class:`HilBench`."""

    def __init__(self, rig: RigFile, *, patient: str = "passive", seed: int = 0) -> None:
        self.controller_bus = UdpCanBus("hil-controller")
        self._lock = threading.Lock()
        argv = [
            sys.executable,
            "-m",
            "controller.hardware.twin.host",
            "--controller-port",
            str(self.controller_bus.port),
            "--patient",
            patient,
            "--seed",
            str(seed),
        ]
        self.process = subprocess.Popen(
            argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1
        )
        try:
            assert self.process.stdin is not None
            self.process.stdin.write(rig.model_dump_json() + "\n")
            self.process.stdin.flush()
            reply = self._answer(START_TIMEOUT_S, "start")
            if reply[0] != "ready":
                raise BenchError(f"the HIL bench did not start: {reply[1]}")
        except BaseException:
            self.close()
            raise
        _, port, address = reply
        self.controller_bus.connect([int(port)])
        self.sensor_address: tuple[str, int] = (str(address[0]), int(address[1]))

    def _answer(self, timeout: float, what: str) -> list[Any]:
        out = self.process.stdout
        assert out is not None
        ready, _, _ = select.select([out], [], [], timeout)
        line = out.readline() if ready else ""
        if not line:
            code = self.process.poll()
            raise BenchError(
                f"the HIL bench did not answer {what!r}"
                + (f" (it exited with {code})" if code is not None else f" within {timeout:g} s")
            )
        reply: list[Any] = json.loads(line)
        return reply

    def call(self, name: str, *args: Any) -> Any:
        """Run handle ``name`` in the child and return its answer."""
        with self._lock:
            try:
                assert self.process.stdin is not None
                self.process.stdin.write(json.dumps([name, list(args)]) + "\n")
                self.process.stdin.flush()
            except (BrokenPipeError, OSError) as exc:
                raise BenchError(f"the HIL bench is gone ({exc})") from None
            status, value = self._answer(CALL_TIMEOUT_S, name)
        if status != "ok":
            raise BenchError(str(value))
        return value

    def hand(self) -> np.ndarray:
        """True hand position, m."""
        return np.asarray(self.call("hand"), dtype=np.float64)

    def speed(self) -> float:
        """True joint speed norm, rad/s."""
        return float(self.call("speed"))

    def sync_jitter_us(self) -> dict[str, float]:
        """SYNC period statistics (µs) as the drives received them."""
        return dict(self.call("sync_jitter_us"))

    def close(self) -> None:
        if self.process.poll() is None:
            with contextlib.suppress(Exception):
                self.call("close")
            with contextlib.suppress(Exception):
                assert self.process.stdin is not None
                self.process.stdin.close()
            try:
                self.process.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=5.0)
        for stream in (self.process.stdin, self.process.stdout):
            with contextlib.suppress(Exception):
                if stream is not None:
                    stream.close()
        self.controller_bus.shutdown()

    def __enter__(self) -> BenchProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def main() -> int:
    parser = argparse.ArgumentParser(
        description="the HIL bench's devices (started by BenchProcess)"
    )
    parser.add_argument("--controller-port", type=int, required=True)
    parser.add_argument("--patient", default="passive")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rig = RigFile.model_validate_json(sys.stdin.readline())
    return serve(rig, args.patient, args.seed, args.controller_port)


if __name__ == "__main__":
    sys.exit(main())
