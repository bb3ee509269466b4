"""One control step of the region-based adaptive law, general n-DOF path (numpy).

Notation (paper eq. 2–7 with the errata applied):

- ``Δx = x − x_des``, ``r = ‖Δx‖``; weight ``w(r)`` and ``∇w = 2 w_z Δx``.
- Weighted target ``x_d`` (errata §5), by ``params.target``:

  ``clock`` (the product). The target is the desired point itself, ``x_d = x_des(τ)``,
  read at the exercise time ``τ`` whose clock runs at ``τ̇ = w``: the target slows down
  across TS-SR and halts in SS-SR. Its velocity is ``ẋ_d = w x_des'(τ)``, exactly the
  paper's ``ẋ_f = w ẋ_des`` with ``A = 0`` and ``ℳ = I``: no singularity, nothing slides
  towards the robot base. The caller advances ``τ`` by ``w·dt`` (:attr:`Reference.rate`).

  ``paper`` (comparison only). The printed ``x_d = w x_des + (1 − w) x_o`` with
  ``x_o = 0``, ``b = x_des − x_o``, ``A = b ∇wᵀ``, ``ẋ_f = w ẋ_des − A ẋ_des`` (the paper
  prints ``+``), ``ℳ = I − J⁺ A J`` with the singularity guard that rescales ``A`` so that
  ``det(I − A) ≥ ε``; the exercise clock runs at rate 1.

- ``δx = x − x_d``; applied stiffness ``κ = gate(r) · k_c(‖δx‖)``.
- ``q̇_r = ℳ⁻¹ J⁺ (ẋ_f − α κ δx)`` depends on ``(q, t)`` only; ``q̈_r`` is its exact time
  derivative along ``(q̇, 1)`` (chain rule, no ``q̈`` or ``ẍ``).
- ``s = q̇ − q̇_r``, ``s_x = J s``; ``J ℳ s = δẋ + α κ δx`` (the identity passivity needs).
- ``τ = −ℳᵀ Jᵀ κ δx − K_s s + Y θ̂ + F̂(q̇_r) + Jᵀ C_x`` (eq. 2 and, when the rig's
  friction ``F̂`` is given, its feed-forward at the reference velocity), saturated per joint;
  ``θ̂̇ = −L Yᵀ s`` (eq. 5), integrated with explicit Euler over ``dt`` and projected onto
  the plausible set ``Ω`` of :mod:`controller.law.projection` (no adaptation inside its
  dead-zone of ``‖K_s s‖``).

The step is pure: the state goes in and comes out, nothing is stored.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from controller.arm.friction import JointFriction
from controller.arm.model import ArmModel
from controller.law.checks import finite_array, finite_scalar
from controller.law.interaction import Sector, interaction_unchecked
from controller.law.params import LawParams, ParameterError
from controller.law.projection import ParameterSet
from controller.law.regions import Region, region_of
from controller.law.stiffness import applied_stiffness_z
from controller.law.weight import gate_z, weight_z

Vec = NDArray[np.float64]
Mat = NDArray[np.float64]


@dataclass(frozen=True)
class Desired:
    """The exercise at the exercise time ``τ``: position (m) and its first and second
    derivatives with respect to ``τ`` (m/s, m/s²)."""

    x: Vec
    xd: Vec
    xdd: Vec


@dataclass(frozen=True)
class LawState:
    """What the law carries from step to step: the parameter estimate ``θ̂``."""

    theta_hat: Vec


@dataclass(frozen=True)
class Reference:
    """Everything the law derives from ``(q, q̇, t)`` before the torque."""

    x: Vec
    xd: Vec
    J: Mat
    dx: Vec
    r: float
    w: float
    grad_w: Vec
    A: Mat
    x_d: Vec
    delta_x: Vec
    delta_xd: Vec
    kappa: float
    xf_dot: Vec
    M_mod: Mat
    qd_r: Vec
    qdd_r: Vec
    s: Vec
    s_x: Vec
    guard: bool
    rate: float


@dataclass(frozen=True)
class StepResult:
    """Commanded torque (N·m), the next state and what a monitor needs to see."""

    tau: Vec
    state: LawState
    ref: Reference
    region: Region
    sector: Sector
    f_allowed: Vec
    torque_saturated: bool
    force_saturated: bool


def _pinv_and_dot(J: Mat, Jd: Mat) -> tuple[Mat, Mat]:
    """Right pseudo-inverse ``J⁺ = Jᵀ(JJᵀ)⁻¹`` (full row rank) and its time derivative."""
    G_inv = np.linalg.inv(J @ J.T)
    J_pinv = J.T @ G_inv
    Gd = Jd @ J.T + J @ Jd.T
    return J_pinv, Jd.T @ G_inv - J.T @ G_inv @ Gd @ G_inv


def _finite_desired(desired: Desired) -> Desired:
    return Desired(
        finite_array("desired.x", desired.x),
        finite_array("desired.xd", desired.xd),
        finite_array("desired.xdd", desired.xdd),
    )


def reference(params: LawParams, arm: ArmModel, q: Vec, qd: Vec, desired: Desired) -> Reference:
    """Reference velocity ``q̇_r``, its derivative ``q̈_r`` and the sliding vector ``s``.

    Raises ``ParameterError`` naming the argument when ``q``, ``qd`` or ``desired`` holds a
    NaN or an infinity, or when ``q`` is a kinematic singularity."""
    q = finite_array("q", q)
    qd = finite_array("qd", qd)
    desired = _finite_desired(desired)
    try:
        return _reference(params, arm, q, qd, desired)
    except np.linalg.LinAlgError:
        raise ParameterError.nonfinite(
            "q", q, "is a kinematic singularity: the law is undefined there"
        ) from None


def _reference(params: LawParams, arm: ArmModel, q: Vec, qd: Vec, desired: Desired) -> Reference:
    n, m = arm.n, arm.m
    x = arm.fk(q)
    J = arm.jacobian(q)
    Jd = arm.jacobian_dot(q, qd)
    xd = J @ qd
    xs, xt, xtt = desired.x, desired.xd, desired.xdd

    dx = x - xs
    z = float(dx @ dx)
    w, w_z, w_zz = weight_z(z, params)
    guard = False
    if params.target == "clock":
        rate = w
        x_d_dot = w * xt
        dxd = xd - x_d_dot
        zd = 2.0 * float(dx @ dxd)
        wd = w_z * zd
        x_d_ddot = wd * xt + w * w * xtt
        A = np.zeros((m, m))
        Ad = np.zeros((m, m))
        grad_w = 2.0 * w_z * dx
        x_d, delta_x, delta_xd = xs, dx, dxd
        xf_dot, xf_ddot = x_d_dot, x_d_ddot
    else:
        rate = 1.0
        dxd = xd - xt
        zd = 2.0 * float(dx @ dxd)
        wd = w_z * zd
        grad_w = 2.0 * w_z * dx
        grad_wd = 2.0 * w_zz * zd * dx + 2.0 * w_z * dxd
        b, bd = xs, xt  # x_o = 0, the robot base
        beta_s = float(grad_w @ b)
        beta_sd = float(grad_wd @ b + grad_w @ bd)
        eps = params.guard_margin
        guard = 1.0 - beta_s < eps
        if guard:
            scale, scale_d = (1.0 - eps) / beta_s, -(1.0 - eps) * beta_sd / beta_s**2
        else:
            scale, scale_d = 1.0, 0.0
        A = scale * np.outer(b, grad_w)
        Ad = scale_d * np.outer(b, grad_w) + scale * (np.outer(bd, grad_w) + np.outer(b, grad_wd))
        xf_dot = w * xt - A @ xt
        xf_ddot = wd * xt + w * xtt - Ad @ xt - A @ xtt
        x_d = w * xs
        delta_x = x - x_d
        delta_xd = xd - (wd * xs + w * xt)

    zeta = float(delta_x @ delta_x)
    zeta_d = 2.0 * float(delta_x @ delta_xd)
    k_c, k_c_z = applied_stiffness_z(zeta, params)
    gate, gate_dz = gate_z(z, params)
    kappa = gate * k_c
    kappa_d = gate_dz * zd * k_c + gate * k_c_z * zeta_d

    y = xf_dot - params.alpha * kappa * delta_x
    yd = xf_ddot - params.alpha * (kappa_d * delta_x + kappa * delta_xd)

    J_pinv, J_pinv_dot = _pinv_and_dot(J, Jd)
    M_mod = np.eye(n) - J_pinv @ A @ J
    M_mod_dot = -(J_pinv_dot @ A @ J + J_pinv @ Ad @ J + J_pinv @ A @ Jd)
    u = J_pinv @ y
    ud = J_pinv_dot @ y + J_pinv @ yd
    qd_r = np.asarray(np.linalg.solve(M_mod, u), dtype=np.float64)
    qdd_r = np.asarray(np.linalg.solve(M_mod, ud - M_mod_dot @ qd_r), dtype=np.float64)
    s = qd - qd_r
    return Reference(
        x=x,
        xd=xd,
        J=J,
        dx=dx,
        r=float(np.sqrt(z)),
        w=w,
        grad_w=grad_w,
        A=A,
        x_d=x_d,
        delta_x=delta_x,
        delta_xd=delta_xd,
        kappa=kappa,
        xf_dot=xf_dot,
        M_mod=M_mod,
        qd_r=qd_r,
        qdd_r=qdd_r,
        s=s,
        s_x=J @ s,
        guard=guard,
        rate=rate,
    )


def control_step(
    params: LawParams,
    arm: ArmModel,
    q: Vec,
    qd: Vec,
    f_h: Vec,
    desired: Desired,
    state: LawState,
    dt: float,
    parameter_set: ParameterSet | None = None,
    friction: JointFriction | None = None,
) -> StepResult:
    """Torque for one control period and the state for the next.

    Parameters
    ----------
    params : LawParams
    arm : ArmModel
        The controller's model (kinematics exact, dynamics through ``θ̂``).
    q, qd : (n,) arrays
        Measured joint angles (rad) and velocities (rad/s).
    f_h : (m,) array
        Measured human force at the handle, N.
    desired : Desired
    state : LawState
    dt : float
        Control period, s (integrates ``θ̂``).
    parameter_set : ParameterSet, optional
        Where ``θ̂`` is projected; default ``arm.plausible_set()``.
    friction : JointFriction, optional
        The rig's measured joint friction, fed forward at ``q̇_r``; default none.

    Raises ``ParameterError`` naming the argument for a NaN or an infinity in any input
    (``q``, ``qd``, ``f_h``, ``desired.*``, ``state.theta_hat``, ``dt``), a ``dt`` that is
    not positive, or a ``q`` at a kinematic singularity: it never returns a NaN torque.
    """
    q = finite_array("q", q)
    qd = finite_array("qd", qd)
    f_h = finite_array("f_h", f_h)
    theta_hat = finite_array("state.theta_hat", state.theta_hat)
    dt = finite_scalar("dt", dt)
    if dt <= 0.0:
        raise ParameterError.nonfinite("dt", dt, "must be a positive period in seconds")
    desired = _finite_desired(desired)
    try:
        ref = _reference(params, arm, q, qd, desired)
    except np.linalg.LinAlgError:
        raise ParameterError.nonfinite(
            "q", q, "is a kinematic singularity: the law is undefined there"
        ) from None
    region = region_of(ref.r, params)
    f_allowed, sector = interaction_unchecked(f_h, ref.s_x, ref.r, params)
    c_x = f_allowed - f_h
    c_norm = float(np.linalg.norm(c_x))
    force_saturated = c_norm > params.force_limit
    if force_saturated:
        c_x = c_x * (params.force_limit / c_norm)
    k_s, tau_max = params.gains_for(arm.n)
    Y = arm.regressor(q, qd, ref.qd_r, ref.qdd_r)
    tau = (
        -ref.M_mod.T @ (ref.J.T @ (ref.kappa * ref.delta_x))
        - np.asarray(k_s) * ref.s
        + Y @ theta_hat
        + ref.J.T @ c_x
    )
    if friction is not None:
        tau = tau + friction.torque(ref.qd_r)
    finite_torque = bool(np.all(np.isfinite(tau)))
    limit = np.asarray(tau_max)
    torque_saturated = bool(np.any(np.abs(tau) > limit))
    tau = np.clip(tau, -limit, limit)
    gains = np.asarray(params.adaptation_for(arm.n_params))
    pset = parameter_set if parameter_set is not None else arm.plausible_set()
    adapt = 0.0 if float(np.linalg.norm(np.asarray(k_s) * ref.s)) <= pset.deadzone else dt
    theta_next = theta_hat - adapt * gains * (Y.T @ ref.s)
    if np.all(np.isfinite(theta_next)):
        theta_next = pset.project_unchecked(theta_hat, theta_next, gains)
    if not (finite_torque and np.all(np.isfinite(theta_next))):
        raise ParameterError.nonfinite(
            "q", q, "gives a non-finite torque (kinematic singularity or overflow)"
        )
    return StepResult(
        tau=tau,
        state=replace(state, theta_hat=theta_next),
        ref=ref,
        region=region,
        sector=sector if np.any(f_h) else Sector.RR,
        f_allowed=f_allowed,
        torque_saturated=torque_saturated,
        force_saturated=force_saturated,
    )


def damping_torque(params: LawParams, arm: ArmModel, q: Vec, qd: Vec, theta_hat: Vec) -> Vec:
    """The safety-stop torque ``−K_s q̇ + Y(q, q̇, 0, 0) θ̂``: damping plus model compensation.

    Raises ``ParameterError`` naming the argument for a NaN or an infinity."""
    q = finite_array("q", q)
    qd = finite_array("qd", qd)
    theta_hat = finite_array("theta_hat", theta_hat)
    k_s, tau_max = params.gains_for(arm.n)
    zero = np.zeros(arm.n)
    tau = -np.asarray(k_s) * qd + arm.regressor(q, qd, zero, zero) @ theta_hat
    limit = np.asarray(tau_max)
    return np.clip(tau, -limit, limit)
