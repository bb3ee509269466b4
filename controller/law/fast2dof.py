"""The same law as :mod:`controller.law.step` (``target = "clock"``), specialised to a 2-link
planar arm and compiled with numba: scalar arithmetic on packed float arrays, no allocation.

With ``A = 0`` and a square Jacobian, ``q̇_r = J⁻¹ y`` with ``y = ẋ_d − α κ δx`` and
``q̈_r = J⁻¹ (ẏ − J̇ q̇_r)``; the general path goes through ``ℳ`` and the pseudo-inverse,
and the tests hold the two to rounding error.

Layouts (indices are module constants):

- ``P`` packed parameters, from :func:`pack`;
- ``inp`` = ``q(2), q̇(2), f_h(2), x_des(2), x_des'(2), x_des''(2)`` (the exercise at ``τ``);
- ``state`` = ``θ̂(5)``, updated in place;
- ``out`` diagnostics, written in place (``OUT_*``); ``OUT_W`` is also the clock rate;
  ``OUT_FAULT`` the fault code (``FAULT_*``), 0 when the step ran.

The step never turns a non-finite number into torque: it checks its inputs first and its
results last, and on a fault commands zero torque without touching ``θ̂``.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from controller.arm.friction import JointFriction
from controller.arm.planar2 import TwoLinkParams
from controller.law.params import LawParams
from controller.law.projection import BISECTIONS, BOX_SLACK, MIN_GAIN, ParameterSet
from controller.law.stiffness import CAP_BAND, cap_band_radii

# Packed parameter indices.
(
    P_AH,
    P_A,
    P_K1,
    P_ALPHA,
    P_KS1,
    P_KS2,
    P_L1,
    P_L2,
    P_L3,
    P_L4,
    P_L5,
    P_BETA,
    P_WS,
    P_FLIM,
    P_TAU1,
    P_TAU2,
    P_EPS,
    P_AR,
    P_AT,
    P_AC,
    P_AG,
    P_CAPLO,
    P_CAPHI,
    P_LINK1,
    P_LINK2,
    P_GRAV,
    P_THLO,
    P_THHI,
    P_CONE,
    P_DEADZONE,
    P_CAPBAND,
    P_FV,
    P_FC,
    P_FEPS,
) = (*range(26), 26, 31, 36, 37, 38, 39, 41, 43)
N_PARAMS_PACKED = 44

# Input layout.
IN_Q, IN_QD, IN_FH, IN_XS, IN_XSD, IN_XSDD = 0, 2, 4, 6, 8, 10
N_IN = 12

# State layout.
ST_THETA = 0
N_STATE = 5

# Output layout.
(
    OUT_TAU,
    OUT_REGION,
    OUT_SECTOR,
    OUT_KAPPA,
    OUT_W,
    OUT_S,
    OUT_SX,
    OUT_DX,
    OUT_DELTA,
    OUT_FALLOWED,
    OUT_GUARD,
    OUT_TSAT,
    OUT_FSAT,
    OUT_QDR,
    OUT_QDDR,
    OUT_X,
    OUT_XD,
    OUT_DET,
    OUT_R,
    OUT_FAULT,
) = (0, 2, 3, 4, 5, 6, 8, 10, 12, 14, 16, 17, 18, 19, 21, 23, 25, 27, 28, 29)
N_OUT = 30

#: Fault codes written to ``out[OUT_FAULT]`` (a float holding a small integer).
#: ``FAULT_NONE``: the step ran. ``FAULT_NONFINITE``: an input (``q``, ``q̇``, ``f_h``, the
#: exercise), ``θ̂`` or ``dt`` was NaN or infinite. ``FAULT_NUMERIC``: the inputs were finite
#: but the arithmetic was not (a kinematic singularity, ``det J = 0``). On any fault the
#: step writes zero torque and zeros everywhere else, and leaves ``θ̂`` untouched; the caller
#: decides what a fault means (the runtime latches it into a stop).
FAULT_NONE, FAULT_NONFINITE, FAULT_NUMERIC = 0, 1, 2


def pack(
    params: LawParams,
    arm: TwoLinkParams,
    parameter_set: ParameterSet | None = None,
    *,
    cap_band: float = CAP_BAND,
    friction: JointFriction | None = None,
) -> NDArray[np.float64]:
    """Pack ``params``, the arm's geometry and the set ``θ̂`` is projected onto (default: the
    plausible set of ``arm``, :meth:`TwoLinkParams.plausible_set`) for the compiled step;
    ``cap_band`` is the force cap's band ``δ`` (:data:`controller.law.stiffness.CAP_BAND`;
    0 gives the hard ``min`` of the first version, for comparison); ``friction`` the rig's
    measured joint friction, fed forward at ``q̇_r`` (as ``control_step(..., friction=…)``;
    none by default: ``P_FEPS = 0`` turns it off)."""
    pset = parameter_set if parameter_set is not None else arm.plausible_set()
    if len(pset.low) != N_STATE:
        raise ValueError(f"the parameter set has {len(pset.low)} entries; expected {N_STATE}")
    out = pack_layout(
        params, (arm.l1, arm.l2, arm.gravity), pset, cap_band=cap_band, friction=friction
    )
    assert out.shape == (N_PARAMS_PACKED,)
    return out


def pack_layout(
    params: LawParams,
    geometry: tuple[float, float, float],
    pset: ParameterSet,
    *,
    cap_band: float,
    friction: JointFriction | None,
    extra: tuple[float, ...] = (),
) -> NDArray[np.float64]:
    """The packed layout (``P_*``) of any 2-joint kinematics: the law's entries, the arm's
    three geometry slots ``P_LINK1, P_LINK2, P_GRAV`` (what a kinematics makes of them is its
    own), the set ``pset`` (at most ``N_STATE`` entries, padded with 0; no cone without an
    inertia margin), the cap band, the friction fed forward, then ``extra`` entries."""
    n = len(pset.low)
    if n > N_STATE:
        raise ValueError(f"the parameter set has {n} entries; at most {N_STATE}")
    if friction is not None and friction.n != 2:
        raise ValueError(f"the friction model has {friction.n} joints; expected 2")
    if params.target != "clock":
        raise ValueError("the compiled 2-DOF path implements target='clock' only")
    c = params._derived
    k_s, tau = params.gains_for(2)
    pad = (0.0,) * (N_STATE - n)
    gains = (*params.adaptation_for(n), *pad)
    edges = cap_band_radii(params, cap_band)
    cap = (edges[0], edges[-1]) if edges else (-1.0, -1.0)  # outer edges of the cap band
    values = [
        params.a_h,
        params.a,
        params.k1,
        params.alpha,
        k_s[0],
        k_s[1],
        *gains,
        params.beta,
        params.w_s,
        params.force_limit,
        tau[0],
        tau[1],
        params.guard_margin,
        c.a_r,
        c.a_t,
        c.a_c,
        c.a_g,
        cap[0],
        cap[1],
        *geometry,
        *pset.low,
        *pad,
        *pset.high,
        *pad,
        -1.0 if pset.inertia_margin is None else pset.inertia_margin,
        pset.deadzone,
        cap_band,
        *(friction.viscous if friction is not None else (0.0, 0.0)),
        *(friction.coulomb if friction is not None else (0.0, 0.0)),
        friction.v_eps if friction is not None else 0.0,
        *extra,
    ]
    return np.array(values, dtype=np.float64)


@numba.njit(cache=True, inline="always", error_model="numpy")
def _falling(z: float, z0: float, z1: float) -> tuple[float, float, float]:
    span = z1 - z0
    u = (z - z0) / span
    if u <= 0.0:
        return 1.0, 0.0, 0.0
    if u >= 1.0:
        return 0.0, 0.0, 0.0
    u2 = u * u
    s = u2 * u * (10.0 + u * (-15.0 + 6.0 * u))
    ds = 30.0 * u2 * (1.0 - u) ** 2
    dds = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u)
    return 1.0 - s, -ds / span, -dds / (span * span)


@numba.njit(cache=True, inline="always", error_model="numpy")
def _applied_stiffness(z: float, P: NDArray[np.float64]) -> tuple[float, float]:
    a_c = P[P_AC]
    if z >= a_c * a_c:
        return 0.0, 0.0
    a_h = P[P_AH]
    if z <= a_h * a_h:
        return 0.0, 0.0
    v = math.exp(-P[P_A] * (z - a_h * a_h))
    k = P[P_K1] * (1.0 - v) ** 2 * v
    dk = -P[P_A] * P[P_K1] * v * (1.0 - v) * (1.0 - 3.0 * v)
    lo, hi = P[P_CAPLO], P[P_CAPHI]
    if lo > 0.0 and lo * lo < z < hi * hi:  # the cap band (stiffness.cap_smooth)
        flim, band = P[P_FLIM], P[P_CAPBAND]
        rho = math.sqrt(z)
        u = k * rho / flim
        if u >= 1.0 + band:
            k = flim / rho
            dk = -0.5 * flim / (rho * z)
        elif u > 1.0 - band:
            t = (u - 1.0 + band) / (2.0 * band)
            t3 = t * t * t
            s = t3 * (10.0 + t * (-15.0 + 6.0 * t))
            phi = min(1.0, u - 2.0 * band * t3 * t * (2.5 + t * (-3.0 + t)))
            dk = (1.0 - s) * (dk + 0.5 * k / z) - 0.5 * flim * phi / (rho * z)
            k = flim * phi / rho
    a_r = P[P_AR]
    if z > a_r * a_r:
        g, dg, _ = _falling(z, a_r * a_r, a_c * a_c)
        dk = dg * k + g * dk
        k = g * k
    return k, dk


@numba.njit(cache=True, inline="always", error_model="numpy")
def _sector_force(
    fx: float, fy: float, sx: float, sy: float, beta: float
) -> tuple[float, float, int]:
    f_norm = math.sqrt(fx * fx + fy * fy)
    s_norm = math.sqrt(sx * sx + sy * sy)
    if f_norm == 0.0 or s_norm == 0.0:
        return 0.0, 0.0, 0
    e0x, e0y = -sx / s_norm, -sy / s_norm
    fhx, fhy = fx / f_norm, fy / f_norm
    cos_g = e0x * fhx + e0y * fhy
    cos_g = min(1.0, max(-1.0, cos_g))
    gamma = math.acos(cos_g)
    if gamma <= beta:
        return fx, fy, 0
    if gamma >= beta + 0.5 * math.pi:
        return 0.0, 0.0, 2
    px, py = fhx - cos_g * e0x, fhy - cos_g * e0y
    pn = math.sqrt(px * px + py * py)
    px, py = px / pn, py / pn
    cb, sb = math.cos(beta), math.sin(beta)
    mag = f_norm * math.cos(gamma - beta) ** 2
    return (cb * e0x + sb * px) * mag, (cb * e0y + sb * py) * mag, 1


@numba.njit(cache=True, inline="always", error_model="numpy")
def _task(
    P: NDArray[np.float64], inp: NDArray[np.float64], x0: float, x1: float, xd0: float, xd1: float
) -> tuple[float, float, float, float, float, float, float, float, float]:
    """The task-space part of the law, any kinematics: from the hand's position ``x`` (m)
    and velocity ``ẋ`` (m/s) and the exercise in ``inp``: ``Δx`` (m), ``z = ‖Δx‖²`` (m²),
    the weight ``w``, ``κ`` (N/m) and ``y = ẋ_d − α κ δx`` with ``ẏ`` (task
    space; the caller maps them to the joints)."""
    xs0, xs1 = inp[IN_XS], inp[IN_XS + 1]
    xt0, xt1 = inp[IN_XSD], inp[IN_XSD + 1]
    xtt0, xtt1 = inp[IN_XSDD], inp[IN_XSDD + 1]
    # Weight; the target x_d = x_des(τ) moves at w·x_des'(τ).
    dx0, dx1 = x0 - xs0, x1 - xs1
    z = dx0 * dx0 + dx1 * dx1
    a_r, a_t = P[P_AR], P[P_AT]
    w, w_z, _ = _falling(z, a_r * a_r, a_t * a_t)
    vd0, vd1 = w * xt0, w * xt1
    ded0, ded1 = xd0 - vd0, xd1 - vd1
    zd = 2.0 * (dx0 * ded0 + dx1 * ded1)
    wd = w_z * zd
    ad0 = wd * xt0 + w * w * xtt0
    ad1 = wd * xt1 + w * w * xtt1
    # Applied stiffness κ = gate(‖Δx‖)·k_c(‖δx‖), with δx = Δx.
    k_c, k_c_z = _applied_stiffness(z, P)
    a_g = P[P_AG]
    gate, gate_dz, _ = _falling(z, a_g * a_g, a_t * a_t)
    kappa = gate * k_c
    kappa_d = (gate_dz * k_c + gate * k_c_z) * zd
    alpha = P[P_ALPHA]
    y0 = vd0 - alpha * kappa * dx0
    y1 = vd1 - alpha * kappa * dx1
    yd0 = ad0 - alpha * (kappa_d * dx0 + kappa * ded0)
    yd1 = ad1 - alpha * (kappa_d * dx1 + kappa * ded1)
    return dx0, dx1, z, w, kappa, y0, y1, yd0, yd1


@numba.njit(cache=True, inline="always", error_model="numpy")
def _interaction(
    P: NDArray[np.float64], inp: NDArray[np.float64], z: float, sx0: float, sx1: float
) -> tuple[float, int, float, float, int, float, float, bool]:
    """Region and interaction, any kinematics: for ``z = ‖Δx‖²`` (m²), the task-space
    sliding vector ``s_x`` (m/s) and the human force in ``inp``: ``r`` (m), the region's
    code, the allowed force (N), the sector's code and the capped ``C_x = f_a − f_h`` (N)
    with whether the cap acted."""
    r = math.sqrt(z)
    a_h, a_r, a_t = P[P_AH], P[P_AR], P[P_AT]
    if r <= a_h:
        region = 0
    elif r <= a_r:
        region = 1
    elif r < a_t:
        region = 2
    else:
        region = 3
    fhx, fhy = inp[IN_FH], inp[IN_FH + 1]
    if region >= 2:
        fa0, fa1, sector = 0.0, 0.0, 2
    else:
        cx0, cx1, sector = _sector_force(fhx, fhy, sx0, sx1, P[P_BETA])
        sn = math.sqrt(sx0 * sx0 + sx1 * sx1)
        ws = P[P_WS]
        mus = 1.0 if sn >= ws else math.sin(0.5 * math.pi * sn / ws) ** 2
        mux = 1.0 if r <= a_h else math.sin(0.5 * math.pi * (a_r - r) / (a_r - a_h)) ** 2
        fa0, fa1 = mus * mux * cx0, mus * mux * cx1
    if fhx == 0.0 and fhy == 0.0:
        sector = 0
    c0, c1 = fa0 - fhx, fa1 - fhy
    cn = math.sqrt(c0 * c0 + c1 * c1)
    fsat = cn > P[P_FLIM]
    if fsat:
        c0 *= P[P_FLIM] / cn
        c1 *= P[P_FLIM] / cn
    return r, region, fa0, fa1, sector, c0, c1, fsat


@numba.njit(cache=True, inline="always", error_model="numpy")
def _write_out(
    out: NDArray[np.float64],
    tau0: float,
    tau1: float,
    region: int,
    sector: int,
    kappa: float,
    w: float,
    sv0: float,
    sv1: float,
    sx0: float,
    sx1: float,
    dx0: float,
    dx1: float,
    fa0: float,
    fa1: float,
    tsat: bool,
    fsat: bool,
    qdr0: float,
    qdr1: float,
    qddr0: float,
    qddr1: float,
    x0: float,
    x1: float,
    xd0: float,
    xd1: float,
    r: float,
) -> None:
    """A step's results into ``out`` (``OUT_*``), any kinematics."""
    out[OUT_TAU] = tau0
    out[OUT_TAU + 1] = tau1
    out[OUT_REGION] = region
    out[OUT_SECTOR] = sector
    out[OUT_KAPPA] = kappa
    out[OUT_W] = w
    out[OUT_S] = sv0
    out[OUT_S + 1] = sv1
    out[OUT_SX] = sx0
    out[OUT_SX + 1] = sx1
    out[OUT_DX] = dx0
    out[OUT_DX + 1] = dx1
    out[OUT_DELTA] = dx0
    out[OUT_DELTA + 1] = dx1
    out[OUT_FALLOWED] = fa0
    out[OUT_FALLOWED + 1] = fa1
    out[OUT_GUARD] = 0.0
    out[OUT_TSAT] = 1.0 if tsat else 0.0
    out[OUT_FSAT] = 1.0 if fsat else 0.0
    out[OUT_QDR] = qdr0
    out[OUT_QDR + 1] = qdr1
    out[OUT_QDDR] = qddr0
    out[OUT_QDDR + 1] = qddr1
    out[OUT_X] = x0
    out[OUT_X + 1] = x1
    out[OUT_XD] = xd0
    out[OUT_XD + 1] = xd1
    out[OUT_DET] = 1.0
    out[OUT_R] = r
    out[OUT_FAULT] = FAULT_NONE


