"""A session's stored law parameters as :class:`~controller.law.LawParams` (a simulator run
as telemetry samples is :func:`controller.sim.telemetry.samples_from_sim`)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from controller.law import LawParams

__all__ = ["law_params"]

_TUPLE_FIELDS = ("K_s", "L", "torque_limit")


def law_params(params: Mapping[str, Any]) -> LawParams:
    """The :class:`LawParams` of a session's stored ``params`` (JSON lists back to tuples,
    unknown keys such as ``_derived`` left out); :class:`~controller.law.ParameterError`
    for a value out of bounds."""
    known: dict[str, Any] = {
        k: v for k, v in params.items() if k in LawParams.__dataclass_fields__ and k != "_derived"
    }
    for key in _TUPLE_FIELDS:
        if isinstance(known.get(key), list):
            known[key] = tuple(known[key])
    return LawParams(**known)
