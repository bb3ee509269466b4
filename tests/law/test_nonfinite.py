"""Non-finite input: the general path raises ``ParameterError`` naming the argument; the
compiled 2-DOF step commands zero torque, keeps ``θ̂`` and reports a fault code."""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import controller.law as law
from controller.arm import TwoLinkArm
from controller.law import Desired, LawParams, LawState, ParameterError
from controller.law.checks import MAX_MAGNITUDE
from controller.law.fast2dof import (
    FAULT_NONE,
    FAULT_NONFINITE,
    FAULT_NUMERIC,
    IN_Q,
    N_IN,
    N_OUT,
    OUT_FAULT,
    OUT_TAU,
    damping2,
    pack,
    step2,
)

ARM = TwoLinkArm()
PARAMS = LawParams(a_h=0.02, a=1000.0, k1=6000.0)
BAD = st.sampled_from([math.nan, math.inf, -math.inf])


def _good_inputs() -> dict[str, Any]:
    q = ARM.ik(np.array([0.1, 0.45]))
    return {
        "q": q,
        "qd": np.array([0.3, -0.2]),
        "f_h": np.array([2.0, -1.0]),
        "desired.x": np.array([0.11, 0.44]),
        "desired.xd": np.array([0.0, 0.1]),
        "desired.xdd": np.array([-0.1, 0.0]),
        "state.theta_hat": ARM.theta(),
        "dt": 1e-3,
    }


def _poison(value: Any, index: int, bad: float) -> Any:
    if isinstance(value, float):
        return bad
    out = np.array(value, dtype=float)
    out.flat[index % out.size] = bad
    return out


def _call_step(v: dict[str, Any]) -> Any:
    desired = Desired(v["desired.x"], v["desired.xd"], v["desired.xdd"])
    return law.control_step(
        PARAMS, ARM, v["q"], v["qd"], v["f_h"], desired, LawState(v["state.theta_hat"]), v["dt"]
    )


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(sorted(_good_inputs())), st.integers(0, 4), BAD)
def test_control_step_names_the_non_finite_argument(name: str, index: int, bad: float) -> None:
    v = _good_inputs()
    v[name] = _poison(v[name], index, bad)
    with pytest.raises(ParameterError, match=rf"^{name.replace('.', '[.]')} = "):
        _call_step(v)


def test_control_step_runs_on_finite_input() -> None:
    assert np.all(np.isfinite(_call_step(_good_inputs()).tau))


#: Every public function of ``controller.law`` that takes numbers, with good arguments and
#: the names of the numeric ones.
_S = np.array([0.02, -0.01])
PUBLIC: dict[str, tuple[Callable[..., Any], dict[str, Any]]] = {
    "weight": (law.weight, {"r": 0.05, "params": PARAMS}),
    "weight_gradient": (law.weight_gradient, {"dx": np.array([0.03, 0.04]), "params": PARAMS}),
    "stiffness": (law.stiffness, {"r": 0.04, "params": PARAMS}),
    "applied_stiffness": (law.applied_stiffness, {"r": 0.04, "params": PARAMS}),
    "potential": (law.potential, {"r": 0.04, "params": PARAMS}),
    "paper_potential": (law.paper_potential, {"r": 0.04, "params": PARAMS}),
    "region_of": (law.region_of, {"r": 0.04, "params": PARAMS}),
    "restoring_part": (law.restoring_part, {"r": 0.04, "params": PARAMS}),
    "mu_s": (law.mu_s, {"norm_sx": 0.004, "w_s": 0.01}),
    "mu_x": (law.mu_x, {"r": 0.04, "params": PARAMS}),
    "interaction": (
        law.interaction,
        {"f_h": np.array([3.0, 1.0]), "s_x": np.array([-0.1, 0.0]), "r": 0.01, "params": PARAMS},
    ),
    "dissipation": (
        law.dissipation,
        {"params": PARAMS, "s": _S, "kappa": 100.0, "delta_x": np.array([0.01, 0.0])},
    ),
    "lyapunov": (
        law.lyapunov,
        {
            "params": PARAMS,
            "M_true": np.eye(2),
            "s": _S,
            "delta_x": np.array([0.01, 0.0]),
            "theta_error": np.full(5, 0.01),
        },
    ),
    "damping_torque": (
        law.damping_torque,
        {
            "params": PARAMS,
            "arm": ARM,
            "q": ARM.ik(np.array([0.1, 0.45])),
            "qd": np.array([0.1, 0.2]),
            "theta_hat": ARM.theta(),
        },
    ),
}
NUMERIC = [
    (fn_name, arg)
    for fn_name, (_, kwargs) in PUBLIC.items()
    for arg, value in kwargs.items()
    if isinstance(value, float | np.ndarray)
]


