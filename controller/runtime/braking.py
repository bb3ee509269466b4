"""The braking of a stop, tick by tick, in plain floats (the tick's hot path): the
task-space damping that escalates while the hand moves and relaxes once it is slow, the
runaway check, and the emergency stop's hold-then-fade to zero torque (IEC 60204-1
category 1). State and arithmetic only: :class:`~controller.runtime.core.ControlCore`
applies the torques, latches the faults and removes motor power."""

from __future__ import annotations

import math

import numpy as np

from controller.runtime.fade import SMOOTHSTEP_SLOPE, Blend, smoothstep
from controller.runtime.limits import RuntimeLimits

#: s the hand must have rested (and the push eased) before the emergency stop lets go.
ESTOP_REST_S = 0.02


class Brake:
    """One rig's stop braking. ``limits`` as the runtime enforces them, ``dt`` the loop
    period (s), ``theta_nominal`` the nominal arm's mass terms ``(θ1, θ2, θ3)`` (kg·m²);
    an XY gantry gives its constant mass matrix ``constant_mass = (m_x, 0, m_y)`` (kg)
    instead (``theta_nominal`` is then unused)."""

    def __init__(
        self,
        limits: RuntimeLimits,
        dt: float,
        theta_nominal: tuple[float, float, float] | None,
        *,
        constant_mass: tuple[float, float, float] | None = None,
    ) -> None:
        if (theta_nominal is None) == (constant_mass is None):
            raise ValueError("give the arm's mass terms or a constant mass matrix, not both")
        self.limits = limits
        self.dt = dt
        self.theta_nominal = theta_nominal or (0.0, 0.0, 0.0)
        self.constant_mass = constant_mass
        if constant_mass is not None:  # no branch on the arm's hot path
            self.mass = lambda q1: constant_mass  # type: ignore[method-assign]
        self.damping = 0.0  # N·s/m, the escalated task-space damping of a stop
        self.saturated_since = 0  # tick the damping last sat below its ceiling
        self.stop_tick = 0  # tick the stop began
        self.rest_ticks = 0  # ticks in a row the hand has rested (emergency stop)
        self.release: Blend | None = None  # the emergency stop's fade to zero torque

    def begin(self, tick: int, *, emergency: bool = False) -> None:
        """A stop begins at ``tick``; an emergency stop also forgets any earlier release."""
        self.stop_tick = tick
        if emergency:
            self.release = None
            self.rest_ticks = 0

    def clear(self) -> None:
        """A latched stop is reset: no damping, no release."""
        self.damping = 0.0
        self.release = None

    def mass(self, q1: float) -> tuple[float, float, float]:
        """The nominal arm's mass matrix at elbow angle ``q1`` (rad): ``(m00, m01, m11)``,
        kg·m² (a gantry's constant one, kg)."""
        t1, t2, t3 = self.theta_nominal
        c2 = math.cos(q1)
        return t1 + 2.0 * t3 * c2, t2 + t3 * c2, t2

    def damping_torque(
        self,
        jac: tuple[float, float, float, float],
        v0: float,
        v1: float,
        q1: float,
        tick: int,
    ) -> tuple[float, float]:
        """Extra damping of a stop, ``−Jᵀ b ẋ`` (N·m), for the Jacobian ``jac`` (row-major),
        the hand's velocity ``(v0, v1)`` (m/s) and the elbow angle ``q1`` (rad). While the
        hand is faster than ``hold_speed``, ``b`` grows as fast as ``stop_torque_rate``
        allows (the torque it adds moves by at most ``stop_torque_rate·dt`` per tick) up to
        ``damping_max``; the actuators' limits clip the total. Below ``hold_speed`` it
        relaxes at ``damping_rate``. The braking time constant, the smallest eigenvalue of
        ``(Jᵀ b J)⁻¹ M`` (the nominal, lighter arm's ``M``: a conservative bound), stays
        above ``brake_tau_s``, so the torque fades over tens of ticks instead of stepping
        as the hand comes to rest."""
        lim = self.limits
        speed = math.hypot(v0, v1)
        if not math.isfinite(speed):
            return 0.0, 0.0
        j00, j01, j10, j11 = jac
        p0, p1 = j00 * v0 + j10 * v1, j01 * v0 + j11 * v1  # Jᵀ ẋ
        per_b = max(abs(p0), abs(p1))  # N·m per N·s/m of damping
        lam = largest_generalized_eigenvalue(
            (j00 * j00 + j10 * j10, j00 * j01 + j10 * j11, j01 * j01 + j11 * j11),
            self.mass(q1),
        )
        ceiling = (
            lim.damping_max if lam <= 0.0 else min(lim.damping_max, 1.0 / (lim.brake_tau_s * lam))
        )
        if speed > lim.hold_speed:
            step = min(lim.stop_torque_rate * self.dt, lim.torque_step)
            self.damping = min(ceiling, self.damping + step / max(per_b, 1e-6))
        else:
            self.damping = max(0.0, self.damping - lim.damping_rate * self.dt)
        self.damping = min(self.damping, ceiling)
        if self.damping < ceiling:
            self.saturated_since = tick
        b = self.damping
        return -b * p0, -b * p1

    def runaway(
        self, speed: float, w0: float, w1: float, last: tuple[float, float], tick: int
    ) -> str:
        """Why the hand (``speed``, m/s) must lose motor power, or ``""``: ``stop_grace_s``
        after the stop it is still faster than ``speed`` while the robot feeds it energy
        (``τ·q̇ > 0`` for the last torque ``last``, N·m, and the joint rates ``(w0, w1)``,
        rad/s) or the damping has been at its ceiling for ``stop_grace_s``. Call it after
        :meth:`damping_torque` of the same tick."""
        lim = self.limits
        if not speed > lim.speed:
            return ""
        since = (tick - self.stop_tick) * self.dt
        feeding = last[0] * w0 + last[1] * w1 > 0.0
        saturated = (tick - self.saturated_since) * self.dt >= lim.stop_grace_s
        if since >= lim.stop_grace_s and (feeding or saturated):
            return f"hand at {speed:.2f} m/s in the stop, above {lim.speed:g} m/s"
        return ""

    def estop_gain(
        self, speed: float, force: float, t0: float, t1: float, tick: int, fading: bool
    ) -> tuple[float, bool]:
        """The emergency stop's factor on its braking torque ``(t0, t1)`` (N·m), and whether
        motor power must go now. 1 while it brakes and holds (and while a fade into the stop,
        ``fading``, is still running); once the hand (``speed``, m/s) has rested
        :data:`ESTOP_REST_S` with the person's ``force`` (N) below ``estop_release_force``,
        or after ``estop_brake_s``, a quintic fade to 0 over ``estop_release_s`` (and as many
        ticks as ``torque_step`` asks); at its end ``(0, True)``: power is removed with no
        torque applied."""
        lim = self.limits
        release = self.release
        if release is None:
            resting = speed < lim.estop_rest_speed and force < lim.estop_release_force
            self.rest_ticks = self.rest_ticks + 1 if resting else 0
            since = (tick - self.stop_tick) * self.dt
            if fading or (self.rest_ticks * self.dt < ESTOP_REST_S and since < lim.estop_brake_s):
                return 1.0, False
            size = max(abs(t0), abs(t1)) if math.isfinite(t0 + t1) else 0.0
            ticks = max(
                math.ceil(lim.estop_release_s / self.dt - 1e-9),
                math.ceil(SMOOTHSTEP_SLOPE * size / lim.torque_step - 1e-9),
            )
            release = self.release = Blend(np.zeros(2), tick, ticks)
        u = min(1.0, (tick - release.start_tick) / release.ticks)
        if u >= 1.0:
            return 0.0, True
        return 1.0 - smoothstep(u), False


def largest_generalized_eigenvalue(
    b: tuple[float, float, float], m: tuple[float, float, float]
) -> float:
    """The largest ``λ`` with ``det(B − λM) = 0`` for symmetric 2×2 ``B`` (positive
    semi-definite) and ``M`` (positive definite), each given as ``(x00, x01, x11)``: the
    largest eigenvalue of ``M⁻¹B``, in closed form. 0 when ``M`` is singular or not finite."""
    b00, b01, b11 = b
    m00, m01, m11 = m
    a = m00 * m11 - m01 * m01
    if not (math.isfinite(a) and a > 0.0):
        return 0.0
    half_b = 0.5 * (b00 * m11 + b11 * m00 - 2.0 * b01 * m01)
    c = b00 * b11 - b01 * b01
    disc = max(0.0, half_b * half_b - a * c)
    return (half_b + math.sqrt(disc)) / a
