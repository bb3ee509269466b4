"""Simulated patients as generators of the human force on the robot handle.

A :class:`PatientModel` turns the desired trajectory on the control-step time grid into a
:class:`PatientDrive`: precomputed arrays plus two scalars from which the simulation loop
evaluates, at step ``k`` with hand position ``x`` (m) and velocity ``ẋ`` (m/s), the force
(N, world frame)::

    f_act[k] = k_int[k]·(x_int[k] − x) + d_int[k]·(xd_int[k] − ẋ) + f_ext[k]
    f_h[k]   = H(ẋ·f_act/‖f_act‖) · f_act[k] + f_spastic(ẋ)
    f_spastic(ẋ) = −spastic_gain · max(0, ‖ẋ‖ − spastic_threshold) · ẋ/‖ẋ‖   (0 at ẋ = 0)

``H`` is Hill's force–velocity relation: the force a muscle can produce falls as it shortens
faster, ``H(v) = (1 − v/v_max)/(1 + v/(c·v_max))`` for ``0 ≤ v < v_max``, 0 from ``v_max`` on,
and 1 for ``v ≤ 0`` (moving against the force; the eccentric gain of real muscle is left
out, which errs towards weaker patients). ``v`` is the hand speed along the patient's own
force, ``c = HILL_CURVATURE = 0.25`` (Hill's ``a/F₀``), ``v_max = hill_speed``
(``HILL_SPEED = 2.5 m/s`` by default: a healthy hand reaches 3–5 m/s in a ballistic reach, a
paretic one far less). So a patient can never push the hand faster than ``v_max`` by
themselves, however hard they push a stopped robot. The spastic resistance is passive
tissue, not Hill-scaled.

Directions "along the path" use the unit tangent ``τ = ẋ_d/‖ẋ_d‖`` of the desired velocity
and the left normal ``ν = (−τ_y, τ_x)``. Where the desired speed is small the tangent is
undefined, so path-relative forces are scaled by ``S(‖ẋ_d‖ / FADE_SPEED)`` with the quintic
smoothstep ``S`` (clipped to [0, 1]); they vanish smoothly, never become NaN, and are also
faded out at the turning points of a reach-and-return line.
"""

from __future__ import annotations

import inspect
import math
from abc import ABC, abstractmethod
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controller.paths.trajectories import TrajectorySample

__all__ = [
    "FADE_SPEED",
    "HILL_CURVATURE",
    "HILL_SPEED",
    "PATIENT_MODELS",
    "Composite",
    "Conflicting",
    "Fatigue",
    "IntentFollowing",
    "Passive",
    "PatientDrive",
    "PatientError",
    "PatientModel",
    "Push",
    "Spasticity",
    "Spike",
    "Tremor",
    "hill_factor",
    "make_patient",
]

FloatArray = NDArray[np.float64]

FADE_SPEED = 0.02
"""Desired speed (m/s) above which path-relative forces act at full magnitude."""

HILL_SPEED = 2.5
"""Hand speed (m/s) along their own force at which a patient's force falls to zero."""

HILL_CURVATURE = 0.25
"""Curvature ``a/F₀`` of Hill's force–velocity hyperbola."""


def hill_factor(speed_along: float, v_max: float, curvature: float = HILL_CURVATURE) -> float:
    """Hill's ``H(v)`` of the module docstring: 1 at rest or moving against the force, falling
    to 0 at ``v_max`` (m/s); ``v_max = inf`` turns it off."""
    if speed_along <= 0.0 or math.isinf(v_max):
        return 1.0
    u = speed_along / v_max
    return 0.0 if u >= 1.0 else (1.0 - u) / (1.0 + u / curvature)


_PUSH_FADE_TIME = 0.5  # s, fade-in duration of `Push`
_UNIT_TOL = 1e-6  # tolerance on ‖axis‖ = 1
_TINY_SPEED = 1e-12  # m/s, below this a desired velocity has no usable direction


class PatientError(ValueError):
    """Invalid patient parameter or drive input."""


# --------------------------------------------------------------------------- helpers


def _bad(owner: str, param: str, value: object, allowed: str) -> PatientError:
    return PatientError(f"{owner}.{param} = {value!r} is invalid; allowed: {allowed}")


