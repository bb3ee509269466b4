"""The per-tick logic of a rig controller: read → step → write → record, plus the state
machine, the watchdog and bumpless configuration changes. No timing and no network here:
:mod:`controller.runtime.loop` calls :meth:`ControlCore.tick` at the control rate and the
Zenoh link feeds :meth:`submit_command` / :meth:`submit_config` from its own threads.

States: ``idle`` (enabled, damping only, telemetry streaming), ``running`` (a session's
exercise under the law), ``stopped`` (a latched safety stop or fault: damping plus model
compensation) and ``estop`` (latched emergency stop: damping only). ``reset`` returns a
latched rig to ``idle``.
"""

from __future__ import annotations

import math
import queue
import threading
from collections import deque
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from controller.arm.planar2 import TwoLinkArm
from controller.law import LawParams, ParameterError, radii, region_of
from controller.law.fast2dof import (
    N_IN,
    N_OUT,
    OUT_FALLOWED,
    OUT_FSAT,
    OUT_KAPPA,
    OUT_R,
    OUT_REGION,
    OUT_SECTOR,
    OUT_TSAT,
    OUT_W,
    OUT_X,
    OUT_XD,
    damping2,
    pack,
    step2,
)
from controller.protocol import telemetry as tm
from controller.protocol.messages import (
    Command,
    CommandAck,
    ConfigAck,
    ConfigRequest,
    Event,
    Exercise,
)
from controller.runtime.exercise import ExercisePlan, check_exercise
from controller.runtime.frames import FrameBuilder, FrameRing, SessionJournal
from controller.runtime.rig import Rig, RigReading
from controller.sim.trajectories import Trajectory, TrajectoryError

Vec = NDArray[np.float64]


class State(StrEnum):
    IDLE = "idle"
    RUNNING = "running"
    STOPPED = "stopped"
    ESTOP = "estop"


@dataclass(frozen=True)
class RuntimeLimits:
    """Limits the runtime enforces on its own, whatever the law or the server says.

    torque : N·m per joint, clipped on every write.
    speed : m/s of the hand; above it, a safety stop.
    force : N of measured human force; above it for ``force_samples`` periods in a row, a stop.
    stale_s : s without a new sensor stamp before a fault.
    overrun_streak : consecutive overrun periods before a fault.
    link_policy, link_grace_s : what a running session does when the server's liveliness
        disappears: ``stop`` after ``link_grace_s`` seconds without it (default: a server
        restart does not stop the patient), or ``continue`` recording to the journal.
    """

    torque: tuple[float, float] = (40.0, 25.0)
    speed: float = 2.0
    force: float = 80.0
    force_samples: int = 5
    stale_s: float = 0.005
    overrun_streak: int = 10
    link_policy: Literal["stop", "continue"] = "stop"
    link_grace_s: float = 10.0


class _Outbox(queue.SimpleQueue[Any]):
    """Messages for the sender; putting one wakes it."""

    def __init__(self) -> None:
        super().__init__()
        self.wake = threading.Event()

    def put(self, item: Any, block: bool = True, timeout: float | None = None) -> None:
        super().put(item, block, timeout)
        self.wake.set()


@dataclass
class _Ramp:
    packed: Vec
    theta: Vec
    start_tick: int
    ticks: int


@dataclass
class Counters:
    """What the status message reports besides timing."""

    malformed: int = 0
    dropped_samples: int = 0
    frames_sent: int = 0
    faults: int = 0
    safety_stops: int = 0
    config_applied: int = 0
    config_rejected: int = 0
    extra: dict[str, int] = field(default_factory=dict)


