"""Clinically sized parameter sets (errata §1: the paper's radii do not fit a real rig).

The paper's ``a = 30 m⁻²`` puts the edge of R-DR half a metre from the path, more than
half the reach of a 0.8 m two-link rig. With ``a = 1000 m⁻²`` the restoring band is about
5 cm wide and the stop radius sits 8–13 cm from the path; ``k1`` is chosen per stage so the
peak restoring force stays near 30 N, well under the 80 N force limit.
"""

from __future__ import annotations

from dataclasses import dataclass

from controller.law.params import LawParams

#: Law parameters of the simulator's scenarios (``a_h`` is set per scenario).
SIM_DEFAULT = LawParams(a_h=0.0, a=1000.0, k1=6000.0, p=1e-3, h_t=0.01)


@dataclass(frozen=True)
class StagePreset:
    """A recovery stage: its name, what it means for the patient, and its parameters."""

    code: str
    name: str
    description: str
    params: LawParams


STAGE_PRESETS: tuple[StagePreset, ...] = (
    StagePreset(
        "S1",
        "Robot-dominant",
        "No free band: the robot guides every movement.",
        LawParams(a_h=0.0, a=1000.0, k1=6000.0),
    ),
    StagePreset(
        "S2",
        "Assisted",
        "A 1 cm free band; firm guidance just outside it.",
        LawParams(a_h=0.01, a=1000.0, k1=5000.0),
    ),
    StagePreset(
        "S3",
        "Guided",
        "2 cm of free motion around the path.",
        LawParams(a_h=0.02, a=1000.0, k1=4000.0),
    ),
    StagePreset(
        "S4",
        "Supervised",
        "3.5 cm of free motion; gentler restoring band.",
        LawParams(a_h=0.035, a=1000.0, k1=3000.0),
    ),
    StagePreset(
        "S5",
        "Nearly free",
        "5 cm of free motion; the robot steps in only when needed.",
        LawParams(a_h=0.05, a=1000.0, k1=2500.0),
    ),
)
