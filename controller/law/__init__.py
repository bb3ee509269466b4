"""The paper's region-based law as pure functions: numpy and math only, no I/O.

Public API::

    from controller.law import LawParams, radii, stiffness, weight, region_of, interaction
"""

from controller.law.interaction import Sector, interaction, mu_s, mu_x
from controller.law.lyapunov import dissipation, lyapunov
from controller.law.params import BOUNDS, LawParams, ParameterError
from controller.law.regions import (
    IDLE_COLOUR,
    REGION_COLOURS,
    REGION_NAMES,
    Radii,
    Region,
    radii,
    region_of,
    restoring_part,
)
from controller.law.step import (
    Desired,
    LawState,
    Reference,
    StepResult,
    control_step,
    damping_torque,
    reference,
)
from controller.law.stiffness import applied_stiffness, paper_potential, potential, stiffness
from controller.law.weight import weight, weight_gradient

__all__ = [
    "BOUNDS",
    "IDLE_COLOUR",
    "REGION_COLOURS",
    "REGION_NAMES",
    "Desired",
    "LawParams",
    "LawState",
    "ParameterError",
    "Radii",
    "Reference",
    "Region",
    "Sector",
    "StepResult",
    "applied_stiffness",
    "control_step",
    "damping_torque",
    "dissipation",
    "interaction",
    "lyapunov",
    "mu_s",
    "mu_x",
    "paper_potential",
    "potential",
    "radii",
    "reference",
    "region_of",
    "restoring_part",
    "stiffness",
    "weight",
    "weight_gradient",
]
