"""One control step of the region-based adaptive law, general n-DOF path (numpy).

Notation (paper eq. 2–7 with the errata applied):

- ``Δx = x − x_des``, ``r = ‖Δx‖``; weight ``w(r)`` and ``∇w = 2 w_z Δx``.
- Weighted target ``x_d = w x_des + (1 − w) x_o``. The anchor ``x_o`` is where the target
  slides to (errata §5): the desired point at the instant the hand left R-DR, latched in
  :class:`LawState` until it returns (the paper's ``x_o = 0``, the robot base, pulls the arm
  towards the base). ``b = x_des − x_o``, ``A = b ∇wᵀ``.
- ``δx = x − x_d``; applied stiffness ``κ = gate(r) · k_c(‖δx‖)``.
- ``ẋ_f = w ẋ_des − A ẋ_des`` (the paper prints ``+``), so ``ẋ_d = A ẋ + ẋ_f``.
- ``ℳ = I − J⁺ A J``; the singularity guard rescales ``A`` so that ``det(I − A) ≥ ε``.
- ``q̇_r = ℳ⁻¹ J⁺ (ẋ_f − α κ δx)`` depends on ``(q, t)`` only; ``q̈_r`` is its exact time
  derivative along ``(q̇, 1)`` (chain rule, no ``q̈`` or ``ẍ``).
- ``s = q̇ − q̇_r``, ``s_x = J s``; ``J ℳ s = δẋ + α κ δx`` (the identity passivity needs).
- ``τ = −ℳᵀ Jᵀ κ δx − K_s s + Y θ̂ + Jᵀ C_x`` (eq. 2), saturated per joint;
  ``θ̂̇ = −L Yᵀ s`` (eq. 5), integrated with explicit Euler over ``dt``.

The step is pure: the state goes in and comes out, nothing is stored.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from controller.arm.model import ArmModel
from controller.law.interaction import Sector, interaction
from controller.law.params import LawParams
from controller.law.regions import Region, region_of
from controller.law.stiffness import applied_stiffness_z
from controller.law.weight import gate_z, weight_z

Vec = NDArray[np.float64]
Mat = NDArray[np.float64]


@dataclass(frozen=True)
class Desired:
    """Desired hand state at one instant: position (m), velocity (m/s), acceleration (m/s²)."""

    x: Vec
    xd: Vec
    xdd: Vec


@dataclass(frozen=True)
class LawState:
    """What the law carries from step to step: ``θ̂`` and the latched anchor ``x_o`` (m)."""

    theta_hat: Vec
    anchor: Vec | None = None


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
    anchor: Vec | None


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
    G = J @ J.T
    G_inv = np.linalg.inv(G)
    J_pinv = J.T @ G_inv
    Gd = Jd @ J.T + J @ Jd.T
    J_pinv_dot = Jd.T @ G_inv - J.T @ G_inv @ Gd @ G_inv
    return J_pinv, J_pinv_dot


def next_anchor(anchor: Vec | None, w: float, x_des: Vec) -> Vec | None:
    """Latch ``x_o = x_des`` when the hand leaves R-DR (``w < 1``); release it when back."""
    if w >= 1.0:
        return None
    return x_des.copy() if anchor is None else anchor


def reference(
    params: LawParams,
    arm: ArmModel,
    q: Vec,
    qd: Vec,
    desired: Desired,
    anchor: Vec | None,
) -> Reference:
    """Reference velocity ``q̇_r``, its derivative ``q̈_r`` and the sliding vector ``s``.

    ``anchor`` is the latched ``x_o`` (``None`` inside R-DR, where it has no effect);
    the returned ``anchor`` is the one to carry to the next step.
    """
    n = arm.n
    x = arm.fk(q)
    J = arm.jacobian(q)
    Jd = arm.jacobian_dot(q, qd)
    xd = J @ qd
    xs, xsd, xsdd = desired.x, desired.xd, desired.xdd

    dx = x - xs
    dxd = xd - xsd
    z = float(dx @ dx)
    zd = 2.0 * float(dx @ dxd)
    w, w_z, w_zz = weight_z(z, params)
    wd = w_z * zd
    grad_w = 2.0 * w_z * dx
    grad_wd = 2.0 * w_zz * zd * dx + 2.0 * w_z * dxd

    anchor = next_anchor(anchor, w, xs)
    xo = xs if anchor is None else anchor
    b = xs - xo
    bd = xsd if anchor is not None else np.zeros_like(xsd)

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

    xf_dot = w * xsd - A @ xsd
    xf_ddot = wd * xsd + w * xsdd - Ad @ xsd - A @ xsdd

    x_d = xo + w * b
    x_d_dot = wd * b + w * xsd + (1.0 - w) * (xsd - bd)  # ẋ_o = ẋ_des − ḃ
    delta_x = x - x_d
    delta_xd = xd - x_d_dot
    zeta = float(delta_x @ delta_x)
    zeta_d = 2.0 * float(delta_x @ delta_xd)
    k_c, k_c_z = applied_stiffness_z(zeta, params)
    gate, gate_z_ = gate_z(z, params)
    kappa = gate * k_c
    kappa_d = gate_z_ * zd * k_c + gate * k_c_z * zeta_d

    y = xf_dot - params.alpha * kappa * delta_x
    yd = xf_ddot - params.alpha * (kappa_d * delta_x + kappa * delta_xd)

    J_pinv, J_pinv_dot = _pinv_and_dot(J, Jd)
    M_mod = np.eye(n) - J_pinv @ A @ J
    M_mod_dot = -(J_pinv_dot @ A @ J + J_pinv @ Ad @ J + J_pinv @ A @ Jd)
    u = J_pinv @ y
    ud = J_pinv_dot @ y + J_pinv @ yd
    qd_r = np.linalg.solve(M_mod, u)
    qdd_r = np.linalg.solve(M_mod, ud - M_mod_dot @ qd_r)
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
        anchor=anchor,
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
    """
    ref = reference(params, arm, q, qd, desired, state.anchor)
    region = region_of(ref.r, params)
    f_allowed, sector = interaction(f_h, ref.s_x, ref.r, params)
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
        + Y @ state.theta_hat
        + ref.J.T @ c_x
    )
    limit = np.asarray(tau_max)
    torque_saturated = bool(np.any(np.abs(tau) > limit))
    tau = np.clip(tau, -limit, limit)
    gains = np.asarray(params.adaptation_for(arm.n_params))
    theta_next = state.theta_hat - dt * gains * (Y.T @ ref.s)
    return StepResult(
        tau=tau,
        state=replace(state, theta_hat=theta_next, anchor=ref.anchor),
        ref=ref,
        region=region,
        sector=sector if np.any(f_h) else Sector.RR,
        f_allowed=f_allowed,
        torque_saturated=torque_saturated,
        force_saturated=force_saturated,
    )


def damping_torque(params: LawParams, arm: ArmModel, q: Vec, qd: Vec, theta_hat: Vec) -> Vec:
    """The safety-stop torque ``−K_s q̇ + Y(q, q̇, 0, 0) θ̂``: damping plus model compensation."""
    k_s, tau_max = params.gains_for(arm.n)
    zero = np.zeros(arm.n)
    tau = -np.asarray(k_s) * qd + arm.regressor(q, qd, zero, zero) @ theta_hat
    limit = np.asarray(tau_max)
    return np.clip(tau, -limit, limit)
