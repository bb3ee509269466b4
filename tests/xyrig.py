"""An xy gantry rig that is only its messages, for the server's, the 3D view's and the
dashboard's tests before the runtime drives a gantry: a real Zenoh peer listening on a
loopback port publishes the rig's ``Status`` (``kinematics='xy'``, its ``workspace``) at 5 Hz
and its ``LiveState`` at 25 Hz, the hand going round the exercise's path."""

from __future__ import annotations

import math
import threading
import time
import uuid
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any

import zenoh

from controller.law.presets import SIM_DEFAULT
from controller.protocol import Exercise, RigKeys, encode
from controller.protocol.live import LiveState
from controller.protocol.messages import LoopStats, Status
from controller.protocol.transport import zenoh_config
from tests.ports import free_port

#: The example gantry's reach (controller/hardware/examples/xy-gantry.toml), m.
WORKSPACE = (-0.25, 0.25, 0.25, 0.65)
RATE_HZ = 1000.0


@dataclass
class FakeXYRig:
    """Publishes an xy rig's status and latest state until closed (``with`` or ``close``).
    ``state``/``session_id`` may be changed while it runs (a session "running" on it)."""

    rig: str = "rig-xy"
    workspace: tuple[float, float, float, float] | None = WORKSPACE
    exercise: Exercise = field(default_factory=lambda: Exercise(center=(0.0, 0.45)))
    state: str = "idle"
    session_id: str = ""
    #: Link lengths the latest state carries (the runtime may send any): the views must not
    #: draw them for an xy rig.
    arm: tuple[float, float] = (0.4, 0.4)
    endpoint: str = field(default_factory=lambda: f"tcp/127.0.0.1:{free_port()}")
    statuses: int = 0
    _halt: threading.Event = field(default_factory=threading.Event)
    _session: Any = None
    _thread: threading.Thread | None = None

    def __enter__(self) -> FakeXYRig:
        self._session = zenoh.open(zenoh_config("peer", listen=[self.endpoint]))
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, daemon=True, name=f"fake-{self.rig}")
        self._thread.start()
        return self

    def __exit__(self, *exc: type[BaseException] | BaseException | TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        self._halt.set()
        if self._thread is not None:
            self._thread.join(5.0)
        if self._session is not None:
            self._session.close()
            self._session = None

    def hand(self, t: float) -> tuple[float, float]:
        """The hand at rig time ``t`` (s): on the exercise's circle (m)."""
        (cx, cy), (r, _) = self.exercise.center, self.exercise.size
        phi = 2.0 * math.pi * t / self.exercise.period
        return (cx + r * math.cos(phi), cy + r * math.sin(phi))

    def _status(self, seq: int, t: float) -> Status:
        loop = LoopStats(
            rate_hz=RATE_HZ, ticks=seq, period_mean_us=1000.0, jitter_p50_us=5.0,
            jitter_p99_us=20.0, jitter_max_us=40.0, overruns=0, queue_depth=0,
            dropped_samples=0, frames_sent=seq // 50, frames_held=0, malformed_messages=0,
        )  # fmt: skip
        return Status(
            rig=self.rig, state=self.state, session_id=self.session_id, seq=seq, t=t,
            params={"a_h": 0.03}, exercise=self.exercise, loop=loop, kinematics="xy",
            workspace=self.workspace,
        )  # fmt: skip

    def _live(self, seq: int, t: float) -> LiveState:
        x = self.hand(t)
        return LiveState(
            rig=self.rig, session_id=self.session_id, state=self.state, seq=seq, t=t,
            wall=time.time(), q=x, x=x, x_des=self.hand(t + 0.05), f_h=(1.0, 0.5),
            f_allowed=(0.5, 0.2), region=0, flags=0, a_h=0.03, a_r=0.05, a_t=0.07,
            arm=self.arm,
        )  # fmt: skip

    def _run(self) -> None:
        keys = RigKeys(self.rig)
        next_status = 0.0
        while not self._halt.wait(0.04):
            t = time.monotonic() - self._t0
            seq = int(t * RATE_HZ)
            if t >= next_status:
                next_status = t + 0.2
                self._session.put(keys.status, encode(self._status(seq, t)))
                self.statuses += 1
            self._session.put(keys.state, encode(self._live(seq, t)))


def stored_session(app: Any, patient_id: int, rig: str = "rig-xy") -> str:
    """A completed session of ``patient_id`` on ``rig``, without samples, in ``app``'s
    database (its live page and its replay open): its id."""
    from server.db import utcnow
    from server.sessions.models import SessionState, TherapySession

    sid = str(uuid.uuid4())
    with app.state.db.writer() as db:
        now = utcnow()
        db.add(
            TherapySession(
                id=sid, patient_id=patient_id, rig_id=rig, exercise=Exercise().model_dump(),
                params=SIM_DEFAULT.replace(a_h=0.03).to_dict(),
                state=SessionState.COMPLETED.value, reason="test", created_at=now,
                started_at=now, ended_at=now, created_by="tina",
            )
        )  # fmt: skip
        db.commit()
    return sid
