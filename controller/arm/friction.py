"""Joint friction as a rig engineer measures it: viscous plus (smoothed) Coulomb, per joint.

``F_j(v) = F_v,j · v + F_c,j · tanh(v / v_eps)`` (N·m at a joint speed ``v`` in rad/s). The
law can feed this model forward at the *reference* velocity ``q̇_r`` (``control_step``,
``fast2dof.pack(..., friction=…)``): each ``F_j`` increases with ``v``, so the part the
model leaves, ``F(q̇) − F(q̇_r)``, dissipates along the sliding vector
(``sᵀ(F(q̇) − F(q̇_r)) ≥ 0`` with ``s = q̇ − q̇_r``) and adds nothing the adaptation has to
absorb. ``docs/control-law.md`` (adaptation) says why the law needs it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray


@dataclass(frozen=True)
class JointFriction:
    """Measured joint friction of a rig.

    Parameters
    ----------
    viscous : tuple of float
        ``F_v`` per joint, N·m·s/rad, >= 0.
    coulomb : tuple of float
        ``F_c`` per joint, N·m, >= 0.
    v_eps : float
        Joint speed of the ``tanh`` smoothing of the Coulomb term, rad/s, > 0 (the
        compensation stays smooth through a velocity reversal).
    """

    viscous: tuple[float, ...]
    coulomb: tuple[float, ...]
    v_eps: float = 0.01

    def __post_init__(self) -> None:
        viscous = tuple(float(v) for v in self.viscous)
        coulomb = tuple(float(v) for v in self.coulomb)
        if len(viscous) != len(coulomb) or not viscous:
            raise ValueError(
                f"viscous {viscous!r} and coulomb {coulomb!r} must have one entry per joint"
            )
        for name, values in (("viscous", viscous), ("coulomb", coulomb)):
            if not all(math.isfinite(v) and 0.0 <= v <= 100.0 for v in values):
                raise ValueError(f"{name} = {values!r} must be finite numbers in [0, 100]")
        if not (math.isfinite(self.v_eps) and 1e-6 <= self.v_eps <= 10.0):
            raise ValueError(f"v_eps = {self.v_eps!r} rad/s must lie in [1e-6, 10]")
        object.__setattr__(self, "viscous", viscous)
        object.__setattr__(self, "coulomb", coulomb)
        object.__setattr__(self, "v_eps", float(self.v_eps))

    @property
    def n(self) -> int:
        """Number of joints."""
        return len(self.viscous)

    def torque(self, qd: ArrayLike) -> NDArray[np.float64]:
        """``F(q̇)`` per joint, N·m, at the joint velocity ``qd`` (rad/s)."""
        v = np.asarray(qd, dtype=np.float64)
        out = np.asarray(self.viscous) * v + np.asarray(self.coulomb) * np.tanh(v / self.v_eps)
        return np.asarray(out, dtype=np.float64)

    def scaled(self, factor: float) -> JointFriction:
        """The same friction times ``factor`` (a mis-measured model, for robustness tests)."""
        return JointFriction(
            tuple(v * factor for v in self.viscous),
            tuple(v * factor for v in self.coulomb),
            self.v_eps,
        )