@numba.njit(cache=True, inline="always", error_model="numpy")
def _feed_friction(
    P: NDArray[np.float64], tau0: float, tau1: float, qdr0: float, qdr1: float
) -> tuple[float, float]:
    """``τ + F̂(q̇_r)``: the rig's friction fed forward at the reference velocity (none
    when ``P_FEPS = 0``)."""
    feps = P[P_FEPS]
    if feps > 0.0:
        tau0 += P[P_FV] * qdr0 + P[P_FC] * math.tanh(qdr0 / feps)
        tau1 += P[P_FV + 1] * qdr1 + P[P_FC + 1] * math.tanh(qdr1 / feps)
    return tau0, tau1


@numba.njit(cache=True, inline="always", error_model="numpy")
def _clip(P: NDArray[np.float64], tau0: float, tau1: float) -> tuple[float, float, bool]:
    """The torque clipped at the law's per-joint limits, and whether it was."""
    lim0, lim1 = P[P_TAU1], P[P_TAU2]
    tsat = abs(tau0) > lim0 or abs(tau1) > lim1
    return min(lim0, max(-lim0, tau0)), min(lim1, max(-lim1, tau1)), tsat


@numba.njit(cache=True, inline="always", error_model="numpy")
def _finite_joints(inp: NDArray[np.float64], state: NDArray[np.float64]) -> bool:
    """``q``, ``q̇`` and ``θ̂`` all finite (what a stop's damping needs)."""
    for i in range(4):
        if not math.isfinite(inp[i]):
            return False
    for i in range(state.shape[0]):  # noqa: SIM110 (numba compiles loops, not generators)
        if not math.isfinite(state[i]):
            return False
    return True


