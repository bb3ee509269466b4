"""What the discrete-time loop accepts: law parameters that are stable at a rig's control
rate, for its arm.

The law's :data:`~controller.law.params.BOUNDS` do not know the loop rate; these checks do.
They are used alike by the rig (its configuration at start and every request it is sent),
and by the server (a patient's parameters, a live change) at the product's nominal rate.

- **Sliding damping** ``−K_s s``: sampled with a zero-order hold, one period moves the joint
  velocities by ``−dt·M(q)⁻¹K_s`` times themselves. With ``ρ = dt·λmax(M(q)⁻¹K_s)`` above 2
  the loop diverges; above 1 each tick overshoots (the velocity changes sign every period:
  the torque flips by ``±K_s‖s‖``, the limit cycle the audit met at ``K_s = 500`` and
  1 kHz). Accepted: ``ρ ≤ 1`` at every elbow angle, for the arm's stated (nominal) mass
  matrix. Measured on the simulated rig (its true arm 30 % heavier than nominal) the
  limit cycle starts between ``ρ = 1.3`` and ``1.7`` of that arm.
- **Sliding fade-out** ``w_s``: the allowed human force fades in as ``‖s_x‖`` goes from 0
  to ``w_s``; a change of ``‖s_x‖`` per period of the same order as ``w_s`` switches the
  force within a tick (12.5 N·m steps at ``w_s = 10⁻⁴`` and 1 kHz). ``‖s_x‖`` moves by an
  amount proportional to the period, so ``w_s ≥ W_S_PER_PERIOD · dt`` (3 mm/s at 1 kHz,
  where 3 mm/s measured a 1.5 N·m step with a 60 N spike and 1 mm/s a 4.2 N·m step).

Pure: numbers in, reasons out; no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from controller.law.params import LawParams, ParameterError

#: The product's rigs run at 1 kHz: the rate the server checks a patient's parameters at.
NOMINAL_RATE_HZ = 1000.0
#: Largest accepted ``ρ = dt·λmax(M⁻¹K_s)``: a tick's damping removes at most the velocity.
DAMPING_RHO_MAX = 1.0
#: Smallest accepted ``w_s`` per second of control period (m/s per s).
W_S_PER_PERIOD = 3.0
#: Elbow angles the damping check covers (rad): every one, the straight arm included.
_ELBOW_SAMPLES = 181


def _rate_text(dt: float) -> str:
    hz = 1.0 / dt
    return f"{hz / 1000.0:g} kHz" if hz >= 1000.0 else f"{hz:g} Hz"


def damping_rho(K_s: Sequence[float], dt: float, mass: Sequence[float]) -> float:
    """``ρ = dt · max_q λmax(M(q)⁻¹ diag(K_s))`` (dimensionless) for a 2-link arm whose mass
    matrix is ``[[θ₁ + 2θ₃c, θ₂ + θ₃c], [θ₂ + θ₃c, θ₂]]`` (``mass = (θ₁, θ₂, θ₃)``, kg·m²,
    ``c = cos q₂``), over every elbow angle; ``dt`` in s, ``K_s`` in N·m·s/rad per joint
    (one value: both). ``inf`` when the mass matrix is not positive definite.

    ``mass = (m_x, m_y)`` (two values, kg) is an XY gantry's constant diagonal inertia
    (``K_s`` then in N·s/m): ``ρ = dt · max(K_x / m_x, K_y / m_y)``."""
    k0 = float(K_s[0])
    k1 = float(K_s[1] if len(K_s) > 1 else K_s[0])
    if len(mass) == 2:
        m_x, m_y = (float(v) for v in mass)
        if not (math.isfinite(m_x) and math.isfinite(m_y) and m_x > 0.0 and m_y > 0.0):
            return math.inf
        return dt * max(k0 / m_x, k1 / m_y)
    t1, t2, t3 = (float(v) for v in mass[:3])
    worst = 0.0
    for i in range(_ELBOW_SAMPLES):
        c = math.cos(math.pi * i / (_ELBOW_SAMPLES - 1))
        m00, m01, m11 = t1 + 2.0 * t3 * c, t2 + t3 * c, t2
        det = m00 * m11 - m01 * m01
        if not (math.isfinite(det) and det > 0.0 and m00 > 0.0):
            return math.inf
        # eigenvalues of M⁻¹K = (1/det)·[[m11 k0, −m01 k1], [−m01 k0, m00 k1]]
        tr = (m11 * k0 + m00 * k1) / det
        dk = k0 * k1 / det
        disc = max(0.0, 0.25 * tr * tr - dk)
        worst = max(worst, 0.5 * tr + math.sqrt(disc))
    return worst * dt


def loop_problems(params: LawParams, dt: float, mass: Sequence[float]) -> list[str]:
    """Why ``params`` would not be stable in a loop of period ``dt`` (s) on an arm of
    nominal mass terms ``mass`` (a gantry's masses; see :func:`damping_rho`), in words;
    empty when accepted."""
    problems: list[str] = []
    if not (math.isfinite(dt) and dt > 0.0):
        return [f"the control period {dt!r} s must be finite and > 0"]
    rate = _rate_text(dt)
    rho = damping_rho(params.K_s, dt, mass)
    if not rho <= DAMPING_RHO_MAX:
        scale = DAMPING_RHO_MAX / rho if math.isfinite(rho) and rho > 0.0 else 0.0
        most = ", ".join(f"{k * scale:.3g}" for k in params.K_s)
        given = ", ".join(f"{k:g}" for k in params.K_s)
        unit = "N·s/m" if len(mass) == 2 else "N·m·s/rad"
        problems.append(
            f"K_s = ({given}) {unit} is unstable at {rate} on this arm (each tick's damping "
            f"would overshoot: ρ = {rho:.2f} > {DAMPING_RHO_MAX:g}): at most ({most})"
        )
    least = W_S_PER_PERIOD * dt
    if params.w_s < least:
        problems.append(
            f"w_s = {params.w_s:g} m/s switches the allowed human force within a tick at "
            f"{rate}: at least {least:.3g} m/s"
        )
    return problems


def check_loop(params: LawParams, dt: float, mass: Sequence[float]) -> None:
    """Raise :class:`ParameterError` with the reasons when :func:`loop_problems` finds any."""
    problems = loop_problems(params, dt, mass)
    if problems:
        name = "K_s" if problems[0].startswith("K_s") else "w_s"
        value = params.K_s if name == "K_s" else params.w_s
        raise ParameterError(name, value, math.nan, math.nan, "", "; ".join(problems))