def _real(owner: str, param: str, value: object, allowed: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise _bad(owner, param, value, allowed)
    out = float(value)
    if not math.isfinite(out):
        raise _bad(owner, param, value, allowed)
    return out


def _in_range(
    owner: str, param: str, value: object, lo: float, hi: float = math.inf, *, open_lo: bool
) -> float:
    allowed = f"a finite real number in {'(' if open_lo else '['}{lo:g}, {hi:g}]".replace(
        "inf]", "inf)"
    )
    out = _real(owner, param, value, allowed)
    if out < lo or (open_lo and out == lo) or out > hi:
        raise _bad(owner, param, value, allowed)
    return out


def _non_negative(owner: str, param: str, value: object) -> float:
    return _in_range(owner, param, value, 0.0, open_lo=False)


def _positive(owner: str, param: str, value: object) -> float:
    return _in_range(owner, param, value, 0.0, open_lo=True)


def _pair(owner: str, param: str, value: object, allowed: str) -> tuple[float, float]:
    if isinstance(value, str | bytes) or not isinstance(value, Iterable):
        raise _bad(owner, param, value, allowed)
    try:
        items: tuple[object, ...] = tuple(value)
    except TypeError:  # e.g. a 0-d array
        raise _bad(owner, param, value, allowed) from None
    if len(items) != 2:
        raise _bad(owner, param, value, allowed)
    return (_real(owner, param, items[0], allowed), _real(owner, param, items[1], allowed))


def _unit(owner: str, param: str, value: object) -> tuple[float, float]:
    allowed = "a unit 2-vector (ux, uy) with ux² + uy² = 1"
    ux, uy = _pair(owner, param, value, allowed)
    norm = math.hypot(ux, uy)
    if abs(norm - 1.0) > _UNIT_TOL:
        raise _bad(owner, param, value, allowed)
    return (ux / norm, uy / norm)


def _choice(owner: str, param: str, value: object, options: tuple[str, ...]) -> str:
    if not isinstance(value, str) or value not in options:
        raise _bad(owner, param, value, " or ".join(repr(o) for o in options))
    return value


def _smoothstep(u: FloatArray) -> FloatArray:
    """Quintic smoothstep ``6u⁵ − 15u⁴ + 10u³`` of ``u`` clipped to [0, 1]."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


def _check_inputs(t: ArrayLike, desired: TrajectorySample) -> FloatArray:
    arr = np.atleast_1d(np.asarray(t, dtype=np.float64))
    if arr.ndim != 1 or arr.size == 0:
        raise PatientError(f"t must be a non-empty 1-D array of times; got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise PatientError("t must contain only finite times")
    if arr.size > 1 and not np.all(np.diff(arr) > 0.0):
        raise PatientError("t must be strictly increasing")
    if not isinstance(desired, TrajectorySample):
        raise PatientError(f"desired must be a TrajectorySample; got {type(desired).__name__}")
    if len(desired) != arr.size:
        raise PatientError(
            f"desired has {len(desired)} samples but t has {arr.size}; they must match"
        )
    return arr


def _interp_rows(tq: FloatArray, t: FloatArray, values: FloatArray) -> FloatArray:
    """Linear interpolation of the (N, 2) ``values`` given at ``t`` to the times ``tq``."""
    return np.stack([np.interp(tq, t, values[:, 0]), np.interp(tq, t, values[:, 1])], axis=-1)


def _path_frame(xd: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Unit tangent and left normal of ``xd`` (N, 2) and the speed fade weight (N,)."""
    speed = np.hypot(xd[:, 0], xd[:, 1])
    inv = np.divide(1.0, speed, out=np.zeros_like(speed), where=speed > _TINY_SPEED)
    tangent = xd * inv[:, None]
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=-1)
    return tangent, normal, _smoothstep(speed / FADE_SPEED)


