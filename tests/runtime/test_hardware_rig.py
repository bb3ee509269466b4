"""The hardware-shaped rig backend, behind a stand-in device driver (the only fake: we have
no rig here)."""

from __future__ import annotations

import math
import threading
import time

import numpy as np

from controller.arm.planar2 import TwoLinkParams
from controller.law.presets import SIM_DEFAULT
from controller.protocol import Exercise
from controller.runtime.core import ControlCore, State
from controller.runtime.limits import RuntimeLimits
from controller.runtime.loop import FixedRateLoop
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


class HangingDriver(Driver):
    """A driver whose reads can hang (a stuck DAQ) or fail (a broken bus)."""

    def __init__(self) -> None:
        super().__init__()
        self.hang = threading.Event()
        self.fail = False

    def read_raw(self) -> tuple[float, np.ndarray, np.ndarray]:
        while self.hang.is_set():
            time.sleep(0.001)
        if self.fail:
            raise OSError("DAQ gone")
        return super().read_raw()


def _powered(driver: Driver) -> bool:
    return driver.power  # read afresh: another thread changes it


def _hardware_core(driver: Driver) -> tuple[ControlCore, HardwareRig]:
    rig = HardwareRig(driver, CAL, TwoLinkParams())
    exercise = Exercise()
    core = ControlCore("rig-h", rig, SIM_DEFAULT.replace(a_h=0.03), exercise,
                       limits=RuntimeLimits(watchdog_s=0.05, stale_s=1.0))  # fmt: skip
    core.warm_up()
    rig.enable()
    return core, rig


def test_a_hung_driver_loses_motor_power_through_the_watchdog() -> None:
    """The red team's case: on hardware the motors kept their last command when the loop
    stopped. Now the watchdog thread cuts power: zero current, then power off."""
    driver = HangingDriver()
    core, rig = _hardware_core(driver)
    loop = FixedRateLoop(core, 1000.0, manage_gc=False)
    loop.start()
    try:
        deadline = time.monotonic() + 5.0
        while core.ticks < 100 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert _powered(driver)
        driver.hang.set()
        deadline = time.monotonic() + 5.0
        while _powered(driver) and time.monotonic() < deadline:
            time.sleep(0.005)
        assert not _powered(driver) and not rig.enabled
        assert np.allclose(driver.currents[-1], 0.0)
    finally:
        driver.hang.clear()
        loop.stop()
        loop.join(2.0)


def test_a_failing_driver_is_switched_off_at_once() -> None:
    driver = HangingDriver()
    core, _ = _hardware_core(driver)
    for _ in range(50):
        core.tick()
    driver.fail = True
    core.tick()
    assert not driver.power and np.allclose(driver.currents[-1], 0.0)
    assert core.state is State.STOPPED and "rig read failed" in core.stop_reason
    for _ in range(10):
        core.tick()  # the loop goes on, commanding nothing
    assert core.ticks == 61
