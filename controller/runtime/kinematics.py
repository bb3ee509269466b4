"""What the runtime needs of a rig's kinematics, one class per kind the product drives: a
planar 2-link arm (:class:`TwoLink`) or a Cartesian XY gantry (:class:`Gantry`).

Each gives the compiled law of its kind (step, stop damping, the running tick's one call),
packs the law for it, closes the hand's position, velocity and Jacobian in plain floats
(the idle and stop ticks' hot path), the mass the loop's stability check and a stop's
braking bound, the exercise check against its workspace and what its status says of it.
:func:`kinematics_of` picks the kind from the rig's nominal model (``rig.arm``).
"""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from controller.arm.friction import JointFriction
from controller.arm.planar2 import TwoLinkArm, TwoLinkParams
from controller.arm.xy import XYGantry, XYParams
from controller.law import LawParams
from controller.law.fast2dof import damping2, pack, step2
from controller.law.fastxy import damping_xy, pack_xy, step_xy
from controller.paths.trajectories import Trajectory
from controller.protocol.messages import Exercise
from controller.runtime.exercise import check_exercise
from controller.runtime.session_step import session_step, session_step_xy

Vec = NDArray[np.float64]
#: The hand in plain floats: ``(x0, x1)`` m, ``(v0, v1)`` m/s, ``J`` row-major.
Hand = tuple[float, float, float, float, tuple[float, float, float, float]]
Box = tuple[float, float, float, float]


class TwoLink:
    """A planar 2-link arm of nominal ``params`` (base at the origin)."""

    name: Literal["two-link", "xy"] = "two-link"
    step = staticmethod(step2)
    damping = staticmethod(damping2)
    session_step = staticmethod(session_step)
    brake_mass: tuple[float, float, float] | None = None

    def __init__(self, params: TwoLinkParams) -> None:
        self.params = params
        self.model = TwoLinkArm(params)
        t1, t2, t3 = self.model.theta()[0:3].tolist()
        self.loop_mass: tuple[float, ...] = (t1, t2, t3)  # the mass terms, kg·m²
        self.brake_theta: tuple[float, float, float] | None = (t1, t2, t3)
        self._links = (float(params.l1), float(params.l2))  # m

    def pack(self, params: LawParams, deadzone: float, friction: JointFriction | None) -> Vec:
        """The compiled step's parameters: the plausible set with the adaptation's
        dead-zone (N·m; N on a gantry), the rig's friction fed forward."""
        arm = self.params
        return pack(params, arm, arm.plausible_set(deadzone=deadzone), friction=friction)

    def hand(self, q0: float, q1: float, w0: float, w1: float) -> Hand:
        """The hand's position, velocity and Jacobian at joints ``q`` and rates ``w``."""
        l1, l2 = self._links
        s1, c1 = math.sin(q0), math.cos(q0)
        s12, c12 = math.sin(q0 + q1), math.cos(q0 + q1)
        jac = (-l1 * s1 - l2 * s12, -l2 * s12, l1 * c1 + l2 * c12, l2 * c12)
        x0, x1 = l1 * c1 + l2 * c12, l1 * s1 + l2 * s12
        return x0, x1, jac[0] * w0 + jac[1] * w1, jac[2] * w0 + jac[3] * w1, jac

    def check(self, exercise: Exercise, a_t: float, speed_limit: float) -> Trajectory:
        """:func:`check_exercise` against this rig's workspace."""
        l1, l2 = self._links
        return check_exercise(exercise, l1=l1, l2=l2, a_t=a_t, speed_limit=speed_limit)

    def status(self) -> dict[str, Any]:
        """The Status fields that describe the rig's geometry."""
        return {"arm": self._links}

    def live_arm(self) -> tuple[float, float]:
        """The live state's ``arm`` pair (link lengths, m)."""
        return self._links


class Gantry:
    """A Cartesian XY gantry of nominal ``params`` whose hand reaches ``workspace``
    (``(x_lo, x_hi, y_lo, y_hi)`` m); joints in m, commands in N."""

    name: Literal["two-link", "xy"] = "xy"
    step = staticmethod(step_xy)
    damping = staticmethod(damping_xy)
    session_step = staticmethod(session_step_xy)

    def __init__(self, params: XYParams, workspace: Box) -> None:
        self.params = params
        self.model = XYGantry(params)
        self.workspace: Box = (
            float(workspace[0]),
            float(workspace[1]),
            float(workspace[2]),
            float(workspace[3]),
        )
        m_x, m_y = float(params.mass_x), float(params.mass_y)
        self.loop_mass: tuple[float, ...] = (m_x, m_y)  # kg, constant and diagonal
        self.brake_theta: tuple[float, float, float] | None = None
        self.brake_mass: tuple[float, float, float] | None = (m_x, 0.0, m_y)
        self._s = (float(params.scale[0]), float(params.scale[1]))
        self._x0 = (float(params.origin[0]), float(params.origin[1]))

    def pack(self, params: LawParams, deadzone: float, friction: JointFriction | None) -> Vec:
        arm = self.params
        return pack_xy(params, arm, arm.plausible_set(deadzone=deadzone), friction=friction)

    def hand(self, q0: float, q1: float, w0: float, w1: float) -> Hand:
        sx, sy = self._s
        return sx * q0 + self._x0[0], sy * q1 + self._x0[1], sx * w0, sy * w1, (sx, 0.0, 0.0, sy)

    def check(self, exercise: Exercise, a_t: float, speed_limit: float) -> Trajectory:
        return check_exercise(exercise, a_t=a_t, speed_limit=speed_limit, workspace=self.workspace)

    def status(self) -> dict[str, Any]:
        return {"kinematics": "xy", "workspace": self.workspace}

    def live_arm(self) -> tuple[float, float]:
        return (0.0, 0.0)  # a gantry has no links; its reach is in the status


#: What the runtime drives; each kind has the same members: ``name``, ``model`` (its
#: ``ArmModel``), the compiled ``step``, ``damping`` and ``session_step``, ``loop_mass`` (for
#: :func:`~controller.law.loop.check_loop`), ``brake_theta`` / ``brake_mass`` (the braking
#: bound's mass: an arm's mass terms or a constant matrix), ``pack``, ``hand``, ``check``,
#: ``status`` (the Status fields of its geometry) and ``live_arm``.
Kinematics = TwoLink | Gantry


def kinematics_of(rig: Any) -> Kinematics:
    """The kinematics of ``rig`` (a :class:`~controller.runtime.rig.Rig`): a gantry when its
    ``arm`` is an :class:`XYParams` (its ``workspace`` then required), else a 2-link arm."""
    arm = rig.arm
    if isinstance(arm, XYParams):
        workspace = getattr(rig, "workspace", None)
        if workspace is None:
            raise ValueError("an xy rig must state its workspace (x_lo, x_hi, y_lo, y_hi), m")
        return Gantry(arm, workspace)
    return TwoLink(arm)
