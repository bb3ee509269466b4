"""The regions around the desired path and their radii (paper §III-A, errata §1)."""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from controller.law.checks import finite_scalar
from controller.law.params import LawParams


class Region(StrEnum):
    """Where the hand is, by ``r = ‖Δx‖ = ‖x − x_des‖``."""

    HDR = "H-DR"
    RDR = "R-DR"
    TSSR = "TS-SR"
    SSSR = "SS-SR"

    @property
    def code(self) -> int:
        """Compact integer used in telemetry: 0 H-DR, 1 R-DR, 2 TS-SR, 3 SS-SR."""
        return _REGION_ORDER.index(self)

    @classmethod
    def from_code(cls, code: int) -> Region:
        return _REGION_ORDER[code]


_REGION_ORDER = (Region.HDR, Region.RDR, Region.TSSR, Region.SSSR)

#: The regions' names by telemetry code 0…3: the one list the simulator's plots, the server's
#: metrics, the 3D view and (generated, ``web/src/api/constants.ts``) the dashboard read.
REGION_NAMES: tuple[str, ...] = tuple(str(r) for r in _REGION_ORDER)
#: How every view draws the regions, by code (sRGB hex): H-DR green, R-DR amber, TS-SR red,
#: SS-SR dark red (both safety-stop regions red, the holding one darker). Data, not I/O: the
#: simulator's plots, the 3D view and the dashboard (generated) take them from here.
REGION_COLOURS: tuple[str, ...] = ("#2e9d5b", "#e0a100", "#d1343b", "#8f1d22")
#: A hand in no region (idle, no session), sRGB hex.
IDLE_COLOUR = "#6b7280"


@dataclass(frozen=True)
class Radii:
    """Region radii (m): H-DR ``a_h``, peak of ``k_p`` ``a_i``, R-DR ``a_r``, TS-SR ``a_t``."""

    a_h: float
    a_i: float
    a_r: float
    a_t: float

    def as_dict(self) -> dict[str, float]:
        return {"a_h": self.a_h, "a_i": self.a_i, "a_r": self.a_r, "a_t": self.a_t}


def radii(params: LawParams) -> Radii:
    """Radii of ``params`` in its ``a_r_reading``.

    ``a_i = sqrt(a_h² + ln 3 / a)`` exactly (``v = 1/3`` maximises ``(1 − v)² v``);
    ``a_r = sqrt(a_h² + ln(1/p)/a)`` (paper) or with the exact root of ``v(1 − v)² = p``;
    ``a_t = a_r + h_t``.
    """
    c = params._derived
    return Radii(a_h=c.a_h, a_i=c.a_i, a_r=c.a_r, a_t=c.a_t)


def region_of(r: float, params: LawParams) -> Region:
    """Region of a hand at distance ``r = ‖Δx‖`` (m) from the desired point.

    Boundaries belong to the inner region: ``r ≤ a_h`` H-DR, ``r ≤ a_r`` R-DR,
    ``r < a_t`` TS-SR, otherwise SS-SR (where the weight ``w`` is exactly 0).
    """
    r = finite_scalar("r", r)
    c = params._derived
    if r <= c.a_h:
        return Region.HDR
    if r <= c.a_r:
        return Region.RDR
    if r < c.a_t:
        return Region.TSSR
    return Region.SSSR


def restoring_part(r: float, params: LawParams) -> str | None:
    """``"IR-DR"`` where ``k_p`` increases (``a_h < r ≤ a_i``), ``"DR-DR"`` where it decreases
    (``a_i < r ≤ a_r``), ``None`` outside R-DR."""
    r = finite_scalar("r", r)
    c = params._derived
    if c.a_h < r <= c.a_i:
        return "IR-DR"
    if c.a_i < r <= c.a_r:
        return "DR-DR"
    return None