@numba.njit(cache=True, inline="always", error_model="numpy")
def _cancelled(P: NDArray[np.float64], inp: NDArray[np.float64]) -> tuple[float, float]:
    """``−f_h`` capped at the force limit (N): a stop's cancellation of the human force."""
    f0, f1 = -inp[IN_FH], -inp[IN_FH + 1]
    fn = math.sqrt(f0 * f0 + f1 * f1)
    if fn > P[P_FLIM]:
        f0 *= P[P_FLIM] / fn
        f1 *= P[P_FLIM] / fn
    return f0, f1


@numba.njit(cache=True, inline="always", error_model="numpy")
def _inertia_f(t0: float, t1: float, t2: float) -> float:
    return t1 * (t0 - t1) - t2 * t2


@numba.njit(cache=True, error_model="numpy")
def _cone(
    u0: float, u1: float, u2: float, g0: float, g1: float, g2: float, eps: float
) -> tuple[float, float, float]:
    """Exact projection onto ``f ≥ eps`` in the metric ``L⁻¹`` (as
    :func:`controller.law.projection.project_cone`)."""
    if _inertia_f(u0, u1, u2) >= eps:
        return u0, u1, u2
    d0 = 1.0 / max(g0, MIN_GAIN)
    d1 = 1.0 / max(g1, MIN_GAIN)
    d2 = 1.0 / max(g2, MIN_GAIN)
    mu_max = d0 + math.sqrt(d0 * d0 + d0 * d1)
    lo, hi = 0.0, mu_max
    b0, b1 = d0 * u0, d1 * u1
    for _ in range(BISECTIONS):
        mu = 0.5 * (lo + hi)
        det = d0 * (d1 + 2.0 * mu) - mu * mu
        if not det > 0.0:  # at or beyond μ_max (rounding)
            hi = mu
            continue
        x0 = ((d1 + 2.0 * mu) * b0 + mu * b1) / det
        x1 = (mu * b0 + d0 * b1) / det
        x2 = d2 * u2 / (d2 + 2.0 * mu)
        if _inertia_f(x0, x1, x2) < eps:
            lo = mu
        else:
            hi = mu
    mu = hi
    det = d0 * (d1 + 2.0 * mu) - mu * mu
    if not det > 0.0:
        mu = lo
        det = d0 * (d1 + 2.0 * mu) - mu * mu
    return (
        ((d1 + 2.0 * mu) * b0 + mu * b1) / det,
        (mu * b0 + d0 * b1) / det,
        d2 * u2 / (d2 + 2.0 * mu),
    )


