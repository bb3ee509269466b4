"""The hardware-shaped rig backend, behind a stand-in device driver (the only fake: we have
no rig here)."""

from __future__ import annotations

import math

import numpy as np

from controller.arm.planar2 import TwoLinkParams
from controller.runtime.rig import HardwareCalibration, HardwareRig


class Driver:
    """Counts from a known motion, a load cell reading a known force, currents recorded."""

    def __init__(self) -> None:
        self.stamp = 0.0
        self.q = np.array([0.3, 1.2])
        self.rate = np.array([0.5, -0.25])
        self.currents: list[np.ndarray] = []
        self.power = False

    def read_raw(self) -> tuple[float, np.ndarray, np.ndarray]:
        self.stamp += 1e-3
        self.q = self.q + self.rate * 1e-3
        counts = np.round(self.q * 100_000).astype(np.int64)
        volts = np.array([2.0, 0.0, 0.0, 0.0, 0.0, 0.0])  # 2 V on channel 0 = 10 N along x
        return self.stamp, counts, volts

    def write_current(self, amps: np.ndarray) -> None:
        self.currents.append(np.asarray(amps))

    def set_power(self, on: bool) -> None:
        self.power = on


CAL = HardwareCalibration(
    counts_per_rad=(100_000.0, 100_000.0),
    force_matrix=((5.0, 0, 0, 0, 0, 0), (0, 5.0, 0, 0, 0, 0)),
    torque_constant=(0.5, 0.25),
    velocity_cutoff=50.0,
)


def test_units_velocity_and_force_frame() -> None:
    driver = Driver()
    rig = HardwareRig(driver, CAL, TwoLinkParams())
    rig.enable()
    assert driver.power and rig.enabled
    for _ in range(300):
        reading = rig.read()
    assert np.allclose(reading.q, driver.q, atol=2e-5)
    assert np.allclose(reading.qd, driver.rate, rtol=0.02)  # the low-pass has settled
    angle = float(driver.q[0] + driver.q[1])
    assert np.allclose(reading.f_h, [10 * math.cos(angle), 10 * math.sin(angle)], atol=1e-3)
    rig.write(np.array([1.0, 1.0]))
    assert np.allclose(driver.currents[-1], [2.0, 4.0])
    rig.disable()
    assert np.allclose(driver.currents[-1], 0.0)
    assert not rig.enabled
