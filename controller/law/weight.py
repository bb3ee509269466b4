"""The weight ``w(Δx)`` of the desired trajectory and the region gate (errata §2, §5).

The printed weight is garbled; the law uses the C² blend
``w = 1 − S(u)``, ``u = (‖Δx‖² − a_r²)/(a_t² − a_r²)``, with ``S`` the quintic smoothstep:
``w = 1`` for ``‖Δx‖ ≤ a_r``, ``w = 0`` for ``‖Δx‖ ≥ a_t``. Being a function of ``z = ‖Δx‖²``,
its gradient is ``∇w = 2 (dw/dz) Δx``, smooth everywhere including ``Δx = 0``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.law.checks import MAX_SQUARE, finite_array, finite_scalar
from controller.law.params import LawParams
from controller.law.smoothstep import falling_blend


def weight_z(z: float, params: LawParams) -> tuple[float, float, float]:
    """``w``, ``dw/dz`` and ``d²w/dz²`` at ``z = ‖Δx‖²`` (1, 1/m², 1/m⁴)."""
    z = finite_scalar("z", z, MAX_SQUARE)
    c = params._derived
    return falling_blend(z, c.a_r * c.a_r, c.a_t * c.a_t)


def weight(r: ArrayLike, params: LawParams) -> float | NDArray[np.float64]:
    """``w`` at ``r = ‖Δx‖`` (m), in [0, 1]; a float for a scalar ``r``."""
    rr = finite_array("r", r)
    out = np.vectorize(lambda x: weight_z(float(x) ** 2, params)[0])(rr)
    return float(out) if np.ndim(out) == 0 else np.asarray(out, dtype=float)


def weight_gradient(dx: ArrayLike, params: LawParams) -> NDArray[np.float64]:
    """``∇w`` with respect to the hand position, 1/m, shape like ``dx = Δx``."""
    d = finite_array("dx", dx)
    _, w_z, _ = weight_z(float(d @ d), params)
    return 2.0 * w_z * d


def gate_z(z: float, params: LawParams) -> tuple[float, float]:
    """Region gate on the restoring force and its derivative at ``z = ‖Δx‖²``.

    1 up to ``a_g = a_r + 3h_t/4``, blended to exactly 0 at ``a_t``: in SS-SR the law
    commands no restoring force at all, wherever the weighted target ``x_d`` lies.
    """
    z = finite_scalar("z", z, MAX_SQUARE)
    c = params._derived
    g, dg, _ = falling_blend(z, c.a_g * c.a_g, c.a_t * c.a_t)
    return g, dg
