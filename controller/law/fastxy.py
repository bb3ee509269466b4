"""The same law as :mod:`controller.law.step` (``target = "clock"``), specialised to the
Cartesian XY gantry of :mod:`controller.arm.xy` and compiled with numba, with the contract
of :mod:`controller.law.fast2dof` (its ``inp`` and ``out`` layouts, ``OUT_*``, ``FAULT_*``;
``θ̂`` updated in place; zero torque and ``θ̂`` untouched on a fault).

The gantry's hand is ``x = S q + x0`` with ``S = diag(s_x, s_y)`` constant, so ``J = S``,
``J̇ = 0`` and, with ``A = 0``, ``q̇_r = S⁻¹ y`` and ``q̈_r = S⁻¹ ẏ``. The regressor is
``Y = [[q̈_r₀, 0, q̇_r₀, 0], [0, q̈_r₁, 0, q̇_r₁]]`` for ``θ = [m_x, m_y, b_x, b_y]``
(kg, kg, N·s/m, N·s/m); the forces are N, ``K_s`` N·s/m. Everything in task space (the
weight, the stiffness and its cap band, the sector force, the force cap) and the
projection onto the plausible box are fast2dof's own functions.

``P`` is fast2dof's layout (:func:`~controller.law.fast2dof.pack_layout`) with the arm's
geometry slots holding ``s_x, s_y`` (``P_SX, P_SY``), the set's fifth entry unused, and
the hand at ``q = 0`` appended (``P_X0``); ``state`` is ``θ̂(4)``.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from controller.arm.friction import JointFriction
from controller.arm.xy import XYParams
from controller.law.fast2dof import (
    FAULT_NONFINITE,
    FAULT_NUMERIC,
    IN_FH,
    IN_Q,
    IN_QD,
    N_PARAMS_PACKED,
    P_DEADZONE,
    P_KS1,
    P_KS2,
    P_L1,
    P_L2,
    P_L3,
    P_L4,
    P_LINK1,
    P_LINK2,
    _cancelled,
    _clip,
    _fault,
    _feed_friction,
    _finite_inputs,
    _finite_joints,
    _interaction,
    _project,
    _task,
    _write_out,
    pack_layout,
)
from controller.law.params import LawParams
from controller.law.projection import ParameterSet
from controller.law.stiffness import CAP_BAND

#: The transmission scale ``S`` (m per joint unit) in the arm's geometry slots.
P_SX, P_SY = P_LINK1, P_LINK2
#: The hand's position at ``q = 0`` (m), after fast2dof's entries.
P_X0 = N_PARAMS_PACKED
N_PARAMS_XY = N_PARAMS_PACKED + 2
#: ``θ̂ = [m_x, m_y, b_x, b_y]``.
N_STATE_XY = 4


def pack_xy(
    params: LawParams,
    gantry: XYParams,
    parameter_set: ParameterSet | None = None,
    *,
    cap_band: float = CAP_BAND,
    friction: JointFriction | None = None,
) -> NDArray[np.float64]:
    """Pack ``params``, the gantry's transmission and origin and the box ``θ̂`` is projected
    onto (default :meth:`XYParams.plausible_set`) for :func:`step_xy`; ``cap_band`` and
    ``friction`` as :func:`~controller.law.fast2dof.pack`."""
    pset = parameter_set if parameter_set is not None else gantry.plausible_set()
    if len(pset.low) != N_STATE_XY:
        raise ValueError(f"the parameter set has {len(pset.low)} entries; expected {N_STATE_XY}")
    if pset.inertia_margin is not None:
        raise ValueError("a gantry's plausible set is a box (its inertia is diagonal): no cone")
    sx, sy = (float(v) for v in gantry.scale)
    out = pack_layout(
        params,
        (sx, sy, 0.0),
        pset,
        cap_band=cap_band,
        friction=friction,
        extra=tuple(float(v) for v in gantry.origin),
    )
    assert out.shape == (N_PARAMS_XY,)
    return out


@numba.njit(cache=True, error_model="numpy")
def step_xy(
    P: NDArray[np.float64],
    inp: NDArray[np.float64],
    state: NDArray[np.float64],
    dt: float,
    out: NDArray[np.float64],
) -> None:
    """One control step of the gantry: writes ``out`` and advances ``state`` (θ̂) in place.

    Non-finite ``inp``, ``state`` or ``dt`` (or a non-finite result): zero force, ``θ̂``
    unchanged, ``out[OUT_FAULT]`` set (``FAULT_*``)."""
    if not _finite_inputs(inp, state, dt):
        _fault(out, FAULT_NONFINITE)
        return
    sx, sy = P[P_SX], P[P_SY]
    w1, w2 = inp[IN_QD], inp[IN_QD + 1]
    x0 = sx * inp[IN_Q] + P[P_X0]
    x1 = sy * inp[IN_Q + 1] + P[P_X0 + 1]
    xd0, xd1 = sx * w1, sy * w2
    dx0, dx1, z, w, kappa, y0, y1, yd0, yd1 = _task(P, inp, x0, x1, xd0, xd1)
    qdr0, qdr1 = y0 / sx, y1 / sy
    qddr0, qddr1 = yd0 / sx, yd1 / sy
    sv0, sv1 = w1 - qdr0, w2 - qdr1
    sx0, sx1 = sx * sv0, sy * sv1
    r, region, fa0, fa1, sector, c0, c1, fsat = _interaction(P, inp, z, sx0, sx1)
    th = state
    # τ = −Sᵀκδx − K_s s + Yθ̂ + SᵀC_x, + F̂(q̇_r) with the rig's friction.
    tau0 = -sx * kappa * dx0 - P[P_KS1] * sv0 + qddr0 * th[0] + qdr0 * th[2] + sx * c0
    tau1 = -sy * kappa * dx1 - P[P_KS2] * sv1 + qddr1 * th[1] + qdr1 * th[3] + sy * c1
    tau0, tau1 = _feed_friction(P, tau0, tau1, qdr0, qdr1)
    raw = tau0 + tau1 + qddr0 + qddr1 + kappa  # NaN or inf here would be hidden by the clip
    tau0, tau1, tsat = _clip(P, tau0, tau1)
    # θ̂ ← Proj_Ω(θ̂ − dt L Yᵀ s), no adaptation inside the dead-zone of ‖K_s s‖.
    ks0, ks1 = P[P_KS1] * sv0, P[P_KS2] * sv1
    adapt = 0.0 if ks0 * ks0 + ks1 * ks1 <= P[P_DEADZONE] * P[P_DEADZONE] else dt
    n0 = th[0] - adapt * P[P_L1] * (qddr0 * sv0)
    n1 = th[1] - adapt * P[P_L2] * (qddr1 * sv1)
    n2 = th[2] - adapt * P[P_L3] * (qdr0 * sv0)
    n3 = th[3] - adapt * P[P_L4] * (qdr1 * sv1)
    if not (math.isfinite(raw) and math.isfinite(n0 + n1 + n2 + n3)):
        _fault(out, FAULT_NUMERIC)
        return
    ok, n0, n1, n2, n3, _ = _project(P, n0, n1, n2, n3, 0.0)  # the box: no cone is packed
    if ok:
        th[0], th[1], th[2], th[3] = n0, n1, n2, n3
    _write_out(
        out, tau0, tau1, region, sector, kappa, w, sv0, sv1, sx0, sx1, dx0, dx1, fa0, fa1,
        tsat, fsat, qdr0, qdr1, qddr0, qddr1, x0, x1, xd0, xd1, r,
    )  # fmt: skip


@numba.njit(cache=True, error_model="numpy")
def damping_xy(
    P: NDArray[np.float64], inp: NDArray[np.float64], state: NDArray[np.float64], cancel: bool
) -> tuple[float, float]:
    """Safety-stop force ``−K_s q̇ + Y(q, q̇, 0, 0) θ̂ = −K_s q̇`` (N; the gantry has no
    gravity, and its friction term rides on ``q̇_r = 0``), plus ``−Sᵀ f_h`` (capped at the
    force limit) when ``cancel``: as :func:`~controller.law.fast2dof.damping2`.

    Never non-finite: zero force when ``q``, ``q̇`` or ``θ̂`` is not finite, and no
    cancellation when ``f_h`` is not finite."""
    if not _finite_joints(inp, state):
        return 0.0, 0.0
    tau0 = -P[P_KS1] * inp[IN_QD]
    tau1 = -P[P_KS2] * inp[IN_QD + 1]
    if cancel and math.isfinite(inp[IN_FH]) and math.isfinite(inp[IN_FH + 1]):
        f0, f1 = _cancelled(P, inp)
        tau0 += P[P_SX] * f0
        tau1 += P[P_SY] * f1
    tau0, tau1, _ = _clip(P, tau0, tau1)
    return tau0, tau1