class ControlCore:
    """One rig's control logic. Thread-safe entry points: ``submit_*``, ``server_presence``,
    ``fault``, ``snapshot_status``; everything else runs on the loop thread."""

    def __init__(
        self,
        rig_id: str,
        rig: Rig,
        params: LawParams,
        exercise: Exercise,
        *,
        limits: RuntimeLimits | None = None,
        dt: float = 1e-3,
        journal_dir: Path | None = None,
        frame_size: int = 50,
        handoff_capacity: int = 2000,
        ring_capacity: int = 6000,
    ) -> None:
        if not (1e-4 <= dt <= 0.01):
            raise ValueError(f"dt = {dt!r} s must lie in [0.25 ms, 10 ms]")
        self.rig_id = rig_id
        self.rig = rig
        self.dt = dt
        self.limits = limits or RuntimeLimits()
        self.arm = TwoLinkArm(rig.arm)
        self.params = params
        self.packed = pack(params, rig.arm)
        self.exercise = exercise
        self.trajectory = check_exercise(
            exercise, l1=rig.arm.l1, l2=rig.arm.l2, a_t=radii(params).a_t
        )
        self.theta = self.arm.theta()
        self.state = State.IDLE
        self.stop_reason = ""
        self.session_id = ""
        self.session_first_seq: int | None = None
        self.plan: ExercisePlan | None = None
        self.tau_e = 0.0
        self.seq = 0
        self.ticks = 0
        self.journal_dir = journal_dir
        self.journal: SessionJournal | None = None
        self.journals: dict[str, SessionJournal] = {}
        self.counters = Counters()
        self.builder = FrameBuilder(rig_id, frame_size)
        self.ring = FrameRing(ring_capacity)
        self.handoff: deque[tuple[Any, ...]] = deque()
        self.handoff_capacity = handoff_capacity
        self.outbox: _Outbox = _Outbox()
        self.wake = self.outbox.wake  # set when a frame or a message is ready to send
        self._inbox: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._estop = threading.Event()
        self._lock = threading.Lock()
        self._inp = np.zeros(N_IN)
        self._out = np.zeros(N_OUT)
        self._out_old = np.zeros(N_OUT)
        self._ramp: _Ramp | None = None
        self._last_stamp = -math.inf
        self._stale_since: float | None = None
        self._force_streak = 0
        self._server_seen = False
        self._server_lost_tick: int | None = None
        self._cancel_in_stop = False
        self._last_reading: RigReading | None = None
        self._last_r = 0.0
        self._hold_x: Vec | None = None

    @property
    def running(self) -> bool:
        """A session's exercise is under the law."""
        return self.state is State.RUNNING

    def warm_up(self) -> None:
        """Run every compiled function once on scratch data so the first real tick does not
        pay for loading them."""
        inp = np.zeros(N_IN)
        reading = self.rig.read()
        inp[0:2], inp[2:4] = reading.q, reading.qd
        inp[6:8] = self.arm.fk(reading.q)
        theta = self.theta.copy()
        step2(self.packed, inp, theta, self.dt, np.zeros(N_OUT))
        damping2(self.packed, inp, theta, True)
        ExercisePlan(self.exercise, self.trajectory, inp[6:8]).at(0.0)

    # ------------------------------------------------------------------ thread-safe inputs

    def submit_command(self, command: Command) -> None:
        """Queue a command for the next loop boundary; an emergency stop is also flagged so
        the very next tick acts on it."""
        if command.kind == "estop":
            self._estop.set()
        self._inbox.put(command)

    def submit_config(self, request: ConfigRequest) -> None:
        """Validate a configuration request again (the law's own bounds, the exercise against
        the workspace) and queue it, or reject it now with the reason."""
        try:
            params = self.params.replace(**(request.params.changes() if request.params else {}))
            trajectory: Trajectory | None = None
            if request.exercise is not None:
                if self.state is State.RUNNING:
                    raise ValueError("the exercise cannot change during a session; stop it first")
                trajectory = check_exercise(
                    request.exercise, l1=self.rig.arm.l1, l2=self.rig.arm.l2, a_t=radii(params).a_t
                )
            elif params != self.params:
                check_exercise(
                    self.exercise, l1=self.rig.arm.l1, l2=self.rig.arm.l2, a_t=radii(params).a_t
                )
            if self.state is State.RUNNING and self._last_r > radii(params).a_r:
                raise ValueError(
                    f"the hand is {self._last_r * 100:.1f} cm from the desired point, beyond the "
                    f"new a_r = {radii(params).a_r * 100:.1f} cm: it would be in the safety stop"
                )
            packed = pack(params, self.rig.arm)
        except (ParameterError, TrajectoryError, ValueError) as exc:
            self.counters.config_rejected += 1
            self.outbox.put(
                ConfigAck(
                    request_id=request.request_id,
                    accepted=False,
                    reason=str(exc),
                    params=self.params.to_dict(),
                    exercise=self.exercise,
                )
            )
            return
        self._inbox.put((request, params, packed, trajectory))

    def server_presence(self, present: bool) -> None:
        """The server's liveliness appeared or disappeared."""
        with self._lock:
            if present:
                self._server_seen = True
                self._server_lost_tick = None
            elif self._server_seen and self._server_lost_tick is None:
                self._server_lost_tick = self.ticks

    def fault(self, reason: str) -> None:
        """A fault found outside the tick (overrun streak): queued, acted on next tick."""
        self._inbox.put(("fault", reason))

    def count_malformed(self) -> None:
        with self._lock:
            self.counters.malformed += 1

    # ------------------------------------------------------------------ loop thread

    def tick(self) -> None:
        """One control period."""
        if self._estop.is_set():
            self._estop.clear()
            self._enter_estop()
        self._drain_inbox()
        reading = self.rig.read()
        self._check_reading(reading)
        self._check_link()
        tau = self._torque(reading)
        limit = self.limits.torque
        tau[0] = min(limit[0], max(-limit[0], tau[0]))
        tau[1] = min(limit[1], max(-limit[1], tau[1]))
        self.rig.write(tau)
        self._record(reading, tau)
        self._last_reading = reading
        self.ticks += 1
        self.seq += 1

    def _drain_inbox(self) -> None:
        while True:
            try:
                item = self._inbox.get_nowait()
            except queue.Empty:
                return
            if isinstance(item, Command):
                self._apply_command(item)
            elif isinstance(item, tuple) and item and item[0] == "fault":
                self._stop(State.STOPPED, str(item[1]), "fault")
            else:
                self._apply_config(*item)

    def _apply_config(
        self, request: ConfigRequest, params: LawParams, packed: Vec, trajectory: Trajectory | None
    ) -> None:
        if self.state is State.RUNNING and params != self.params and request.ramp_s > 0.0:
            self._ramp = _Ramp(
                self.packed, self.theta.copy(), self.ticks, max(1, round(request.ramp_s / self.dt))
            )
        self.params, self.packed = params, packed
        if trajectory is not None and request.exercise is not None:
            self.exercise, self.trajectory = request.exercise, trajectory
        self.counters.config_applied += 1
        self.outbox.put(
            ConfigAck(
                request_id=request.request_id,
                accepted=True,
                params=params.to_dict(),
                exercise=self.exercise,
            )
        )
        self._event(
            "config_applied",
            f"request {request.request_id}: {request.reason}".strip(),
            {"params": params.to_dict(), "user": request.user},
        )

    def _apply_command(self, cmd: Command) -> None:
        accepted, reason = True, ""
        if cmd.kind == "start":
            if self.state is not State.IDLE:
                accepted, reason = (
                    False,
                    f"the rig is {self.state.value}"
                    + (f" ({self.stop_reason}); reset it first" if self.stop_reason else ""),
                )
            elif not cmd.session_id:
                accepted, reason = False, "start needs a session_id"
            elif self.session_id:
                accepted, reason = False, f"session {self.session_id} is still open"
            else:
                self._start_session(cmd.session_id)
        elif cmd.kind == "stop":
            if not self.session_id:
                accepted, reason = False, "no session is open"
            else:
                self._end_session("stopped by command")
        elif cmd.kind == "estop":
            if self.state is not State.ESTOP:
                self._enter_estop()
        elif cmd.kind == "reset":
            if self.state in (State.STOPPED, State.ESTOP):
                if self.session_id:
                    self._end_session(f"reset after {self.stop_reason}")
                self.state, self.stop_reason = State.IDLE, ""
                self._event("reset", "latched stop cleared")
            elif self.state is State.RUNNING:
                accepted, reason = False, "a running session must be stopped, not reset"
        first, last = self.session_first_seq, self.seq - 1
        self.outbox.put(
            CommandAck(
                command_id=cmd.command_id,
                kind=cmd.kind,
                accepted=accepted,
                reason=reason,
                state=self.state.value,
                session_id=cmd.session_id or self.session_id,
                first_seq=first,
                last_seq=last,
            )
        )

    def _start_session(self, session_id: str) -> None:
        self._flush()
        hand = self._hand()
        self.plan = ExercisePlan(self.exercise, self.trajectory, hand)
        self.tau_e = 0.0
        self.session_id = session_id
        self.session_first_seq = self.seq
        self.state = State.RUNNING
        if self.journal_dir is not None:
            self.journal = SessionJournal(self.journal_dir, self.rig_id, session_id)
            self.journals[session_id] = self.journal
        self._event(
            "session_started",
            f"exercise {self.exercise.kind}",
            {"first_seq": self.seq, "exercise": self.exercise.model_dump()},
        )

    def _end_session(self, reason: str) -> None:
        self._flush()
        self._event(
            "session_ended", reason, {"first_seq": self.session_first_seq, "last_seq": self.seq - 1}
        )
        self.session_id = ""
        self.session_first_seq = None
        self.journal = None
        self.plan = None
        self._ramp = None
        if self.state is State.RUNNING:
            self.state = State.IDLE
        self._hold_x = None

    def _enter_estop(self) -> None:
        self.state, self.stop_reason = State.ESTOP, "emergency stop"
        self._cancel_in_stop = False
        self._ramp = None
        self._event("emergency_stop", "emergency stop")

    def _stop(self, state: State, reason: str, kind: Literal["safety_stop", "fault"]) -> None:
        if self.state in (State.STOPPED, State.ESTOP):
            return
        self.state, self.stop_reason = state, reason
        self._cancel_in_stop = kind == "safety_stop"
        self._ramp = None
        if kind == "fault":
            self.counters.faults += 1
        else:
            self.counters.safety_stops += 1
        self._event(kind, reason)

    def _check_reading(self, reading: RigReading) -> None:
        values = np.concatenate([reading.q, reading.qd, reading.f_h])
        if not np.all(np.isfinite(values)):
            self._stop(State.STOPPED, "non-finite sensor data", "fault")
            return
        if reading.stamp > self._last_stamp:
            self._last_stamp = reading.stamp
            self._stale_since = None
        else:
            self._stale_since = self._stale_since if self._stale_since is not None else self.ticks
            if (self.ticks - self._stale_since) * self.dt >= self.limits.stale_s:
                self._stop(State.STOPPED, "stale sensor data", "fault")
        if float(np.hypot(*reading.f_h)) > self.limits.force:
            self._force_streak += 1
            if self._force_streak >= self.limits.force_samples and self.state is State.RUNNING:
                self._stop(State.STOPPED, "force limit", "safety_stop")
        else:
            self._force_streak = 0

    def _check_link(self) -> None:
        lost = self._server_lost_tick
        if lost is None or self.state is not State.RUNNING or self.limits.link_policy != "stop":
            return
        if (self.ticks - lost) * self.dt >= self.limits.link_grace_s:
            self._stop(State.STOPPED, "lost link to the server", "fault")

    def _hand(self) -> Vec:
        r = self._last_reading or self.rig.read()
        return self.arm.fk(r.q)

    def _torque(self, reading: RigReading) -> Vec:
        inp, out = self._inp, self._out
        inp[0:2], inp[2:4], inp[4:6] = reading.q, reading.qd, reading.f_h
        if self.state is State.RUNNING and self.plan is not None:
            desired = self.plan.at(self.tau_e)
            inp[6:8], inp[8:10], inp[10:12] = desired.x, desired.xd, desired.xdd
            step2(self.packed, inp, self.theta, self.dt, out)
            tau = out[0:2].copy()
            ramp = self._ramp
            if ramp is not None:
                step2(ramp.packed, inp, ramp.theta, self.dt, self._out_old)
                u = min(1.0, (self.ticks - ramp.start_tick) / ramp.ticks)
                lam = u * u * u * (10.0 + u * (-15.0 + 6.0 * u))
                tau = (1.0 - lam) * self._out_old[0:2] + lam * tau
                if u >= 1.0:
                    self._ramp = None
            if not np.all(np.isfinite(tau)):
                self._stop(State.STOPPED, "non-finite torque (configuration lost)", "fault")
            elif out[OUT_REGION] == 3.0:
                self._stop(State.STOPPED, "entered SS-SR", "safety_stop")
            elif math.hypot(out[OUT_XD], out[OUT_XD + 1]) > self.limits.speed:
                self._stop(State.STOPPED, "speed limit", "safety_stop")
            self._last_r = out[OUT_R]
            if self.running:
                self.tau_e += out[OUT_W] * self.dt
                if self.plan.complete(self.tau_e):
                    self._end_session("completed")
                return tau
            self._hold_x = desired.x.copy()
        # Idle, stopped, estop: damping plus model compensation; the human force is cancelled
        # only in a safety stop with healthy sensors (what the law does in S-SR).
        cancel = self.state is State.STOPPED and self._cancel_in_stop
        if not np.all(np.isfinite(inp[0:6])):
            inp[0:6] = np.nan_to_num(inp[0:6])
            inp[2:6] = 0.0
            cancel = False
        t0, t1 = damping2(self.packed, inp, self.theta, cancel)
        x = self.arm.fk(inp[0:2])
        target = self._hold_x if self._hold_x is not None else x
        inp[6:8] = target
        out[OUT_X : OUT_X + 2] = x
        out[OUT_R] = float(np.hypot(*(x - target)))
        out[OUT_REGION] = (
            0.0 if self._hold_x is None else float(region_of(out[OUT_R], self.params).code)
        )
        out[OUT_SECTOR] = 2.0 if cancel else 0.0
        out[OUT_KAPPA] = 0.0
        out[OUT_W] = 0.0 if self.state is not State.IDLE else 1.0
        out[OUT_FALLOWED : OUT_FALLOWED + 2] = 0.0 if cancel else inp[4:6]
        out[OUT_TSAT] = out[OUT_FSAT] = 0.0
        return np.array([t0, t1])

    def _record(self, reading: RigReading, tau: Vec) -> None:
        out, inp = self._out, self._inp
        slot = self.builder.slot()
        slot["seq"] = self.seq
        slot["t"] = reading.stamp
        slot["q"] = reading.q
        slot["qd"] = reading.qd
        slot["x"] = out[OUT_X : OUT_X + 2]
        slot["x_des"] = inp[6:8]
        slot["f_h"] = reading.f_h
        slot["f_allowed"] = out[OUT_FALLOWED : OUT_FALLOWED + 2]
        slot["tau"] = tau
        slot["region"] = int(out[OUT_REGION])
        slot["sector"] = int(out[OUT_SECTOR])
        slot["k_p"] = out[OUT_KAPPA]
        slot["w"] = out[OUT_W]
        flags = 0
        if out[OUT_TSAT]:
            flags |= tm.FLAG_TORQUE_LIMIT
        if out[OUT_FSAT]:
            flags |= tm.FLAG_FORCE_LIMIT
        if self.state is State.STOPPED:
            flags |= tm.FLAG_STOPPED
        if self.state is State.ESTOP:
            flags |= tm.FLAG_ESTOP
        if self.session_id:
            flags |= tm.FLAG_SESSION
        if self._ramp is not None:
            flags |= tm.FLAG_CONFIG_RAMP
        slot["flags"] = flags
        frame = self.builder.commit(self.session_id)
        if frame is not None:
            self._hand_off(frame)

    def _flush(self) -> None:
        frame = self.builder.flush()
        if frame is not None:
            self._hand_off(frame)

    def _hand_off(self, frame: tm.TelemetryFrame) -> None:
        self.ring.append(frame)
        if len(self.handoff) >= self.handoff_capacity:
            dropped = self.handoff.popleft()
            self.counters.dropped_samples += len(dropped[0])
        self.handoff.append((frame, self.journal))
        self.wake.set()

    def _event(self, kind: Any, detail: str, extra: dict[str, Any] | None = None) -> None:
        reading = self._last_reading
        snapshot: dict[str, Any] = {"state": self.state.value}
        if reading is not None:
            snapshot.update(
                q=reading.q.tolist(),
                qd=reading.qd.tolist(),
                f_h=reading.f_h.tolist(),
                x=self._out[OUT_X : OUT_X + 2].tolist(),
                x_des=self._inp[6:8].tolist(),
                region=int(self._out[OUT_REGION]),
                t=reading.stamp,
            )
        if extra:
            snapshot.update(extra)
        t = reading.stamp if reading is not None else 0.0
        self.outbox.put(
            Event(
                kind=kind,
                t=t,
                seq=self.seq,
                session_id=self.session_id,
                detail=detail,
                snapshot=snapshot,
            )
        )

    # ------------------------------------------------------------------ replay

    def replay(self, first: int, last: int, session: str = "") -> list[tm.TelemetryFrame]:
        """Frames still held for ``[first, last]`` (of ``session`` only, when given): the ring
        first, then the journals."""
        frames = [f for f in self.ring.collect(first, last) if not session or f.session == session]
        have = {int(s) for f in frames for s in f.samples["seq"]}
        if len(have) < last - first + 1:
            journals = (
                [self.journals[session]]
                if session in self.journals
                else list(self.journals.values())
            )
            for journal in journals:
                for frame in journal.collect(first, last):
                    keep = ~np.isin(frame.samples["seq"], list(have))
                    if keep.any():
                        frames.append(
                            tm.TelemetryFrame(frame.rig, frame.session, frame.samples[keep])
                        )
                        have.update(int(s) for s in frame.samples["seq"][keep])
        frames.sort(key=lambda f: f.first_seq)
        return frames

    def stored(self, session: str, up_to_seq: int) -> None:
        """The server stored ``session`` up to ``up_to_seq``: drop its journal once complete."""
        journal = self.journals.get(session)
        if journal is None or session == self.session_id:
            return
        last = journal.last_seq
        if last is None or up_to_seq >= last:
            journal.delete()
            self.journals.pop(session, None)
