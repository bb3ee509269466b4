"""The running tick's compiled part: the session plan's desired point and the law's step in
one call. From Python, two compiled calls and the array copies between them cost several
times their arithmetic (each call types its arguments); one call types them once."""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

from controller.law.fast2dof import IN_FH, IN_Q, IN_QD, IN_XS, step2
from controller.law.fastxy import step_xy
from controller.runtime.exercise import desired_packed

Vec = NDArray[np.float64]


@numba.njit(cache=True, inline="always", error_model="numpy")
def _load(inp: Vec, plan: Vec, tau: float, q: Vec, qd: Vec, f_h: Vec) -> None:
    """The reading and the plan's desired point at exercise time ``tau`` into ``inp``."""
    inp[IN_Q], inp[IN_Q + 1] = q[0], q[1]
    inp[IN_QD], inp[IN_QD + 1] = qd[0], qd[1]
    inp[IN_FH], inp[IN_FH + 1] = f_h[0], f_h[1]
    x, y, v0, v1, a0, a1 = desired_packed(plan, tau)
    inp[IN_XS], inp[IN_XS + 1], inp[IN_XS + 2], inp[IN_XS + 3] = x, y, v0, v1
    inp[IN_XS + 4], inp[IN_XS + 5] = a0, a1


@numba.njit(cache=True, error_model="numpy")
def session_step(
    law: Vec,
    inp: Vec,
    theta: Vec,
    dt: float,
    out: Vec,
    plan: Vec,
    tau: float,
    q: Vec,
    qd: Vec,
    f_h: Vec,
) -> None:
    """One step of a running session: the reading (``q`` rad, ``q̇`` rad/s, ``f_h`` N) and the
    plan's desired point at exercise time ``tau`` (s, :func:`desired_packed` of ``plan``)
    into ``inp``, then :func:`~controller.law.fast2dof.step2` of the packed law ``law``:
    writes ``out`` and advances ``theta`` (θ̂) in place, exactly as the two calls would."""
    _load(inp, plan, tau, q, qd, f_h)
    step2(law, inp, theta, dt, out)


@numba.njit(cache=True, error_model="numpy")
def session_step_xy(
    law: Vec,
    inp: Vec,
    theta: Vec,
    dt: float,
    out: Vec,
    plan: Vec,
    tau: float,
    q: Vec,
    qd: Vec,
    f_h: Vec,
) -> None:
    """:func:`session_step` on an XY gantry (``q`` m, ``q̇`` m/s):
    :func:`~controller.law.fastxy.step_xy` of the law packed by ``pack_xy``."""
    _load(inp, plan, tau, q, qd, f_h)
    step_xy(law, inp, theta, dt, out)