def _intent(
    t: FloatArray,
    desired: TrajectorySample,
    lag: float,
    scale: float = 1.0,
    offset: tuple[float, float] = (0.0, 0.0),
) -> tuple[FloatArray, FloatArray]:
    """The patient's idea of the path: delayed, scaled about the mean, then shifted."""
    if lag == 0.0:
        x_lag, xd_lag = desired.x.copy(), desired.xd.copy()
    else:
        t_lag = np.maximum(t - lag, 0.0)
        x_lag = _interp_rows(t_lag, t, desired.x)
        xd_lag = _interp_rows(t_lag, t, desired.xd)
        xd_lag[t - lag < t[0]] = 0.0  # the idea is held at its first value: it is at rest
    mean = desired.x.mean(axis=0)
    x_int = mean + scale * (x_lag - mean) + np.asarray(offset)
    return x_int, scale * xd_lag


def _no_intent(
    desired: TrajectorySample,
    f_ext: FloatArray | None = None,
    spastic_gain: float = 0.0,
    spastic_threshold: float = 0.0,
) -> PatientDrive:
    n = len(desired)
    return PatientDrive(
        x_int=desired.x.copy(),
        xd_int=desired.xd.copy(),
        k_int=np.zeros(n),
        d_int=np.zeros(n),
        f_ext=np.zeros((n, 2)) if f_ext is None else f_ext,
        spastic_gain=spastic_gain,
        spastic_threshold=spastic_threshold,
    )


# --------------------------------------------------------------------------- drive


