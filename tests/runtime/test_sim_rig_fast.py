"""The simulated rig's one-call write is bit-identical to stepping the plant function by
function: every reading (stamp, q, q̇, f_h) of a seeded run equals, bit for bit, that of a
reference rig built from ``hand``, ``hand_velocity``, ``human_force`` and ``step_period``
the way :class:`SimulatedRig` did before the drive table and the precomputed force."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from controller.paths.trajectories import Trajectory, build_trajectory
from controller.protocol.messages import Exercise
from controller.runtime.rig import RigReading, SimulatedRig
from controller.sim import patients as pt
from controller.sim.plant import (
    DriveArrays,
    PlantParams,
    hand,
    hand_velocity,
    human_force,
    step_period,
)
from controller.sim.scenarios import TRUE_ARM

Vec = NDArray[np.float64]
DT = 1e-3
TICKS = 2200

PATIENTS: dict[str, pt.PatientModel] = {
    "passive": pt.Passive(),
    # intent (lagging: the overlap of windows matters), tremor (draws from the rng) and
    # spasticity (the speed-dependent branch) at once
    "mixed": pt.Composite((pt.IntentFollowing(), pt.Tremor(amplitude=4.0), pt.Spasticity())),
    "spike": pt.Spike(time=0.45, duration=0.2, magnitude=40.0),
}


class ReferenceRig:
    """The simulated rig as it was: three compiled calls per read, ``step_period`` on the
    six-array drive per write, the drive recomputed in the same windows from the same rng
    (synchronously: prefetching changes no value)."""

    def __init__(
        self,
        plant: PlantParams,
        patient: pt.PatientModel,
        exercise: Trajectory,
        *,
        dt: float,
        seed: int,
        window: float,
    ) -> None:
        self.plant, self.patient, self.exercise, self.dt, self.window = (
            plant,
            patient,
            exercise,
            dt,
            window,
        )
        self._packed = plant.pack()
        self._rng = np.random.default_rng(seed)
        self._noise_rng = np.random.default_rng([seed, 1])
        self._noise: list[list[float]] = []
        self._noise_i = 0
        from controller.arm.planar2 import TwoLinkArm

        q = TwoLinkArm(plant.arm).ik(exercise.sample(np.array([0.0])).x[0])
        self._y = np.array([q[0], q[1], 0.0, 0.0])
        self._k = 0
        self.enabled = False
        self._window_start = -1
        self._lead = 0
        self._arrays: DriveArrays | None = None

    def _index(self) -> int:
        per = round(self.window / self.dt)
        start = (self._k // per) * per
        if start != self._window_start or self._arrays is None:
            self._lead = min(round(1.0 / self.dt), start)
            t = np.arange(start - self._lead, start + per) * self.dt
            drive = self.patient.drive(t, self.exercise.sample(t), self._rng)
            self._arrays = drive.compiled()
            self._window_start = start
        return self._k - self._window_start + self._lead

    def read(self) -> RigReading:
        i = self._index()
        assert self._arrays is not None
        q0, q1, w0, w1 = self._y.tolist()
        x0, x1 = hand(self._packed, q0, q1)
        v0, v1 = hand_velocity(self._packed, q0, q1, w0, w1)
        f0, f1 = human_force(i, x0, x1, v0, v1, self._arrays)
        if self._noise_i >= len(self._noise):
            self._noise = self._noise_rng.standard_normal((1024, 4)).tolist()
            self._noise_i = 0
        n0, n1, n2, n3 = self._noise[self._noise_i]
        self._noise_i += 1
        fn, vn = self.plant.force_noise, self.plant.velocity_noise
        return RigReading(
            stamp=self._k * self.dt,
            q=np.array([q0, q1]),
            qd=np.array([w0 + vn * n2, w1 + vn * n3]),
            f_h=np.array([f0 + fn * n0, f1 + fn * n1]),
        )

    def write(self, tau: Vec) -> None:
        i = self._index()
        assert self._arrays is not None
        lim = self.plant.actuator_limit
        t0, t1 = (float(tau[0]), float(tau[1])) if self.enabled else (0.0, 0.0)
        if not (math.isfinite(t0) and math.isfinite(t1)):
            t0 = t1 = 0.0
        a0 = min(lim[0], max(-lim[0], t0))
        a1 = min(lim[1], max(-lim[1], t1))
        q0, q1, w0, w1 = self._y.tolist()
        self._y[:] = step_period(
            self._packed, q0, q1, w0, w1, a0, a1, self.dt, self.plant.substeps, i, self._arrays
        )
        self._k += 1


def _bits(r: RigReading) -> tuple[float, bytes, bytes, bytes]:
    """A reading as exact bits (so -0.0 differs from 0.0 and NaN equals its own bits)."""
    return (
        r.stamp,
        np.asarray(r.q, dtype=np.float64).tobytes(),
        np.asarray(r.qd, dtype=np.float64).tobytes(),
        np.asarray(r.f_h, dtype=np.float64).tobytes(),
    )


def _pair(patient: str, seed: int, window: float) -> tuple[SimulatedRig, ReferenceRig]:
    plant = PlantParams(arm=TRUE_ARM)
    exercise = build_trajectory(Exercise())
    model = PATIENTS[patient]
    fast = SimulatedRig(plant, model, exercise, dt=DT, seed=seed, window=window)
    ref = ReferenceRig(plant, model, exercise, dt=DT, seed=seed, window=window)
    return fast, ref


@settings(max_examples=12, deadline=None)
@given(
    patient=st.sampled_from(sorted(PATIENTS)),
    seed=st.integers(0, 2**32 - 1),
    window=st.sampled_from([0.25, 0.5, 0.777]),
    toggles=st.lists(st.integers(0, TICKS - 1), max_size=10),
    extra_reads=st.lists(st.integers(0, TICKS - 1), max_size=10),
    skipped_reads=st.lists(st.integers(0, TICKS - 1), max_size=10),
    bad_torques=st.lists(st.integers(0, TICKS - 1), max_size=5),
    scale=st.sampled_from([0.0, 3.0, 60.0]),
)
def test_every_reading_is_bit_identical_to_the_function_by_function_plant(
    patient: str,
    seed: int,
    window: float,
    toggles: list[int],
    extra_reads: list[int],
    skipped_reads: list[int],
    bad_torques: list[int],
    scale: float,
) -> None:
    """Random torques (some saturating at ``scale = 60`` N·m, some NaN or infinite),
    enable/disable toggles, reads repeated or skipped between writes, over windows of a
    fraction of a second: the first reading comes before any write, many ticks are the
    last or first of a window."""
    fast, ref = _pair(patient, seed, window)
    torques = np.random.default_rng(seed).normal(0.0, scale, (TICKS, 2))
    for n, k in enumerate(bad_torques):
        torques[k, n % 2] = (math.nan, math.inf, -math.inf)[n % 3]
    toggle, extra, skip = set(toggles), set(extra_reads), set(skipped_reads)
    enabled = True
    fast.enable()
    ref.enabled = True
    for k in range(TICKS):
        if k in toggle:
            enabled = not enabled
            if enabled:
                fast.enable()
            else:
                fast.disable()
            ref.enabled = enabled
            assert fast.enabled is enabled
        for _ in range((k not in skip) + (k in extra)):
            assert _bits(fast.read()) == _bits(ref.read()), f"tick {k}"
        fast.write(torques[k])
        ref.write(torques[k])
    assert _bits(fast.read()) == _bits(ref.read())
    assert fast.time == TICKS * DT


def test_the_next_force_is_precomputed_inside_a_window_not_across_its_end() -> None:
    """After a write the next step's force is ready unless that step opens a new window
    (whose drive is not loaded yet); either way the reading equals the reference."""
    fast, ref = _pair("mixed", 3, 0.25)
    fast.enable()
    ref.enabled = True
    tau = np.array([1.0, -0.5])
    ready: list[bool] = []
    for _ in range(600):
        assert _bits(fast.read()) == _bits(ref.read())
        fast.write(tau)
        ref.write(tau)
        ready.append(fast._ready == round(fast.time / DT))
    # steps 250 and 500 open windows: not precomputed; every other one is
    assert [k + 1 for k, r in enumerate(ready) if not r] == [250, 500]


def test_readings_do_not_share_memory() -> None:
    """Each reading owns its arrays: a later tick (or a caller writing into one) changes no
    earlier reading."""
    fast, _ = _pair("mixed", 1, 0.5)
    fast.enable()
    first = fast.read()
    kept = _bits(first)
    fast.write(np.array([5.0, 5.0]))
    second = fast.read()
    second.q[:] = 99.0
    second.f_h[:] = 99.0
    assert _bits(first) == kept
    assert not np.shares_memory(first.q, second.q)
    assert not np.shares_memory(first.qd, first.f_h)
