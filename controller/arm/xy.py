"""Cartesian XY gantry (two prismatic axes, the ArmMotus M2's layout) in SI units.

The joints are the carriages' positions (m), so the hand is ``x = S q + x0`` with the
transmission scale ``S = diag(s_x, s_y)`` (1 when the axes are calibrated in metres, as the
rig file does) and ``x0`` the hand at ``q = 0``. The x motor moves both carriages and the
handle, the y motor its carriage only: the inertia is constant, ``M = diag(m_x, m_y)``
(kg), with no Coriolis or gravity term in a horizontal plane. The dynamic parameters are
the moving masses and the viscous friction of each axis,

``θ = [m_x, m_y, b_x, b_y]`` (kg, kg, N·s/m, N·s/m),

and the regressor carries the friction on the reference velocity,
``Y θ = M q̈_r + B q̇_r`` (so the adaptive law's passivity argument holds as for the arm).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from controller.arm.model import Mat, Vec
from controller.law.projection import ParameterSet

#: Margins of the plausible set (factors on the nominal): the moving masses between half
#: and twice the nominal (a handle, the patient's forearm resting on it), the viscous
#: friction between none and three times the nominal (belts, bearings, temperature).
MASS_FACTORS = (0.5, 2.0)
FRICTION_FACTORS = (0.0, 3.0)


@dataclass(frozen=True)
class XYParams:
    """A gantry's moving masses (kg), viscous friction (N·s/m), transmission scale and
    the hand's position at ``q = 0`` (m)."""

    mass_x: float = 6.0
    mass_y: float = 2.5
    viscous_x: float = 8.0
    viscous_y: float = 5.0
    scale: tuple[float, float] = (1.0, 1.0)
    origin: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("mass_x", "mass_y"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} = {value!r} must be a finite positive number")
        for name in ("viscous_x", "viscous_y"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} = {value!r} must be finite and non-negative")
        if not all(math.isfinite(s) and s != 0.0 for s in self.scale):
            raise ValueError(f"scale = {self.scale!r} must be two finite non-zero numbers")
        if not all(math.isfinite(v) for v in self.origin):
            raise ValueError(f"origin = {self.origin!r} must be finite")

    def theta(self) -> Vec:
        return np.array([self.mass_x, self.mass_y, self.viscous_x, self.viscous_y])

    def plausible_set(self, deadzone: float = 0.0) -> ParameterSet:
        """The box of ``θ`` within ``MASS_FACTORS`` and ``FRICTION_FACTORS`` (no cone: the
        inertia is diagonal and positive on the whole box)."""
        t = self.theta()
        lo = (t[0] * MASS_FACTORS[0], t[1] * MASS_FACTORS[0])
        hi = (t[0] * MASS_FACTORS[1], t[1] * MASS_FACTORS[1])
        flo = (t[2] * FRICTION_FACTORS[0], t[3] * FRICTION_FACTORS[0])
        fhi = (t[2] * FRICTION_FACTORS[1], t[3] * FRICTION_FACTORS[1])
        return ParameterSet(
            (*map(float, lo), *map(float, flo)),
            (*map(float, hi), *map(float, fhi)),
            inertia_margin=None,
            deadzone=deadzone,
        )


class XYGantry:
    """Kinematics and dynamics of an :class:`XYParams` gantry (implements ``ArmModel``)."""

    n = 2
    m = 2
    n_params = 4

    def __init__(self, params: XYParams | None = None) -> None:
        self.params = params or XYParams()
        self._theta = self.params.theta()
        self._S = np.diag(np.asarray(self.params.scale, dtype=float))
        self._x0 = np.asarray(self.params.origin, dtype=float)

    def theta(self) -> Vec:
        return self._theta.copy()

    def fk(self, q: Vec) -> Vec:
        out: Vec = self._S @ np.asarray(q, dtype=np.float64) + self._x0
        return out

    def ik(self, x: Vec) -> Vec:
        """The joint positions that put the hand at ``x`` (m): unique for a gantry."""
        out: Vec = (np.asarray(x, dtype=np.float64) - self._x0) / np.diag(self._S)
        return out

    def jacobian(self, q: Vec) -> Mat:
        return self._S.copy()

    def jacobian_dot(self, q: Vec, qd: Vec) -> Mat:
        return np.zeros((2, 2))

    def mass(self, q: Vec) -> Mat:
        return np.diag(self._theta[0:2])

    def coriolis(self, q: Vec, qd: Vec) -> Mat:
        return np.zeros((2, 2))

    def gravity(self, q: Vec) -> Vec:
        return np.zeros(2)

    def friction(self, qd: Vec) -> Vec:
        """Viscous friction force of the axes, N."""
        out: Vec = self._theta[2:4] * np.asarray(qd, dtype=np.float64)
        return out

    def regressor(self, q: Vec, qd: Vec, qd_r: Vec, qdd_r: Vec) -> Mat:
        a, v = np.asarray(qdd_r, dtype=float), np.asarray(qd_r, dtype=float)
        return np.array([[a[0], 0.0, v[0], 0.0], [0.0, a[1], 0.0, v[1]]])

    def plausible_set(self) -> ParameterSet:
        return self.params.plausible_set()