@dataclass(frozen=True)
class PatientDrive:
    """Human-force inputs of the simulation loop on a grid of ``N`` control steps.

    Where ``k_int`` (or ``d_int``) is 0, ``x_int`` (or ``xd_int``) has no effect on the
    force; the models then set it to the desired path. Arrays are stored as C-contiguous
    float64 and must not be modified.

    Attributes
    ----------
    x_int : NDArray[np.float64], shape (N, 2)
        Position the patient pulls toward (m).
    xd_int : NDArray[np.float64], shape (N, 2)
        Velocity the patient's damping acts toward (m/s).
    k_int : NDArray[np.float64], shape (N,)
        Stiffness of the pull toward ``x_int`` (N/m), >= 0.
    d_int : NDArray[np.float64], shape (N,)
        Damping toward ``xd_int`` (N·s/m), >= 0.
    f_ext : NDArray[np.float64], shape (N, 2)
        Open-loop force: tremor, pushes, spikes (N).
    spastic_gain : float
        Gain of the velocity-dependent resistance (N·s/m), >= 0.
    spastic_threshold : float
        Hand speed above which the resistance acts (m/s), >= 0.
    hill_speed : float
        ``v_max`` of the force–velocity relation (m/s), > 0; ``inf`` turns it off.
    """

    x_int: FloatArray
    xd_int: FloatArray
    k_int: FloatArray
    d_int: FloatArray
    f_ext: FloatArray
    spastic_gain: float = 0.0
    spastic_threshold: float = 0.0
    hill_speed: float = HILL_SPEED

    def __post_init__(self) -> None:
        n = np.shape(self.k_int)[0] if np.ndim(self.k_int) == 1 else -1
        for label, shape in (
            ("x_int", (n, 2)),
            ("xd_int", (n, 2)),
            ("k_int", (n,)),
            ("d_int", (n,)),
            ("f_ext", (n, 2)),
        ):
            arr = np.ascontiguousarray(getattr(self, label), dtype=np.float64)
            if n < 0 or arr.shape != shape:
                raise PatientError(
                    f"PatientDrive.{label} has shape {arr.shape}; expected {shape} "
                    "(N = len(k_int), which must be 1-D)"
                )
            if not np.all(np.isfinite(arr)):
                raise PatientError(f"PatientDrive.{label} contains non-finite values")
            object.__setattr__(self, label, arr)
        for label in ("k_int", "d_int"):
            if np.any(getattr(self, label) < 0.0):
                raise PatientError(f"PatientDrive.{label} must be >= 0 everywhere")
        gain = _non_negative("PatientDrive", "spastic_gain", self.spastic_gain)
        threshold = _non_negative("PatientDrive", "spastic_threshold", self.spastic_threshold)
        object.__setattr__(self, "spastic_gain", gain)
        object.__setattr__(self, "spastic_threshold", threshold)
        hill = self.hill_speed
        if isinstance(hill, bool) or not isinstance(hill, int | float) or not hill > 0.0:
            raise _bad("PatientDrive", "hill_speed", hill, "a number > 0 (m/s), or inf")
        object.__setattr__(self, "hill_speed", float(hill))

    def __len__(self) -> int:
        return int(self.k_int.shape[0])

    def compiled(
        self,
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """The drive as the compiled plant takes it:
        ``(x_int, xd_int, k_int, d_int, f_ext, [spastic_gain, spastic_threshold, hill_speed])``."""
        spastic = np.array(
            [self.spastic_gain, self.spastic_threshold, self.hill_speed], dtype=np.float64
        )
        return self.x_int, self.xd_int, self.k_int, self.d_int, self.f_ext, spastic

    @classmethod
    def zero(cls, n: int) -> PatientDrive:
        """Drive of ``n`` steps that produces no force (all arrays zero)."""
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 0:
            raise _bad("PatientDrive.zero", "n", n, "an integer >= 0")
        return cls(
            x_int=np.zeros((n, 2)),
            xd_int=np.zeros((n, 2)),
            k_int=np.zeros(n),
            d_int=np.zeros(n),
            f_ext=np.zeros((n, 2)),
        )

    def force(self, k: int, x: ArrayLike, xd: ArrayLike) -> FloatArray:
        """Human force at step ``k`` (reference implementation of the loop's formula).

        Parameters
        ----------
        k : int
            Step index, ``0 <= k < N``.
        x : array_like, shape (2,)
            Hand position (m).
        xd : array_like, shape (2,)
            Hand velocity (m/s).

        Returns
        -------
        NDArray[np.float64], shape (2,)
            Force on the handle (N, world frame).
        """
        if not 0 <= k < len(self):
            raise IndexError(f"step k = {k} out of range for a drive of {len(self)} steps")
        x = np.asarray(x, dtype=np.float64).reshape(2)
        xd = np.asarray(xd, dtype=np.float64).reshape(2)
        f: FloatArray = (
            self.k_int[k] * (self.x_int[k] - x)
            + self.d_int[k] * (self.xd_int[k] - xd)
            + self.f_ext[k]
        )
        f_norm = math.hypot(float(f[0]), float(f[1]))
        if f_norm > 0.0:
            f = f * hill_factor(float(xd @ f) / f_norm, self.hill_speed)
        speed = math.hypot(float(xd[0]), float(xd[1]))
        excess = speed - self.spastic_threshold
        if speed > 0.0 and excess > 0.0:
            f = f - (self.spastic_gain * excess / speed) * xd
        return f


# --------------------------------------------------------------------------- models


class PatientModel(ABC):
    """Base class of patient models (frozen dataclasses with validated parameters)."""

    name: ClassVar[str]

    @abstractmethod
    def _drive(
        self, t: FloatArray, desired: TrajectorySample, rng: np.random.Generator
    ) -> PatientDrive: ...

    def drive(
        self, t: ArrayLike, desired: TrajectorySample, rng: np.random.Generator
    ) -> PatientDrive:
        """Precompute the human-force inputs on a time grid.

        Parameters
        ----------
        t : array_like, shape (N,)
            Strictly increasing control-step times (s), normally starting at 0.
        desired : TrajectorySample
            Desired path sampled at ``t``.
        rng : numpy.random.Generator
            Source of the model's random choices (phases, directions).

        Returns
        -------
        PatientDrive
            Arrays of length ``N``.
        """
        return self._drive(_check_inputs(t, desired), desired, rng)


@dataclass(frozen=True)
class Passive(PatientModel):
    """Fully passive arm: the patient applies no force (flaccid limb, robot does all)."""

    name: ClassVar[str] = "passive"

    def _drive(
        self, t: FloatArray, desired: TrajectorySample, rng: np.random.Generator
    ) -> PatientDrive:
        return _no_intent(desired)


@dataclass(frozen=True)
class IntentFollowing(PatientModel):
    """Active patient pulling toward their own, late and distorted, idea of the path.

    ``x_int(t) = m + scale·(x_d(max(t − lag, 0)) − m) + offset`` and
    ``xd_int(t) = scale·ẋ_d(max(t − lag, 0))``, where ``m`` is the mean desired position
    over the grid. The delayed sample is linearly interpolated on the given grid; before
    the grid's first time plus ``lag`` the idea is held at the first sample, at rest.

    Parameters
    ----------
    strength : float
        Stiffness of the pull (N/m), >= 0.
    damping : float
        Damping toward the intended velocity (N·s/m), >= 0.
    lag : float
        Reaction delay (s), >= 0.
    offset : tuple of float
        Constant shift of the intended path (m).
    scale : float
        Size of the intended path relative to the desired one, >= 0 (1 = same size).
    """

    name: ClassVar[str] = "intent"

    strength: float = 150.0
    damping: float = 5.0
    lag: float = 0.3
    offset: tuple[float, float] = (0.0, 0.0)
    scale: float = 1.0

    def __post_init__(self) -> None:
        owner = type(self).__name__
        object.__setattr__(self, "strength", _non_negative(owner, "strength", self.strength))
        object.__setattr__(self, "damping", _non_negative(owner, "damping", self.damping))
        object.__setattr__(self, "lag", _non_negative(owner, "lag", self.lag))
        allowed = "a pair (dx, dy) of finite real numbers, m"
        object.__setattr__(self, "offset", _pair(owner, "offset", self.offset, allowed))
        object.__setattr__(self, "scale", _non_negative(owner, "scale", self.scale))

    def _drive(
        self, t: FloatArray, desired: TrajectorySample, rng: np.random.Generator
    ) -> PatientDrive:
        x_int, xd_int = _intent(t, desired, self.lag, self.scale, self.offset)
        return PatientDrive(
            x_int=x_int,
            xd_int=xd_int,
            k_int=np.full(t.shape, self.strength),
            d_int=np.full(t.shape, self.damping),
            f_ext=np.zeros((t.size, 2)),
        )


@dataclass(frozen=True)
class Tremor(PatientModel):
    """Sinusoidal tremor force ``amplitude·sin(2π·frequency·t + ψ)·axis`` (e.g. essential
    or parkinsonian tremor).

    The phase ``ψ`` is drawn uniformly from [0, 2π) with ``rng``; then, if ``axis`` is None,
    a fixed direction at an angle drawn uniformly from [0, 2π).

    Parameters
    ----------
    amplitude : float
        Peak force (N), >= 0.
    frequency : float
        Tremor frequency (Hz), > 0; keep it well below the Nyquist rate of the grid.
    axis : tuple of float or None
        Unit direction of the force (world frame), or None for a random one.
    """

    name: ClassVar[str] = "tremor"

    amplitude: float = 2.0
    frequency: float = 5.0
    axis: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "amplitude", _non_negative("Tremor", "amplitude", self.amplitude))
        object.__setattr__(self, "frequency", _positive("Tremor", "frequency", self.frequency))
        if self.axis is not None:
            object.__setattr__(self, "axis", _unit("Tremor", "axis", self.axis))

    def _drive(
        self, t: FloatArray, desired: TrajectorySample, rng: np.random.Generator
    ) -> PatientDrive:
        psi = float(rng.uniform(0.0, 2.0 * math.pi))
        if self.axis is None:
            angle = float(rng.uniform(0.0, 2.0 * math.pi))
            axis = np.array([math.cos(angle), math.sin(angle)])
        else:
            axis = np.asarray(self.axis)
        wave = self.amplitude * np.sin(2.0 * math.pi * self.frequency * t + psi)
        return _no_intent(desired, f_ext=wave[:, None] * axis)


