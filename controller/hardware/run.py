"""A rig from its rig file, ready for the runtime: real devices, or the HIL bench's
simulated ones (``simulate``), configured and homed, with the limits the file sets."""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType

import can

from controller.hardware.driver import CanopenRigDriver, hardware_rig
from controller.hardware.rigfile import RigFile, load_rig_file
from controller.hardware.twin.bench import HilBench
from controller.hardware.twin.host import BenchProcess
from controller.runtime.limits import RuntimeLimits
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
    bench_process: BenchProcess | None = None
    closed: bool = field(default=False)

    @property
    def simulated(self) -> bool:
        """The devices are the HIL bench's."""
        return self.bench is not None or self.bench_process is not None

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
        if self.bench_process is not None:
            self.bench_process.close()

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
    process: bool = False,
    patient: str = "passive",
    seed: int = 0,
    home: bool = False,
    stale_ticks: int | None = None,
    physical: RigFile | None = None,
) -> HardwareSetup:
    """Configure and home the rig of ``source`` (a rig file or its path); ``simulate``
    runs it against the bench's simulated devices, in a process of their own with
    ``process`` (as ``rehab controller --simulate-hardware`` does: the loop then runs at
    the rig's rate) or in this interpreter (the tests' handles on the devices' insides);
    ``stale_ticks`` overrides the force sensor's freshness limit; ``physical`` is the rig
    the bench simulates when it differs from the file the controller is given (a wrong
    calibration). Raises with the reason in words when a device is missing, refuses its
    configuration, or the rig is not homed."""
    rig_file = source if isinstance(source, RigFile) else load_rig_file(source)
    if stale_ticks is not None:
        sensor = rig_file.force_sensor.model_copy(update={"stale_ticks": stale_ticks})
        rig_file = rig_file.model_copy(update={"force_sensor": sensor})
    bench: HilBench | None = None
    host: BenchProcess | None = None
    bus: can.BusABC | None = None
    sensor_address: tuple[str, int] | None = None
    if simulate and process:
        host = BenchProcess(physical or rig_file, patient=patient, seed=seed)
        bus, sensor_address = host.controller_bus, host.sensor_address
    elif simulate:
        bench = HilBench(physical or rig_file, patient=patient, seed=seed)
        bus, sensor_address = bench.controller_bus, bench.sensor_address
    try:
        driver = CanopenRigDriver(
            rig_file,
            bus=bus,
            sensor_address=sensor_address,
            answer_wait_s=BENCH_ANSWER_WAIT_S if simulate else None,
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
        for device in (bench, host):
            if device is not None:
                device.close()
        raise
    return HardwareSetup(rig_file, driver, rig, bench, host)
