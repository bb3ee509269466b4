"""Parameter validation: wrong values name the parameter, the value and the range."""

from __future__ import annotations

import math
from typing import Any

import pytest

from controller.law import LawParams, ParameterError


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("a_h", -0.01),
        ("a_h", 0.31),
        ("a", 0.5),
        ("k1", 5.0),
        ("p", 0.2),
        ("p", 0.0),
        ("h_t", 0.001),
        ("beta", math.radians(81.0)),
        ("w_s", 0.0),
        ("a_h", math.nan),
        ("k1", math.inf),
        ("a", "30"),
        ("K_s", (10.0, -1.0)),
        ("torque_limit", ()),
    ],
)
def test_bad_value_names_parameter_value_and_range(field: str, value: object) -> None:
    with pytest.raises(ParameterError) as info:
        kwargs: dict[str, Any] = {field: value}
        LawParams(**kwargs)
    message = str(info.value)
    assert field in message
    assert "allowed range" in message or "must be a number" in message
    assert info.value.name == field


@pytest.mark.parametrize(
    "kwargs",
    [
        {"a_h": 0.0, "a": 10.0, "k1": 100.0, "p": 1e-4, "h_t": 0.005, "beta": 0.0, "w_s": 0.002},
        {
            "a_h": 0.3,
            "a": 200.0,
            "k1": 3000.0,
            "p": 1e-2,
            "h_t": 0.05,
            "beta": math.radians(80),
            "w_s": 0.05,
        },
    ],
)
def test_documented_ranges_are_accepted(kwargs: dict[str, Any]) -> None:
    params = LawParams(**kwargs)
    for key, value in kwargs.items():
        assert getattr(params, key) == pytest.approx(value)


def test_high_stiffness_is_accepted_and_capped_at_run_time() -> None:
    # k1 = 3000 N/m with a = 30 1/m² gives a peak restoring force above 80 N: accepted,
    # the law saturates it (the cap interval exists).
    params = LawParams(k1=3000.0, a=30.0, force_limit=80.0)
    assert params._derived.cap is not None


def test_replace_validates_again() -> None:
    params = LawParams()
    assert params.replace(a_h=0.1).a_h == 0.1
    with pytest.raises(ParameterError):
        params.replace(a_h=1.0)


def test_vector_gains_broadcast_and_check_length() -> None:
    params = LawParams(K_s=5.0, L=(0.1,))  # type: ignore[arg-type]
    assert params.gains_for(2)[0] == (5.0, 5.0)
    assert params.adaptation_for(5) == (0.1,) * 5
    with pytest.raises(ValueError, match="K_s"):
        LawParams(K_s=(1.0, 2.0, 3.0)).gains_for(2)


def test_unknown_readings_are_refused() -> None:
    with pytest.raises(ValueError, match="a_r_reading"):
        LawParams(a_r_reading="rough")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="target"):
        LawParams(target="base")  # type: ignore[arg-type]