@dataclass(frozen=True)
class Spasticity(PatientModel):
    """Velocity-dependent resistance above a speed threshold (spastic catch).

    Parameters
    ----------
    gain : float
        Resistance per m/s of speed above the threshold (N·s/m), >= 0.
    threshold : float
        Hand speed at which the resistance starts (m/s), >= 0.
    """

    name: ClassVar[str] = "spasticity"

    gain: float = 20.0
    threshold: float = 0.05

    def __post_init__(self) -> None:
        object.__setattr__(self, "gain", _non_negative("Spasticity", "gain", self.gain))
        threshold = _non_negative("Spasticity", "threshold", self.threshold)
        object.__setattr__(self, "threshold", threshold)

    def _drive(
        self, t: FloatArray, desired: TrajectorySample, rng: np.random.Generator
    ) -> PatientDrive:
        return _no_intent(desired, spastic_gain=self.gain, spastic_threshold=self.threshold)


@dataclass(frozen=True)
class Fatigue(PatientModel):
    """Intent-following patient who tires: stiffness and damping decay over the session.

    ``k_int(t) = strength·g(t)`` and ``d_int(t) = damping·g(t)`` with
    ``g(t) = floor + (1 − floor)·exp(−t/tau)``, ``t`` being the grid time (s); the intended
    path is that of :class:`IntentFollowing` with the same ``lag`` (no offset or scaling).

    Parameters
    ----------
    strength : float
        Initial stiffness (N/m), >= 0.
    damping : float
        Initial damping (N·s/m), >= 0.
    lag : float
        Reaction delay (s), >= 0.
    tau : float
        Time constant of the decay (s), > 0.
    floor : float
        Fraction of the initial effort left after full fatigue, in [0, 1].
    """

    name: ClassVar[str] = "fatigue"

    strength: float = 150.0
    damping: float = 5.0
    lag: float = 0.3
    tau: float = 20.0
    floor: float = 0.2

    def __post_init__(self) -> None:
        object.__setattr__(self, "strength", _non_negative("Fatigue", "strength", self.strength))
        object.__setattr__(self, "damping", _non_negative("Fatigue", "damping", self.damping))
        object.__setattr__(self, "lag", _non_negative("Fatigue", "lag", self.lag))
        object.__setattr__(self, "tau", _positive("Fatigue", "tau", self.tau))
        floor = _in_range("Fatigue", "floor", self.floor, 0.0, 1.0, open_lo=False)
        object.__setattr__(self, "floor", floor)

    def _drive(
        self, t: FloatArray, desired: TrajectorySample, rng: np.random.Generator
    ) -> PatientDrive:
        x_int, xd_int = _intent(t, desired, self.lag)
        g = self.floor + (1.0 - self.floor) * np.exp(-t / self.tau)
        return PatientDrive(
            x_int=x_int,
            xd_int=xd_int,
            k_int=self.strength * g,
            d_int=self.damping * g,
            f_ext=np.zeros((t.size, 2)),
        )


