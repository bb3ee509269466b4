"""A fading torque difference (configuration changes, stops, the emergency stop's release):
the quintic smoothstep and the record of one fade, in ticks."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

#: Peak slope of the quintic smoothstep ``6u⁵ − 15u⁴ + 10u³`` (at ``u = 1/2``).
SMOOTHSTEP_SLOPE = 15.0 / 8.0


@dataclass
class Blend:
    """A fading difference: the applied torque is the source's plus ``(1 − S(u))·offset``
    (N·m), ``u = (tick − start_tick) / ticks``."""

    offset: NDArray[np.float64]
    start_tick: int
    ticks: int


def smoothstep(u: float) -> float:
    """``S(u) = 6u⁵ − 15u⁴ + 10u³`` for ``u`` in [0, 1]: 0 → 1 with zero slope and
    curvature at both ends."""
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))
