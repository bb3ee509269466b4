"""The law's one error: a parameter or an input out of range, naming it and its range."""

from __future__ import annotations

import math


class ParameterError(ValueError):
    """A law parameter is out of range: carries ``name``, ``value`` and the allowed range."""

    def __init__(
        self, name: str, value: object, low: float, high: float, unit: str, message: str = ""
    ) -> None:
        self.name, self.value, self.low, self.high, self.unit = name, value, low, high, unit
        unit_text = f" {unit}" if unit else ""
        super().__init__(
            message
            or f"{name} = {value!r} is outside the allowed range [{low:g}, {high:g}]{unit_text}"
        )

    @classmethod
    def nonfinite(
        cls, name: str, value: object, reason: str = "must be finite (no NaN or infinity)"
    ) -> ParameterError:
        """A NaN, an infinity or a non-number where the law needs a finite value."""
        text = repr(value)
        if len(text) > 120:
            text = text[:117] + "..."
        return cls(name, value, -math.inf, math.inf, "", f"{name} = {text} {reason}")

    @classmethod
    def choice(cls, name: str, value: object, options: tuple[str, ...]) -> ParameterError:
        """A value that must be one of ``options``."""
        allowed = " or ".join(repr(o) for o in options)
        return cls(name, value, math.nan, math.nan, "", f"{name} = {value!r} must be {allowed}")
