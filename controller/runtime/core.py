"""The per-tick logic of a rig controller: read → step → write → record, plus the state
machine, the watchdog and bumpless transfers. No timing and no network here:
:mod:`controller.runtime.loop` calls :meth:`ControlCore.tick` at the control rate and the
Zenoh link feeds :meth:`submit_command` / :meth:`submit_config` from its own threads.

States: ``idle`` (enabled, damping only, telemetry streaming), ``running`` (a session's
exercise under the law), ``stopped`` (a latched safety stop or fault: damping plus model
compensation, escalating damping while the hand moves, or torque off) and ``estop``
(latched emergency stop, IEC 60204-1 category 1: braking by damping, then motor power
removed). ``reset`` returns a latched rig to ``idle``.

Bumpless by construction: whenever the torque's source changes (a configuration change, a
session's start or end, a stop, a reset) the first tick applies exactly the torque of the
tick before, and the difference ``Δ`` between it and the new source fades out with a C²
quintic over ``T``; a change during a fade re-seeds it from the torque being applied. The
quintic's slope peaks at ``15/8``, so the fade adds at most ``15‖Δ‖/(8T)`` N·m/s:
``T ≥ 15‖Δ‖/(8 torque_rate)`` for configuration changes (whatever ``ramp_s`` asks) and
``T`` in ``[stop_blend_s]`` for stops. Nothing raised in a tick escapes :meth:`tick`: the
fault is latched, the rig goes to its safe state and the next tick runs as usual.
"""

from __future__ import annotations

import math
import queue
import threading
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from controller.law import LawParams, ParameterError, radii, region_of
from controller.law.fast2dof import (
    FAULT_NONE,
    N_IN,
    N_OUT,
    OUT_FALLOWED,
    OUT_FAULT,
    OUT_FSAT,
    OUT_KAPPA,
    OUT_R,
    OUT_REGION,
    OUT_SECTOR,
    OUT_TSAT,
    OUT_W,
    OUT_X,
    OUT_XD,
)
from controller.law.loop import check_loop
from controller.paths.trajectories import Trajectory, TrajectoryError
from controller.protocol import telemetry as tm
from controller.protocol.messages import (
    Command,
    CommandAck,
    ConfigAck,
    ConfigRequest,
    Event,
    Exercise,
    problem_of,
)
from controller.runtime.braking import Brake
from controller.runtime.exercise import ExercisePlan
from controller.runtime.fade import SMOOTHSTEP_SLOPE, Blend, smoothstep
from controller.runtime.frames import FrameRing, SessionJournal
from controller.runtime.kinematics import kinematics_of
from controller.runtime.limits import RuntimeLimits
from controller.runtime.recorder import Recorder
from controller.runtime.rig import Rig, RigReading

Vec = NDArray[np.float64]


class State(StrEnum):
    IDLE = "idle"
    RUNNING = "running"
    STOPPED = "stopped"
    ESTOP = "estop"


class _Outbox(queue.SimpleQueue[Any]):
    """Messages for the sender; putting one wakes it."""

    def __init__(self) -> None:
        super().__init__()
        self.wake = threading.Event()

    def put(self, item: Any, block: bool = True, timeout: float | None = None) -> None:
        super().put(item, block, timeout)
        self.wake.set()