@dataclass(frozen=True)
class Conflicting(PatientModel):
    """Patient working against the task: pushes across the path or against the motion
    (abnormal synergy, misunderstanding of the task).

    ``"across"`` pushes along the left normal ``ν`` of the desired velocity (toward the
    centre of a counter-clockwise circle); ``"against"`` pushes along ``−τ``. The force is
    scaled by the speed fade (see the module docstring).

    Parameters
    ----------
    mode : {"across", "against"}
        Direction of the force relative to the desired motion.
    magnitude : float
        Force at full strength (N), >= 0.
    """

    name: ClassVar[str] = "conflicting"

    mode: Literal["across", "against"] = "across"
    magnitude: float = 8.0

    def __post_init__(self) -> None:
        _choice("Conflicting", "mode", self.mode, ("across", "against"))
        object.__setattr__(
            self, "magnitude", _non_negative("Conflicting", "magnitude", self.magnitude)
        )

    def _drive(
        self, t: FloatArray, desired: TrajectorySample, rng: np.random.Generator
    ) -> PatientDrive:
        tangent, normal, fade = _path_frame(desired.xd)
        direction = normal if self.mode == "across" else -tangent
        return _no_intent(desired, f_ext=(self.magnitude * fade)[:, None] * direction)


@dataclass(frozen=True)
class Push(PatientModel):
    """Steady push from ``start`` on (over-eager or drifting patient).

    ``"parallel"`` pushes along the direction of motion ``τ``; ``"perpendicular"`` along
    the left normal ``ν``. The force fades in with a quintic smoothstep over 0.5 s from
    ``start`` and is scaled by the speed fade (see the module docstring).

    Parameters
    ----------
    direction : {"parallel", "perpendicular"}
        Direction relative to the desired motion.
    magnitude : float
        Force at full strength (N), >= 0.
    start : float
        Time at which the fade-in begins (s), >= 0.
    """

    name: ClassVar[str] = "push"

    direction: Literal["parallel", "perpendicular"] = "parallel"
    magnitude: float = 5.0
    start: float = 0.0

    def __post_init__(self) -> None:
        _choice("Push", "direction", self.direction, ("parallel", "perpendicular"))
        object.__setattr__(self, "magnitude", _non_negative("Push", "magnitude", self.magnitude))
        object.__setattr__(self, "start", _non_negative("Push", "start", self.start))

    def _drive(
        self, t: FloatArray, desired: TrajectorySample, rng: np.random.Generator
    ) -> PatientDrive:
        tangent, normal, fade = _path_frame(desired.xd)
        direction = tangent if self.direction == "parallel" else normal
        onset = _smoothstep((t - self.start) / _PUSH_FADE_TIME)
        return _no_intent(desired, f_ext=(self.magnitude * fade * onset)[:, None] * direction)


