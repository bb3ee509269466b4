"""Manipulator models: inertia, Coriolis, gravity, kinematics and the dynamic regressor."""

from controller.arm.model import ArmModel
from controller.arm.planar2 import TwoLinkArm, TwoLinkParams

__all__ = ["ArmModel", "TwoLinkArm", "TwoLinkParams"]
