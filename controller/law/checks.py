"""Finite-input checks of the law's public functions.

The law does not rely on its callers: a NaN or an infinity in any numeric argument raises
:class:`~controller.law.params.ParameterError` naming that argument, instead of becoming a
NaN torque (or, clipped, full torque). So does a finite number too large for the law's
arithmetic: beyond :data:`MAX_MAGNITUDE` squares and norms overflow (``weight(1e300)`` raised
``OverflowError``, ``interaction`` of a ``1e300 N`` force returned NaN).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.law.params import ParameterError

#: The largest magnitude any numeric input of the law may have. The highest power of its
#: inputs the law forms is the fourth (``α κ² ‖δx‖²`` of :func:`~controller.law.dissipation`;
#: squares in norms, ``r²`` in the weight and the stiffness): ``(1e75)⁴ = 1e300`` leaves
#: eight decades below the largest double (1.8e308) for the gains and the sums, while no
#: physical quantity of a rehabilitation robot (m, N, rad/s, kg·m²) comes near it.
MAX_MAGNITUDE = 1e75
#: The bound on a squared input (``z = ‖Δx‖²``), which the law derives from its inputs.
MAX_SQUARE = MAX_MAGNITUDE * MAX_MAGNITUDE
_TOO_LARGE = f"is too large: its magnitude must be at most {MAX_MAGNITUDE:g}"


def finite_scalar(name: str, value: object, limit: float = MAX_MAGNITUDE) -> float:
    """``value`` as a float; ``ParameterError`` naming ``name`` if it is not a finite real of
    magnitude at most ``limit`` (:data:`MAX_MAGNITUDE`; a square such as ``z = r²`` may
    reach ``MAX_SQUARE``)."""
    if isinstance(value, bool):
        raise ParameterError.nonfinite(name, value, "must be a finite real number")
    try:
        number = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ParameterError.nonfinite(name, value, "must be a finite real number") from None
    if not math.isfinite(number):
        raise ParameterError.nonfinite(name, value)
    if abs(number) > limit:
        raise ParameterError.nonfinite(
            name, value, f"is too large: its magnitude must be at most {limit:g}"
        )
    return number


def finite_array(name: str, value: ArrayLike) -> NDArray[np.float64]:
    """``value`` as a float64 array; ``ParameterError`` naming ``name`` if any entry is NaN,
    infinite or larger in magnitude than :data:`MAX_MAGNITUDE` (or the value is not numeric)."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ParameterError.nonfinite(name, value, "must be an array of real numbers") from None
    if not np.isfinite(arr).all():
        raise ParameterError.nonfinite(name, value)
    if arr.size and float(np.max(np.abs(arr))) > MAX_MAGNITUDE:
        raise ParameterError.nonfinite(name, value, _TOO_LARGE)
    return arr