@dataclass(frozen=True)
class Spike(PatientModel):
    """Sudden half-sine force pulse (spasm, startle or an involuntary jerk).

    ``f(t) = magnitude·sin(π(t − time)/duration)·u`` for ``time <= t <= time + duration``,
    zero otherwise; impulse ``2·magnitude·duration/π``. A path-relative ``u`` is frozen at
    the spike's start: ``τ`` ("parallel"), ``−τ`` ("against") or ``ν`` ("perpendicular") of
    the desired velocity interpolated at ``time``. If that velocity is zero (start of the
    ramp, turning point of a line) the direction of the first later grid sample that moves
    is used, else of the last earlier one.

    Parameters
    ----------
    time : float
        Start of the pulse (s), >= 0.
    duration : float
        Length of the pulse (s), > 0.
    magnitude : float
        Peak force (N), >= 0.
    direction : {"perpendicular", "parallel", "against"} or tuple of float
        Direction relative to the path, or a fixed unit 2-vector (world frame).
    """

    name: ClassVar[str] = "spike"

    time: float = 3.0
    duration: float = 0.15
    magnitude: float = 60.0
    direction: Literal["perpendicular", "parallel", "against"] | tuple[float, float] = (
        "perpendicular"
    )

    def __post_init__(self) -> None:
        object.__setattr__(self, "time", _non_negative("Spike", "time", self.time))
        object.__setattr__(self, "duration", _positive("Spike", "duration", self.duration))
        object.__setattr__(self, "magnitude", _non_negative("Spike", "magnitude", self.magnitude))
        if isinstance(self.direction, str):
            _choice("Spike", "direction", self.direction, ("perpendicular", "parallel", "against"))
        else:
            object.__setattr__(self, "direction", _unit("Spike", "direction", self.direction))

    def _unit_direction(self, t: FloatArray, desired: TrajectorySample) -> FloatArray:
        if not isinstance(self.direction, str):
            return np.asarray(self.direction, dtype=np.float64)
        v = _interp_rows(np.array([self.time]), t, desired.xd)[0]
        if math.hypot(float(v[0]), float(v[1])) <= _TINY_SPEED:
            speed = np.hypot(desired.xd[:, 0], desired.xd[:, 1])
            later = np.flatnonzero((speed > _TINY_SPEED) & (t >= self.time))
            earlier = np.flatnonzero((speed > _TINY_SPEED) & (t < self.time))
            if later.size:
                v = desired.xd[later[0]]
            elif earlier.size:
                v = desired.xd[earlier[-1]]
            else:
                raise PatientError(
                    f"Spike.direction = {self.direction!r} needs a moving desired path, "
                    "but the desired velocity is zero everywhere; give a unit 2-vector"
                )
        tangent: FloatArray = v / math.hypot(float(v[0]), float(v[1]))
        if self.direction == "parallel":
            return tangent
        if self.direction == "against":
            return -tangent
        return np.array([-tangent[1], tangent[0]])

    def _drive(
        self, t: FloatArray, desired: TrajectorySample, rng: np.random.Generator
    ) -> PatientDrive:
        s = (t - self.time) / self.duration
        pulse = np.where((s >= 0.0) & (s <= 1.0), np.sin(math.pi * np.clip(s, 0.0, 1.0)), 0.0)
        if not np.any(pulse > 0.0):
            return _no_intent(desired)
        u = self._unit_direction(t, desired)
        return _no_intent(desired, f_ext=(self.magnitude * pulse)[:, None] * u)