@pytest.mark.parametrize(("fn_name", "arg"), NUMERIC)
@settings(max_examples=15, deadline=None)
@given(index=st.integers(0, 24), bad=BAD)
def test_public_functions_name_the_non_finite_argument(
    fn_name: str, arg: str, index: int, bad: float
) -> None:
    fn, kwargs = PUBLIC[fn_name]
    fn(**kwargs)  # the good call works
    poisoned = dict(kwargs, **{arg: _poison(kwargs[arg], index, bad)})
    with pytest.raises(ParameterError, match=rf"^{arg} = "):
        fn(**poisoned)


def test_every_public_numeric_function_is_covered() -> None:
    skip = {"radii", "control_step", "reference"}  # params only; tested above
    functions = {
        name
        for name in law.__all__
        if callable(getattr(law, name))
        and not isinstance(getattr(law, name), type)
        and name not in skip
    }
    assert functions == set(PUBLIC)


#: Finite magnitudes beyond the law's bound, up to the largest double.
HUGE = st.builds(
    lambda x, sign: sign * x,
    st.floats(MAX_MAGNITUDE, sys.float_info.max, exclude_min=True),
    st.sampled_from([1.0, -1.0]),
)


def test_the_audit_cases_raise() -> None:
    """``interaction`` of a 1e300 N force returned NaN; ``weight(1e300)`` raised
    ``OverflowError``."""
    f = 1e300 * np.array([1.0, 1.0])
    with pytest.raises(ParameterError, match=r"(?s)^f_h = .* too large"):
        law.interaction(f, np.array([-0.1, 0.0]), 0.01, PARAMS)
    with pytest.raises(ParameterError, match=r"^r = 1e\+300 is too large"):
        law.weight(1e300, PARAMS)
    # At the bound the arithmetic is still finite.
    allowed, _ = law.interaction(MAX_MAGNITUDE * np.array([1.0, 1.0]), [-0.1, 0.0], 0.01, PARAMS)
    assert np.all(np.isfinite(allowed))


@pytest.mark.parametrize(("fn_name", "arg"), NUMERIC)
@settings(max_examples=15, deadline=None)
@given(index=st.integers(0, 24), huge=HUGE)
def test_public_functions_name_a_too_large_argument(
    fn_name: str, arg: str, index: int, huge: float
) -> None:
    fn, kwargs = PUBLIC[fn_name]
    poisoned = dict(kwargs, **{arg: _poison(kwargs[arg], index, huge)})
    with pytest.raises(ParameterError, match=rf"(?s)^{arg} = .* too large"):
        fn(**poisoned)


def _all_finite(result: Any) -> bool:
    if isinstance(result, tuple):
        return all(_all_finite(r) for r in result)
    if isinstance(result, float | np.ndarray | np.floating):
        return bool(np.all(np.isfinite(result)))
    return True  # a Region, a Sector, a name


@pytest.mark.parametrize(("fn_name", "arg"), NUMERIC)
@settings(max_examples=40, deadline=None)
@given(
    index=st.integers(0, 24),
    value=st.one_of(
        st.floats(allow_nan=False, allow_infinity=False),
        st.floats(-MAX_MAGNITUDE, MAX_MAGNITUDE),
        st.sampled_from([MAX_MAGNITUDE, -MAX_MAGNITUDE, 5e-324, 0.0]),
    ),
)
def test_public_functions_are_finite_or_refuse_for_any_finite_float(
    fn_name: str, arg: str, index: int, value: float
) -> None:
    """Any finite float anywhere: a finite result, or ``ParameterError`` — never NaN, never
    ``OverflowError``."""
    fn, kwargs = PUBLIC[fn_name]
    poisoned = dict(kwargs, **{arg: _poison(kwargs[arg], index, value)})
    try:
        result = fn(**poisoned)
    except ParameterError:
        return
    assert _all_finite(result), (fn_name, arg, value, result)


