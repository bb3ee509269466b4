"""A rig from its rig file, ready for the runtime: real devices, or the HIL bench's
simulated ones (``simulate``), configured and homed, with the limits the file sets."""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType

from controller.hardware.driver import CanopenRigDriver, hardware_rig
from controller.hardware.rigfile import RigFile, load_rig_file
from controller.hardware.twin.bench import HilBench
from controller.runtime.core import RuntimeLimits
from controller.runtime.rig import HardwareRig

#: How long a read waits for the bench's simulated drives to answer a SYNC (s): they share
#: the interpreter with the loop, so on a loaded desktop the loop runs slower (overruns
#: counted) rather than on stale feedback; a rig's drives answer within half a period.
BENCH_ANSWER_WAIT_S = 0.05


def runtime_limits(rig: RigFile, **overrides: object) -> RuntimeLimits:
    """The runtime's own limits from the rig file's ``[safety]``; drive data goes stale
    (no new TPDO) after as many ticks as the force sensor's ``stale_ticks`` (at least 5)."""
    s = rig.safety
    values: dict[str, object] = {
        "stale_s": max(5, rig.force_sensor.stale_ticks) / rig.rate_hz,
        "torque": rig.torque_limits(),
        "speed": s.speed,
        "force": s.force,
        "torque_rate": s.torque_rate,
        "watchdog_s": s.watchdog_s,
    }
    values.update(overrides)
    return RuntimeLimits(**values)  # type: ignore[arg-type]


@dataclass
class HardwareSetup:
    """The rig file, its driver, the runtime's rig over it and, when simulated, the bench."""

    rig_file: RigFile
    driver: CanopenRigDriver
    rig: HardwareRig
    bench: HilBench | None = None
    closed: bool = field(default=False)

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        with contextlib.suppress(Exception):
            self.rig.disable()
        with contextlib.suppress(Exception):
            self.driver.shutdown()
        if self.bench is not None:
            self.bench.close()

    def __enter__(self) -> HardwareSetup:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def open_hardware(
    source: RigFile | str | Path,
    *,
    simulate: bool = False,
    patient: str = "passive",
    seed: int = 0,
    home: bool = False,
    stale_ticks: int | None = None,
    physical: RigFile | None = None,
) -> HardwareSetup:
    """Configure and home the rig of ``source`` (a rig file or its path); ``simulate``
    runs it against the bench's simulated devices; ``stale_ticks`` overrides the force
    sensor's freshness limit (the bench shares one interpreter with the loop: on a loaded
    desktop its replies can lag a few ticks); ``physical`` is the rig the bench simulates
    when it differs from the file the controller is given (a wrong calibration). Raises
    with the reason in words when a device is missing, refuses its configuration, or the
    rig is not homed."""
    rig_file = source if isinstance(source, RigFile) else load_rig_file(source)
    if stale_ticks is not None:
        sensor = rig_file.force_sensor.model_copy(update={"stale_ticks": stale_ticks})
        rig_file = rig_file.model_copy(update={"force_sensor": sensor})
    bench = HilBench(physical or rig_file, patient=patient, seed=seed) if simulate else None
    try:
        driver = CanopenRigDriver(
            rig_file,
            bus=bench.controller_bus if bench else None,
            sensor_address=bench.sensor_address if bench else None,
            answer_wait_s=BENCH_ANSWER_WAIT_S if bench else None,
        )
        try:
            rig = hardware_rig(driver)  # refuses a kinematics the runtime cannot drive
            driver.configure()
            driver.home(run=home)
        except BaseException:
            with contextlib.suppress(Exception):
                driver.shutdown()
            raise
    except BaseException:
        if bench is not None:
            bench.close()
        raise
    return HardwareSetup(rig_file, driver, rig, bench)