@dataclass(frozen=True)
class _Pending:
    """A change of torque source waiting for the next torque: ``config`` fades over at least
    ``ramp_s`` (and what the torque rate asks), ``stop`` within ``stop_blend_s``, ``estop``
    from ``estop_fade_s`` as fast as ``stop_torque_rate`` allows, ``transition`` (start,
    end, reset) as long as the torque rate asks; every fade at least as many ticks as
    ``torque_step`` asks."""

    kind: Literal["config", "stop", "estop", "transition"]
    ramp_s: float = 0.0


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
    tick_errors: int = 0
    torque_offs: int = 0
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
        # the rig's kinematics (a 2-link arm or an XY gantry): its compiled law, its hand
        self.kinematics = kin = kinematics_of(rig)
        self.arm = kin.model
        self._step, self._damping, self._session_step = kin.step, kin.damping, kin.session_step
        self._hand_of = kin.hand
        self.params = params
        self.packed = self._pack(params)
        self.exercise = exercise
        self.trajectory = self._check(exercise, params)
        self.theta = self.arm.theta()
        self.state = State.IDLE
        self.stop_reason = ""
        self.session_id = ""
        self._configured_for = ""  # session of the last accepted configuration
        self.session_first_seq: int | None = None
        self.plan: ExercisePlan | None = None
        self.tau_e = 0.0
        self.seq = 0
        self.ticks = 0
        self.counters = Counters()
        self.outbox: _Outbox = _Outbox()
        self.recorder = Recorder(
            rig_id,
            wake=self.outbox.wake,
            on_drop=self._dropped,
            journal_dir=journal_dir,
            frame_size=frame_size,
            handoff_capacity=handoff_capacity,
            ring_capacity=ring_capacity,
        )
        # the record's parts, as the sender, the link and the tests reach them
        self.builder = self.recorder.builder
        self.handoff = self.recorder.handoff
        self.journals = self.recorder.journals
        self.session_last = self.recorder.session_last
        self.journal_dir = journal_dir
        self._inbox: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._estop = threading.Event()
        self._lock = threading.Lock()
        self._inp = np.zeros(N_IN)
        self._out = np.zeros(N_OUT)
        self._out_old = np.zeros(N_OUT)
        self._blend: Blend | None = None
        self._pending: _Pending | None = None
        self._last_tau = np.zeros(2)
        self._slope_step = min(self.limits.torque_slope * dt, self.limits.torque_step)  # N·m
        self._slewed = False  # this tick's torque was held back by the torque slope
        self._wrote = False
        self._recorded = False
        self._error_streak = 0
        self._torque_off = False
        self._watchdog_trip: str | None = None
        self.fault_detail = ""
        self._last_stamp = -math.inf
        self._stale_since: float | None = None
        self._force_streak = 0
        self._server_seen = False
        self._server_lost_tick: int | None = None
        self._cancel_in_stop = False
        self._last_reading: RigReading | None = None
        self._sensed: tuple[RigReading | None, tuple[float, ...]] = (None, ())
        self._last_r = 0.0
        self._hold_x: tuple[float, float] | None = None  # where a stop holds the hand, m
        self._theta_nominal = kin.loop_mass  # the mass terms, kg·m² (a gantry's masses, kg)
        check_loop(params, dt, self._theta_nominal)  # stable at this rate, on this arm
        self.brake = Brake(  # a stop's braking
            self.limits, dt, kin.brake_theta, constant_mass=kin.brake_mass
        )

    @property
    def wake(self) -> threading.Event:
        """Set when a frame or a message is ready to send (the sender waits on it)."""
        return self.recorder.wake

    @wake.setter
    def wake(self, event: threading.Event) -> None:
        self.recorder.wake = event

    @property
    def ring(self) -> FrameRing:
        """The newest frames, what a replay serves first."""
        return self.recorder.ring

    @ring.setter
    def ring(self, ring: FrameRing) -> None:
        self.recorder.ring = ring

    @property
    def journal(self) -> SessionJournal | None:
        """The running session's journal."""
        return self.recorder.journal

    def _dropped(self, samples: int) -> None:
        self.counters.dropped_samples += samples

    @property
    def running(self) -> bool:
        """A session's exercise is under the law."""
        return self.state is State.RUNNING

    @property
    def torque_off(self) -> bool:
        """Motor power has been removed by the rig (a torque-off fault or the end of an
        emergency stop); a reset restores it."""
        return self._torque_off

    def _pack(self, params: LawParams) -> Vec:
        """The compiled step's parameters for this rig: its arm, the plausible set with the
        rig's adaptation dead-zone and its measured joint friction fed forward at ``q̇_r``
        (``rig.friction`` and ``rig.adaptation_deadzone(K_s)`` when the rig states them;
        docs/control-law.md, adaptation). Without them the law adapts with projection alone."""
        friction = getattr(self.rig, "friction", None)
        deadzone_of = getattr(self.rig, "adaptation_deadzone", None)
        deadzone = float(deadzone_of(params.gains_for(2)[0])) if callable(deadzone_of) else 0.0
        return self.kinematics.pack(params, deadzone, friction)

    def _check(self, exercise: Exercise, params: LawParams) -> Trajectory:
        return self.kinematics.check(exercise, radii(params).a_t, self.limits.speed)

    def warm_up(self) -> None:
        """Run every compiled function once on scratch data so the first real tick does not
        pay for loading them."""
        inp = np.zeros(N_IN)
        reading = self.rig.read()
        inp[0:2], inp[2:4] = reading.q, reading.qd
        inp[6:8] = self.arm.fk(reading.q)
        theta = self.theta.copy()
        self._step(self.packed, inp, theta, self.dt, np.zeros(N_OUT))
        self._damping(self.packed, inp, theta, True)
        plan = ExercisePlan(self.exercise, self.trajectory, inp[6:8])
        plan.at(0.0)
        if plan.packed is not None:
            q, qd, f = reading.q, reading.qd, reading.f_h
            self._session_step(
                self.packed, inp, theta, self.dt, np.zeros(N_OUT), plan.packed, 0.0, q, qd, f
            )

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
            ramp_s = float(request.ramp_s)
            if not (math.isfinite(ramp_s) and 0.0 <= ramp_s <= 30.0):
                raise ValueError(f"ramp_s = {request.ramp_s!r} s must lie in [0, 30] s")
            state, current = self.state, self.session_id
            if request.session_id and request.session_id != current and state is not State.IDLE:
                # a configuration for another session waits for this one to end (and for a
                # latched stop to be reset): it never reaches the rig's present session
                raise ValueError(
                    f"the rig is {state.value}"
                    + (f" with session {current}" if current else "")
                    + (
                        f" ({self.stop_reason}); reset it first"
                        if state is not State.RUNNING and self.stop_reason
                        else "; stop it first"
                    )
                )
            params = self.params.replace(**(request.params.changes() if request.params else {}))
            check_loop(params, self.dt, self._theta_nominal)
            trajectory: Trajectory | None = None
            if request.exercise is not None:
                if self.state is State.RUNNING:
                    raise ValueError("the exercise cannot change during a session; stop it first")
                trajectory = self._check(request.exercise, params)
            elif params != self.params:
                self._check(self.exercise, params)
            if self.state is State.RUNNING and self._last_r > radii(params).a_r:
                raise ValueError(
                    f"the hand is {self._last_r * 100:.1f} cm from the desired point, beyond the "
                    f"new a_r = {radii(params).a_r * 100:.1f} cm: it would be in the safety stop"
                )
            packed = self._pack(params)
        except Exception as exc:  # a malformed request is refused, never raised
            if not isinstance(exc, ParameterError | TrajectoryError | ValueError):
                exc = ValueError(f"invalid request ({type(exc).__name__}: {exc})")
            self.counters.config_rejected += 1
            self.outbox.put(
                ConfigAck(
                    request_id=request.request_id,
                    accepted=False,
                    reason=str(exc),
                    problem=problem_of(exc),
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

    def watchdog_expired(self, reason: str) -> None:
        """The loop has stopped ticking (called by the watchdog thread): motor power off
        now, from this thread; the fault is latched and reported on the next tick, if any,
        and an event goes out at once."""
        self._watchdog_trip = reason
        try:
            self.rig.disable()
        finally:
            self._torque_off = True
            self.outbox.put(
                Event(
                    kind="fault",
                    t=self._last_stamp if math.isfinite(self._last_stamp) else 0.0,
                    seq=self.seq,
                    session_id=self.session_id,
                    detail=f"{reason}: torque off",
                    snapshot={"state": self.state.value, "torque_off": True},
                )
            )

    def count_malformed(self) -> None:
        with self._lock:
            self.counters.malformed += 1

    # ------------------------------------------------------------------ loop thread

    def tick(self) -> None:
        """One control period. Never raises: whatever goes wrong is latched as a fault, the
        rig is put in its safe state and the next tick runs as usual."""
        self._wrote = self._recorded = False
        try:
            self._tick()
            self._error_streak = 0
        except Exception as exc:
            self._tick_failed(exc)
        finally:
            self.ticks += 1
            if self._recorded:
                self.seq += 1

    def _tick(self) -> None:
        if self._watchdog_trip is not None:
            reason, self._watchdog_trip = self._watchdog_trip, None
            self._fault_off(reason)
        if self._estop.is_set():
            self._estop.clear()
            self._enter_estop()
        self._drain_inbox()
        try:
            reading = self.rig.read()
        except Exception as exc:
            code = getattr(exc, "code", None)
            self._fault_off(
                f"rig read failed ({type(exc).__name__}: {exc})",
                {"device_code": code} if isinstance(code, int) else None,
            )
            self._write(np.zeros(2))
            return
        self._check_reading(reading)
        self._check_link()
        tau = self._torque(reading)
        self._write(tau)
        self._last_reading = reading
        self._record(reading, tau)
        self._recorded = True

    def _write(self, tau: Vec) -> None:
        """Clip, blend, write; torque off writes zero. Remembers what the rig was given."""
        limit = self.limits.torque
        t0, t1 = tau.tolist()
        # finiteness first: min/max would turn a NaN into -limit (max(-l, nan) is -l)
        if self._torque_off or not (math.isfinite(t0) and math.isfinite(t1)):
            t0 = t1 = 0.0
        t0 = min(limit[0], max(-limit[0], t0))
        t1 = min(limit[1], max(-limit[1], t1))
        if not self._torque_off:  # the torque slope; removing power is never held back
            step = self._slope_step
            last0, last1 = self._last_tau.tolist()
            s0 = min(last0 + step, max(last0 - step, t0))
            s1 = min(last1 + step, max(last1 - step, t1))
            self._slewed = s0 != t0 or s1 != t1
            t0, t1 = s0, s1
        else:
            self._slewed = False
        tau[0], tau[1] = t0, t1
        try:
            self.rig.write(tau)
        except Exception as exc:
            self._wrote = True
            self._fault_off(f"rig write failed ({type(exc).__name__}: {exc})")
            return
        self._wrote = True
        self._last_tau[:] = tau

    def _tick_failed(self, exc: Exception) -> None:
        """The edge of the loop: an exception from anywhere in the tick. The fault is
        latched (a damping stop, faded in from the torque being applied); a second one in a
        row, or one while already stopped, removes motor power. The rig is always written
        once, so a simulated rig's clock advances and a real one holds a known command."""
        self._error_streak += 1
        self.counters.tick_errors += 1
        where = f"{type(exc).__name__}: {exc}"[:200]
        try:
            if self._error_streak >= 2 or self.state in (State.STOPPED, State.ESTOP):
                self._fault_off(f"internal error in the stop ({where})")
            else:
                self._stop(State.STOPPED, f"internal error ({where})", "fault")
        except Exception:  # the event itself failed: power off without it
            self._torque_off = True
            self._disable()
        if not self._wrote:
            held = np.zeros(2) if self._torque_off else self._last_tau.copy()
            try:
                self.rig.write(held)
                self._wrote = True
            except Exception:
                self._torque_off = True
                self._disable()
        reading = self._last_reading
        if not self._recorded and reading is not None:
            try:  # keep the telemetry contiguous: a sample of what the rig was given
                self._record(reading, self._last_tau.copy())
                self._recorded = True
            except Exception:
                self.counters.extra["unrecorded"] = self.counters.extra.get("unrecorded", 0) + 1

    def _disable(self) -> None:
        try:
            self.rig.disable()
        except Exception:  # nothing more can be done from software
            self.counters.extra["disable_failed"] = self.counters.extra.get("disable_failed", 0) + 1

    def _fault_off(self, reason: str, extra: dict[str, Any] | None = None) -> None:
        """Latch a fault and remove motor power at once (the rig cannot be trusted to
        damp): rig read or write failed, the loop stalled, an error in the stop itself, or
        a hand still too fast once the stop's damping is at its maximum."""
        first = not self._torque_off
        self._torque_off = True
        self._blend = self._pending = None
        self._disable()
        if first:
            self.counters.torque_offs += 1
        if self.state not in (State.STOPPED, State.ESTOP):
            self._stop(State.STOPPED, f"{reason}: torque off", "fault", extra)
        elif first:
            self.counters.faults += 1
            self.fault_detail = self.fault_detail or reason
            self._event("fault", f"{reason}: torque off", {"torque_off": True, **(extra or {})})

    def _drain_inbox(self) -> None:
        if self._inbox.empty():  # the common tick: no exception raised and caught
            return
        while True:
            try:
                item = self._inbox.get_nowait()
            except queue.Empty:
                return
            try:
                if isinstance(item, Command):
                    self._apply_command(item)
                elif isinstance(item, tuple) and item and item[0] == "fault":
                    self._stop(State.STOPPED, str(item[1]), "fault")
                else:
                    self._apply_config(*item)
            except Exception as exc:
                self._handler_failed(item, exc)

    def _handler_failed(self, item: Any, exc: Exception) -> None:
        """A command or configuration handler raised: the request is refused with the
        reason, the fault latched (damping stop), and the other requests still served."""
        self.counters.tick_errors += 1
        where = f"{type(exc).__name__}: {exc}"[:200]
        self._stop(State.STOPPED, f"internal error handling a request ({where})", "fault")
        if isinstance(item, Command):
            self.outbox.put(
                CommandAck(
                    command_id=item.command_id,
                    kind=item.kind,
                    accepted=False,
                    reason=f"internal error: {where}",
                    state=self.state.value,
                    session_id=self.session_id,
                )
            )
        elif isinstance(item, tuple) and item and isinstance(item[0], ConfigRequest):
            self.outbox.put(
                ConfigAck(
                    request_id=item[0].request_id,
                    accepted=False,
                    reason=f"internal error: {where}",
                    params=self.params.to_dict(),
                    exercise=self.exercise,
                )
            )

    def _apply_config(
        self, request: ConfigRequest, params: LawParams, packed: Vec, trajectory: Trajectory | None
    ) -> None:
        if params != self.params:
            self._pending = _Pending("config", float(request.ramp_s))
        self.params, self.packed = params, packed
        if trajectory is not None and request.exercise is not None:
            self.exercise, self.trajectory = request.exercise, trajectory
        self.counters.config_applied += 1
        self._configured_for = request.session_id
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
            f"request {request.request_id}",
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
            elif (lifecycle := getattr(self.rig, "lifecycle", "active")) != "active":
                accepted, reason = (
                    False,
                    f"the rig is {lifecycle}, not active: a session starts only on an active "
                    "rig (configured, homed and powered)",
                )
            elif self.limits.start_needs_config and cmd.session_id != self._configured_for:
                accepted, reason = (
                    False,
                    f"session {cmd.session_id} was not configured on this rig by the server",
                )
            else:
                self._configured_for = ""  # one configuration, one start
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
                self._reset()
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

    def _reset(self) -> None:
        """Clear a latched stop: motor power back on, idle damping faded in."""
        if self.session_id:
            self._end_session(f"reset after {self.stop_reason}")
        if self._torque_off:
            self.rig.enable()
            self._torque_off = False
        self.state, self.stop_reason, self.fault_detail = State.IDLE, "", ""
        self.brake.clear()
        self._pending = _Pending("transition")
        self._event("reset", "latched stop cleared")

    def _start_session(self, session_id: str) -> None:
        self.recorder.flush()
        hand = self._hand()
        self.plan = ExercisePlan(self.exercise, self.trajectory, hand)
        self.tau_e = 0.0
        self.session_id = session_id
        self.session_first_seq = self.seq
        self.state = State.RUNNING
        self._pending = _Pending("transition")
        self.recorder.open_session(session_id)
        self._event(
            "session_started",
            f"exercise {self.exercise.kind}",
            {
                "first_seq": self.seq,
                "exercise": self.exercise.model_dump(),
                "limits": self.limits.report(),
            },
        )

    def _end_session(self, reason: str) -> None:
        self.recorder.close_session(self.session_id, self.seq - 1)
        self._event(
            "session_ended", reason, {"first_seq": self.session_first_seq, "last_seq": self.seq - 1}
        )
        self.session_id = ""
        self.session_first_seq = None
        self.plan = None
        if self.state is State.RUNNING:
            self.state = State.IDLE
            self._pending = _Pending("transition")
        self._hold_x = None

    def _enter_estop(self) -> None:
        """Emergency stop, IEC 60204-1 category 1, a controlled stop: from the very next tick
        the torque fades (within ``estop_fade_s``–``stop_blend_s``, at most ``torque_step``
        a tick) into braking: damping escalating while the hand moves, model compensation,
        and the person's force cancelled (unless a sensor fault is latched), so a push
        cannot accelerate the hand. Once the hand is at rest and the push has eased, or
        after ``estop_brake_s``, the torque fades to zero and motor power is removed. A
        session's last desired point stays the reference of the recorded distance."""
        if self.state is State.RUNNING and self.plan is not None:
            self._hold_x = (float(self._inp[6]), float(self._inp[7]))
        if self.state is not State.STOPPED:  # a latched stop keeps its own choice
            self._cancel_in_stop = not self.fault_detail
        self.state, self.stop_reason = State.ESTOP, "emergency stop"
        self._pending = None if self._torque_off else _Pending("estop")
        self.brake.begin(self.ticks, emergency=True)
        self._event("emergency_stop", "emergency stop (category 1)")

    def _stop(
        self,
        state: State,
        reason: str,
        kind: Literal["safety_stop", "fault"],
        extra: dict[str, Any] | None = None,
    ) -> None:
        if self.state in (State.STOPPED, State.ESTOP):
            if kind == "fault" and not self.fault_detail:
                self.fault_detail = reason
                self.counters.faults += 1
                self._cancel_in_stop = False
                self._event(kind, reason, extra)
            return
        self.state, self.stop_reason = state, reason
        self._cancel_in_stop = kind == "safety_stop"
        self.brake.begin(self.ticks)
        if not self._torque_off:
            self._pending = _Pending("stop")
        if kind == "fault":
            self.counters.faults += 1
            self.fault_detail = reason
        else:
            self.counters.safety_stops += 1
        self._event(kind, reason, extra)

    def _check_reading(self, reading: RigReading) -> None:
        """Sensor checks in plain floats (a few µs where numpy took tens): non-finite
        values, a stale stamp, the force limit."""
        q0, q1 = reading.q.tolist()
        w0, w1 = reading.qd.tolist()
        f0, f1 = reading.f_h.tolist()
        self._sensed = (reading, (q0, q1, w0, w1, f0, f1))  # for the record of this tick
        if not _finite(q0, q1, w0, w1, f0, f1):
            self._stop(State.STOPPED, "non-finite sensor data", "fault")
            return
        if reading.stamp > self._last_stamp:
            self._last_stamp = reading.stamp
            self._stale_since = None
        else:
            self._stale_since = self._stale_since if self._stale_since is not None else self.ticks
            if (self.ticks - self._stale_since) * self.dt >= self.limits.stale_s:
                self._stop(State.STOPPED, "stale sensor data", "fault")
        if math.hypot(f0, f1) > self.limits.force:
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
        """The torque of the current source, then the fade of any change of source."""
        tau = self._source(reading)
        pending = self._pending
        if pending is not None:
            self._pending = None
            offset = self._last_tau - tau
            if np.all(np.isfinite(offset)):
                size = float(np.max(np.abs(offset)))
                seconds = SMOOTHSTEP_SLOPE * size / self.limits.torque_rate
                lim = self.limits
                if pending.kind == "config":
                    seconds = max(seconds, pending.ramp_s)
                elif pending.kind == "stop":
                    lo, hi = lim.stop_blend_s
                    seconds = min(hi, max(lo, seconds))
                elif pending.kind == "estop":
                    fast = SMOOTHSTEP_SLOPE * size / lim.stop_torque_rate
                    seconds = min(lim.stop_blend_s[1], max(lim.estop_fade_s, fast))
                ticks = max(
                    math.ceil(seconds / self.dt - 1e-9),
                    math.ceil(SMOOTHSTEP_SLOPE * size / lim.torque_step - 1e-9),
                )
                self._blend = Blend(offset, self.ticks, ticks) if ticks > 0 else None
        blend = self._blend
        if blend is not None:
            u = min(1.0, (self.ticks - blend.start_tick) / blend.ticks)
            lam = smoothstep(u)
            tau = tau + (1.0 - lam) * blend.offset
            if u >= 1.0:
                self._blend = None
        return tau

    def _source(self, reading: RigReading) -> Vec:
        inp, out = self._inp, self._out
        plan = self.plan
        if self.state is State.RUNNING and plan is not None:
            if plan.packed is not None:  # one compiled call: desired point and law step
                self._session_step(
                    self.packed,
                    inp,
                    self.theta,
                    self.dt,
                    out,
                    plan.packed,
                    self.tau_e,
                    reading.q,
                    reading.qd,
                    reading.f_h,
                )
            else:  # a path of another form: sampled in Python
                inp[0:2], inp[2:4], inp[4:6] = reading.q, reading.qd, reading.f_h
                inp[6:12] = plan.desired(self.tau_e)
                self._step(self.packed, inp, self.theta, self.dt, out)
            tau = out[0:2].copy()
            o = out.tolist()  # the checks below in plain floats
            fault = o[OUT_FAULT]
            if fault != FAULT_NONE:
                self._stop(State.STOPPED, f"law fault {int(fault)} (non-finite step)", "fault")
            elif not (math.isfinite(o[0]) and math.isfinite(o[1])):
                self._stop(State.STOPPED, "non-finite torque (configuration lost)", "fault")
            elif o[OUT_REGION] == 3.0:
                self._stop(State.STOPPED, "entered SS-SR", "safety_stop")
            elif math.hypot(o[OUT_XD], o[OUT_XD + 1]) > self.limits.speed:
                self._stop(State.STOPPED, "speed limit", "safety_stop")
            self._last_r = o[OUT_R]
            if self.running:
                self.tau_e += o[OUT_W] * self.dt
                if not plan.complete(self.tau_e):
                    return tau
                self._end_session("completed")  # idle from this very torque on
            else:
                h0, h1 = float(inp[6]), float(inp[7])  # the desired point of this tick
                if math.isfinite(h0) and math.isfinite(h1):
                    self._hold_x = (h0, h1)
        else:
            inp[0:2], inp[2:4], inp[4:6] = reading.q, reading.qd, reading.f_h
        # Idle, stopped, estop: damping plus model compensation; the human force is cancelled
        # only in a safety or emergency stop with healthy sensors (what the law does in S-SR).
        return self._hold(self.state is not State.IDLE and self._cancel_in_stop)

    def _hold(self, cancel: bool) -> Vec:
        """The torque with no session running (idle, stopped, emergency stop), in plain
        floats: damping plus model compensation from the compiled law, the hand's position
        and velocity from the rig's closed-form kinematics, and a stop's extra damping.
        Non-finite joint readings count as zero (nothing to damp with)."""
        inp, out = self._inp, self._out
        q0, q1, w0, w1, f0, f1 = inp[0:6].tolist()
        if not _finite(q0, q1, w0, w1, f0, f1):
            q0 = q0 if math.isfinite(q0) else 0.0
            q1 = q1 if math.isfinite(q1) else 0.0
            w0 = w1 = f0 = f1 = 0.0
            inp[0:6] = (q0, q1, 0.0, 0.0, 0.0, 0.0)
            cancel = False
        t0, t1 = self._damping(self.packed, inp, self.theta, cancel)
        x0, x1, v0, v1, jac = self._hand_of(q0, q1, w0, w1)
        hold = self._hold_x
        h0, h1 = (x0, x1) if hold is None else hold
        r = math.hypot(x0 - h0, x1 - h1)
        state = self.state
        fa0, fa1 = (0.0, 0.0) if cancel else (f0, f1)
        out[OUT_KAPPA] = out[OUT_TSAT] = out[OUT_FSAT] = 0.0
        out[OUT_X], out[OUT_X + 1], out[OUT_XD], out[OUT_XD + 1] = x0, x1, v0, v1
        out[OUT_R] = r
        out[OUT_REGION] = 0.0 if hold is None else float(region_of(r, self.params).code)
        out[OUT_SECTOR] = 2.0 if cancel else 0.0
        out[OUT_W] = 1.0 if state is State.IDLE else 0.0
        out[OUT_FALLOWED], out[OUT_FALLOWED + 1] = fa0, fa1
        inp[6], inp[7] = h0, h1
        if state is State.STOPPED or state is State.ESTOP:
            brake, tick = self.brake, self.ticks
            e0, e1 = brake.damping_torque(jac, v0, v1, q1, tick)
            t0, t1 = t0 + e0, t1 + e1
            speed = math.hypot(v0, v1)
            if not self._torque_off:
                last0, last1 = self._last_tau.tolist()
                why = brake.runaway(speed, w0, w1, (last0, last1), tick)
                if why:
                    self._fault_off(why)
            if state is State.ESTOP:
                gain = 0.0
                if not self._torque_off:
                    force = math.hypot(f0, f1)
                    fading = self._blend is not None
                    gain, power_off = brake.estop_gain(speed, force, t0, t1, tick, fading)
                    if power_off:
                        self._power_off_after_estop(speed)
                t0, t1 = gain * t0, gain * t1
        return np.array([t0, t1])

    def _power_off_after_estop(self, speed: float) -> None:
        self._torque_off = True
        self.counters.torque_offs += 1
        self._disable()
        self._event("emergency_stop", f"braked to {speed:.3f} m/s; motor power removed")

    def _flags(self, tsat: float, fsat: float) -> int:
        flags = 0
        if tsat or self._slewed:
            flags |= tm.FLAG_TORQUE_LIMIT
        if fsat:
            flags |= tm.FLAG_FORCE_LIMIT
        if self.state is State.STOPPED:
            flags |= tm.FLAG_STOPPED
        if self.state is State.ESTOP:
            flags |= tm.FLAG_ESTOP
        if self.fault_detail or self._torque_off:
            flags |= tm.FLAG_FAULT
        if self.session_id:
            flags |= tm.FLAG_SESSION
        if self._blend is not None:
            flags |= tm.FLAG_CONFIG_RAMP
        return flags

    def _record(self, reading: RigReading, tau: Vec) -> None:
        """The tick's sample into the frame: one struct pack of plain numbers; a value that
        does not fit its float32 column takes the per-field numpy path (numpy's rounding,
        ``inf`` beyond the range)."""
        o = self._out.tolist()
        x0, x1 = self._inp[6:8].tolist()
        sensed, floats = self._sensed
        if sensed is reading:  # this tick's reading, already in floats
            q0, q1, w0, w1, f0, f1 = floats
        else:
            q0, q1 = reading.q.tolist()
            w0, w1 = reading.qd.tolist()
            f0, f1 = reading.f_h.tolist()
        t0, t1 = tau.tolist()
        values = (
            self.seq,
            reading.stamp,
            q0,
            q1,
            w0,
            w1,
            o[OUT_X],
            o[OUT_X + 1],
            x0,
            x1,
            f0,
            f1,
            o[OUT_FALLOWED],
            o[OUT_FALLOWED + 1],
            t0,
            t1,
            int(o[OUT_REGION]),
            int(o[OUT_SECTOR]),
            o[OUT_KAPPA],
            o[OUT_W],
            self._flags(o[OUT_TSAT], o[OUT_FSAT]),
        )
        if not self.recorder.put(values):
            self._record_fields(reading, tau)
        self.recorder.commit(self.session_id)

    def _record_fields(self, reading: RigReading, tau: Vec) -> None:
        """The sample field by field through numpy (values beyond a column's range)."""
        out, inp = self._out, self._inp
        slot = self.recorder.slot()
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
        slot["flags"] = self._flags(out[OUT_TSAT], out[OUT_FSAT])

    def _flush(self) -> None:
        self.recorder.flush()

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
        """Frames still held for ``[first, last]`` (:meth:`Recorder.replay`)."""
        return self.recorder.replay(first, last, session)

    def stored(self, session: str, up_to_seq: int) -> None:
        """The server stored ``session`` up to ``up_to_seq`` (:meth:`Recorder.stored`)."""
        self.recorder.stored(session, up_to_seq, self.session_id)


def _finite(q0: float, q1: float, w0: float, w1: float, f0: float, f1: float) -> bool:
    """Whether a reading's joint angles, rates and force components are all finite."""
    isfinite = math.isfinite
    return (
        isfinite(q0)
        and isfinite(q1)
        and isfinite(w0)
        and isfinite(w1)
        and isfinite(f0)
        and isfinite(f1)
    )
