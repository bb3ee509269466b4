"""Manipulator models: inertia, Coriolis, gravity, kinematics, the dynamic regressor and the
rig's measured joint friction."""

from controller.arm.friction import JointFriction
from controller.arm.model import ArmModel
from controller.arm.planar2 import TwoLinkArm, TwoLinkParams

__all__ = ["ArmModel", "JointFriction", "TwoLinkArm", "TwoLinkParams"]