@numba.njit(cache=True, error_model="numpy")
def _project(
    P: NDArray[np.float64], n0: float, n1: float, n2: float, n3: float, n4: float
) -> tuple[bool, float, float, float, float, float]:
    """``Proj_Ω(n)`` (as :meth:`ParameterSet.project`): the clip onto the box if it is in the
    cone, else the closest feasible active-set candidate; ``ok`` False if none is feasible
    (then the caller keeps ``θ̂``)."""
    lo, hi = P_THLO, P_THHI
    c0 = min(P[hi], max(P[lo], n0))
    c1 = min(P[hi + 1], max(P[lo + 1], n1))
    c2 = min(P[hi + 2], max(P[lo + 2], n2))
    n3 = min(P[hi + 3], max(P[lo + 3], n3))
    n4 = min(P[hi + 4], max(P[lo + 4], n4))
    eps = P[P_CONE]
    if eps <= 0.0 or _inertia_f(c0, c1, c2) >= 0.5 * eps:
        return True, c0, c1, c2, n3, n4
    g = (P[P_L1], P[P_L2], P[P_L3])
    u = (n0, n1, n2)
    best_d = math.inf
    b0, b1, b2 = c0, c1, c2
    for code in range(27):
        m0, m1, m2 = code % 3, (code // 3) % 3, code // 9
        s0 = u[0] if m0 == 0 else (P[lo] if m0 == 1 else P[hi])
        s1 = u[1] if m1 == 0 else (P[lo + 1] if m1 == 1 else P[hi + 1])
        s2 = u[2] if m2 == 0 else (P[lo + 2] if m2 == 1 else P[hi + 2])
        x0, x1, x2 = _cone(
            s0,
            s1,
            s2,
            g[0] if m0 == 0 else MIN_GAIN,
            g[1] if m1 == 0 else MIN_GAIN,
            g[2] if m2 == 0 else MIN_GAIN,
            eps,
        )
        if not (math.isfinite(x0) and math.isfinite(x1) and math.isfinite(x2)):
            continue
        if m0 != 0:
            x0 = s0
        elif not (P[lo] - BOX_SLACK <= x0 <= P[hi] + BOX_SLACK):
            continue
        if m1 != 0:
            x1 = s1
        elif not (P[lo + 1] - BOX_SLACK <= x1 <= P[hi + 1] + BOX_SLACK):
            continue
        if m2 != 0:
            x2 = s2
        elif not (P[lo + 2] - BOX_SLACK <= x2 <= P[hi + 2] + BOX_SLACK):
            continue
        x0 = min(P[hi], max(P[lo], x0))
        x1 = min(P[hi + 1], max(P[lo + 1], x1))
        x2 = min(P[hi + 2], max(P[lo + 2], x2))
        if _inertia_f(x0, x1, x2) < 0.5 * eps:
            continue
        gm0, gm1, gm2 = max(g[0], MIN_GAIN), max(g[1], MIN_GAIN), max(g[2], MIN_GAIN)
        d = (x0 - u[0]) ** 2 / gm0 + (x1 - u[1]) ** 2 / gm1 + (x2 - u[2]) ** 2 / gm2
        if d < best_d:
            best_d, b0, b1, b2 = d, x0, x1, x2
    return best_d < math.inf, b0, b1, b2, n3, n4


@numba.njit(cache=True, error_model="numpy")
def _fault(out: NDArray[np.float64], code: int) -> None:
    """Zero torque and diagnostics, and the fault code."""
    for i in range(out.shape[0]):
        out[i] = 0.0
    out[OUT_FAULT] = code


@numba.njit(cache=True, inline="always", error_model="numpy")
def _finite_inputs(inp: NDArray[np.float64], state: NDArray[np.float64], dt: float) -> bool:
    if not (math.isfinite(dt) and dt > 0.0):
        return False
    for i in range(N_IN):
        if not math.isfinite(inp[i]):
            return False
    for i in range(state.shape[0]):  # noqa: SIM110 (numba compiles loops, not generators)
        if not math.isfinite(state[i]):
            return False
    return True


@numba.njit(cache=True, error_model="numpy")
def step2(
    P: NDArray[np.float64],
    inp: NDArray[np.float64],
    state: NDArray[np.float64],
    dt: float,
    out: NDArray[np.float64],
) -> None:
    """One control step: writes ``out`` and advances ``state`` (θ̂) in place.

    Non-finite ``inp``, ``state`` or ``dt`` (or a non-finite result): zero torque, ``θ̂``
    unchanged, ``out[OUT_FAULT]`` set (``FAULT_*``)."""
    if not _finite_inputs(inp, state, dt):
        _fault(out, FAULT_NONFINITE)
        return
    l1, l2, grav = P[P_LINK1], P[P_LINK2], P[P_GRAV]
    q1, q2 = inp[IN_Q], inp[IN_Q + 1]
    w1, w2 = inp[IN_QD], inp[IN_QD + 1]
    s1, c1 = math.sin(q1), math.cos(q1)
    s12, c12 = math.sin(q1 + q2), math.cos(q1 + q2)
    sn2, cs2 = math.sin(q2), math.cos(q2)
    # Kinematics.
    x0 = l1 * c1 + l2 * c12
    x1 = l1 * s1 + l2 * s12
    j00, j01 = -l1 * s1 - l2 * s12, -l2 * s12
    j10, j11 = l1 * c1 + l2 * c12, l2 * c12
    w12 = w1 + w2
    jd00, jd01 = -l1 * c1 * w1 - l2 * c12 * w12, -l2 * c12 * w12
    jd10, jd11 = -l1 * s1 * w1 - l2 * s12 * w12, -l2 * s12 * w12
    xd0 = j00 * w1 + j01 * w2
    xd1 = j10 * w1 + j11 * w2
    dx0, dx1, z, w, kappa, y0, y1, yd0, yd1 = _task(P, inp, x0, x1, xd0, xd1)
    det_j = j00 * j11 - j01 * j10
    if det_j == 0.0:  # a kinematic singularity: q̇_r is undefined
        _fault(out, FAULT_NUMERIC)
        return
    qdr0 = (j11 * y0 - j01 * y1) / det_j
    qdr1 = (-j10 * y0 + j00 * y1) / det_j
    t0 = yd0 - (jd00 * qdr0 + jd01 * qdr1)
    t1 = yd1 - (jd10 * qdr0 + jd11 * qdr1)
    qddr0 = (j11 * t0 - j01 * t1) / det_j
    qddr1 = (-j10 * t0 + j00 * t1) / det_j
    sv0, sv1 = w1 - qdr0, w2 - qdr1
    sx0 = j00 * sv0 + j01 * sv1
    sx1 = j10 * sv0 + j11 * sv1
    # Region and interaction.
    r, region, fa0, fa1, sector, c0, c1_, fsat = _interaction(P, inp, z, sx0, sx1)
    # Regressor Y(q, q̇, q̇_r, q̈_r).
    y00 = qddr0
    y01 = qddr1
    y02 = cs2 * (2.0 * qddr0 + qddr1) - sn2 * (w2 * qdr0 + w12 * qdr1)
    y03 = grav * c1
    y04 = grav * c12
    y11 = qddr0 + qddr1
    y12 = cs2 * qddr0 + sn2 * w1 * qdr0
    th = state
    yt0 = y00 * th[0] + y01 * th[1] + y02 * th[2] + y03 * th[3] + y04 * th[4]
    yt1 = y11 * th[1] + y12 * th[2] + y04 * th[4]
    # τ = −Jᵀκδx − K_s s + Yθ̂ + JᵀC_x  (ℳ = I), + F̂(q̇_r) with the rig's friction.
    g0 = kappa * dx0
    g1 = kappa * dx1
    tau0 = -(j00 * g0 + j10 * g1) - P[P_KS1] * sv0 + yt0 + (j00 * c0 + j10 * c1_)
    tau1 = -(j01 * g0 + j11 * g1) - P[P_KS2] * sv1 + yt1 + (j01 * c0 + j11 * c1_)
    tau0, tau1 = _feed_friction(P, tau0, tau1, qdr0, qdr1)
    raw = tau0 + tau1 + qddr0 + qddr1 + kappa  # NaN or inf here would be hidden by the clip
    tau0, tau1, tsat = _clip(P, tau0, tau1)
    # θ̂ ← Proj_Ω(θ̂ − dt L Yᵀ s), no adaptation inside the dead-zone of ‖K_s s‖.
    ks0, ks1 = P[P_KS1] * sv0, P[P_KS2] * sv1
    adapt = 0.0 if ks0 * ks0 + ks1 * ks1 <= P[P_DEADZONE] * P[P_DEADZONE] else dt
    n0 = th[0] - adapt * P[P_L1] * (y00 * sv0)
    n1 = th[1] - adapt * P[P_L2] * (y01 * sv0 + y11 * sv1)
    n2 = th[2] - adapt * P[P_L3] * (y02 * sv0 + y12 * sv1)
    n3 = th[3] - adapt * P[P_L4] * (y03 * sv0)
    n4 = th[4] - adapt * P[P_L5] * (y04 * sv0 + y04 * sv1)
    if not (math.isfinite(raw) and math.isfinite(n0 + n1 + n2 + n3 + n4)):
        _fault(out, FAULT_NUMERIC)
        return
    ok, n0, n1, n2, n3, n4 = _project(P, n0, n1, n2, n3, n4)
    if ok:
        th[0], th[1], th[2], th[3], th[4] = n0, n1, n2, n3, n4
    _write_out(
        out, tau0, tau1, region, sector, kappa, w, sv0, sv1, sx0, sx1, dx0, dx1, fa0, fa1,
        tsat, fsat, qdr0, qdr1, qddr0, qddr1, x0, x1, xd0, xd1, r,
    )  # fmt: skip


@numba.njit(cache=True, error_model="numpy")
def damping2(
    P: NDArray[np.float64], inp: NDArray[np.float64], state: NDArray[np.float64], cancel: bool
) -> tuple[float, float]:
    """Safety-stop torque ``−K_s q̇ + Y(q, q̇, 0, 0) θ̂`` (damping plus model compensation),
    plus ``−Jᵀ f_h`` (capped at the force limit) when ``cancel``: the law's torque in SS-SR.

    Never non-finite: zero torque when ``q``, ``q̇`` or ``θ̂`` is not finite (nothing to damp
    with), and no cancellation when ``f_h`` is not finite."""
    if not _finite_joints(inp, state):
        return 0.0, 0.0
    l1, l2, grav = P[P_LINK1], P[P_LINK2], P[P_GRAV]
    q1, q2 = inp[IN_Q], inp[IN_Q + 1]
    s1, c1 = math.sin(q1), math.cos(q1)
    s12, c12 = math.sin(q1 + q2), math.cos(q1 + q2)
    tau0 = -P[P_KS1] * inp[IN_QD] + grav * (c1 * state[3] + c12 * state[4])
    tau1 = -P[P_KS2] * inp[IN_QD + 1] + grav * c12 * state[4]
    if cancel and math.isfinite(inp[IN_FH]) and math.isfinite(inp[IN_FH + 1]):
        f0, f1 = _cancelled(P, inp)
        tau0 += (-l1 * s1 - l2 * s12) * f0 + (l1 * c1 + l2 * c12) * f1
        tau1 += -l2 * s12 * f0 + l2 * c12 * f1
    tau0, tau1, _ = _clip(P, tau0, tau1)
    return tau0, tau1