@settings(max_examples=200, deadline=None)
@given(
    st.sampled_from(sorted(_good_inputs())),
    st.integers(0, 4),
    st.one_of(st.floats(allow_nan=False, allow_infinity=False), HUGE),
)
def test_control_step_is_finite_or_refuses_for_any_finite_float(
    name: str, index: int, value: float
) -> None:
    v = _good_inputs()
    v[name] = _poison(v[name], index, value)
    try:
        result = _call_step(v)
    except ParameterError as error:
        assert str(error).startswith(("q = ", f"{name} = "))
        return
    assert np.all(np.isfinite(result.tau)) and np.all(np.isfinite(result.state.theta_hat))


def test_reference_names_the_non_finite_argument() -> None:
    v = _good_inputs()
    desired = Desired(v["desired.x"], np.array([math.nan, 0.0]), v["desired.xdd"])
    with pytest.raises(ParameterError, match=r"^desired\.xd = "):
        law.reference(PARAMS, ARM, v["q"], v["qd"], desired)


# ----------------------------------------------------------------------- compiled path


def _packed_inputs() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    v = _good_inputs()
    inp = np.concatenate(
        [v["q"], v["qd"], v["f_h"], v["desired.x"], v["desired.xd"], v["desired.xdd"]]
    )
    assert inp.shape == (N_IN,)
    return pack(PARAMS, ARM.params), inp, ARM.theta()


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.tuples(st.integers(0, N_IN + 5), BAD), min_size=1, max_size=4),
    st.floats(-1e3, 1e3),
)
def test_step2_never_turns_nan_into_torque(poison: list[tuple[int, float]], fill: float) -> None:
    """Any non-finite input slot, θ̂ entry or dt: zero torque, θ̂ unchanged, fault code."""
    packed, inp, theta = _packed_inputs()
    dt = 1e-3
    for slot, bad in poison:
        if slot < N_IN:
            inp[slot] = bad
        elif slot < N_IN + 5:
            theta[slot - N_IN] = bad
        else:
            dt = bad
    before = theta.copy()
    out = np.full(N_OUT, fill)
    step2(packed, inp, theta, dt, out)
    assert out[OUT_FAULT] == FAULT_NONFINITE
    assert out[OUT_TAU] == 0.0 and out[OUT_TAU + 1] == 0.0
    assert np.all(np.isfinite(out))
    np.testing.assert_array_equal(np.isnan(theta), np.isnan(before))
    assert np.array_equal(theta[np.isfinite(before)], before[np.isfinite(before)])
    t0, t1 = damping2(packed, inp, theta, True)
    assert math.isfinite(t0) and math.isfinite(t1)


def test_step2_reports_no_fault_on_finite_input() -> None:
    packed, inp, theta = _packed_inputs()
    out = np.zeros(N_OUT)
    step2(packed, inp, theta, 1e-3, out)
    assert out[OUT_FAULT] == FAULT_NONE
    assert np.all(np.isfinite(out)) and np.any(out[OUT_TAU : OUT_TAU + 2] != 0.0)


def test_step2_faults_at_a_kinematic_singularity() -> None:
    """Finite input, non-finite arithmetic (stretched arm, det J = 0): a numeric fault."""
    packed, inp, theta = _packed_inputs()
    inp[IN_Q : IN_Q + 2] = (0.3, 0.0)
    before = theta.copy()
    out = np.zeros(N_OUT)
    step2(packed, inp, theta, 1e-3, out)
    assert out[OUT_FAULT] == FAULT_NUMERIC
    assert out[OUT_TAU] == 0.0 and out[OUT_TAU + 1] == 0.0
    assert np.array_equal(theta, before)


def test_damping2_skips_a_non_finite_force() -> None:
    packed, inp, theta = _packed_inputs()
    clean = damping2(packed, inp, theta, False)
    inp[4] = math.nan
    assert damping2(packed, inp, theta, True) == clean