@dataclass(frozen=True)
class Composite(PatientModel):
    """Several behaviours at once, e.g. ``Composite((Fatigue(), Tremor(), Spasticity()))``.

    Parts are driven in order with the same ``rng``. Springs and dampers add exactly:
    ``k_int = Σ k_i``, ``x_int = Σ k_i x_i / Σ k_i`` (the plain mean of the parts' ``x_int``
    where ``Σ k_i = 0``), likewise ``d_int`` and ``xd_int``; ``f_ext`` and the spastic
    gains are summed; the patient's force is Hill-scaled as a whole, with the smallest
    ``hill_speed`` of the parts. The spastic threshold is the minimum over the parts with a positive
    gain (0 if there are none); with several spastic parts of different thresholds this
    over-estimates their summed resistance, never under-estimates it.

    Parameters
    ----------
    parts : tuple of PatientModel
        Models to combine; an empty tuple behaves like :class:`Passive`.
    """

    name: ClassVar[str] = "composite"

    parts: tuple[PatientModel, ...] = ()

    def __post_init__(self) -> None:
        if isinstance(self.parts, PatientModel) or not isinstance(self.parts, Iterable):
            raise _bad("Composite", "parts", self.parts, "a tuple of PatientModel instances")
        parts = tuple(self.parts)
        for part in parts:
            if not isinstance(part, PatientModel):
                raise _bad("Composite", "parts", self.parts, "a tuple of PatientModel instances")
        object.__setattr__(self, "parts", parts)

    def _drive(
        self, t: FloatArray, desired: TrajectorySample, rng: np.random.Generator
    ) -> PatientDrive:
        drives = [part.drive(t, desired, rng) for part in self.parts]
        if not drives:
            return _no_intent(desired)

        def blend(gains: FloatArray, targets: FloatArray) -> tuple[FloatArray, FloatArray]:
            total = gains.sum(axis=0)
            weighted = np.einsum("pn,pnj->nj", gains, targets)
            fallback = targets.mean(axis=0)
            safe = np.where(total > 0.0, total, 1.0)
            return total, np.where((total > 0.0)[:, None], weighted / safe[:, None], fallback)

        k_int, x_int = blend(
            np.stack([d.k_int for d in drives]), np.stack([d.x_int for d in drives])
        )
        d_int, xd_int = blend(
            np.stack([d.d_int for d in drives]), np.stack([d.xd_int for d in drives])
        )
        gains = [d.spastic_gain for d in drives]
        thresholds = [d.spastic_threshold for d in drives if d.spastic_gain > 0.0]
        return PatientDrive(
            x_int=x_int,
            xd_int=xd_int,
            k_int=k_int,
            d_int=d_int,
            f_ext=np.sum([d.f_ext for d in drives], axis=0),
            spastic_gain=float(sum(gains)),
            spastic_threshold=min(thresholds, default=0.0),
            hill_speed=min(d.hill_speed for d in drives),
        )


# --------------------------------------------------------------------------- registry

PATIENT_MODELS: dict[str, type[PatientModel]] = {
    "passive": Passive,
    "intent": IntentFollowing,
    "tremor": Tremor,
    "spasticity": Spasticity,
    "fatigue": Fatigue,
    "conflicting": Conflicting,
    "push": Push,
    "spike": Spike,
}


def make_patient(name: str, **kwargs: Any) -> PatientModel:
    """Build a registered patient model by name.

    Parameters
    ----------
    name : str
        One of the keys of :data:`PATIENT_MODELS`.
    **kwargs
        Parameters of that model.

    Raises
    ------
    PatientError
        For an unknown name, an unknown parameter or an invalid value.
    """
    cls = PATIENT_MODELS.get(name)
    if cls is None:
        raise PatientError(
            f"unknown patient model {name!r}; valid names: {', '.join(sorted(PATIENT_MODELS))}"
        )
    params = inspect.signature(cls).parameters
    unknown = sorted(set(kwargs) - set(params))
    if unknown:
        raise PatientError(
            f"unknown parameter(s) {', '.join(unknown)} for patient model {name!r}; "
            f"valid parameters: {', '.join(params) or '(none)'}"
        )
    return cls(**kwargs)
