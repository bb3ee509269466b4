"""The limits the runtime enforces on its own, whatever the law or the server says: torque,
speed, force, staleness, the stops' fades and braking, the watchdog."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class RuntimeLimits:
    """Limits the runtime enforces on its own, whatever the law or the server says.

    torque : N·m per joint, clipped on every write.
    speed : m/s of the hand; above it, a safety stop.
    force : N of measured human force; above it for ``force_samples`` periods in a row, a stop.
    stale_s : s without a new sensor stamp before a fault.
    overrun_streak : consecutive overrun periods before a fault.
    link_policy, link_grace_s : what a running session does when the server's liveliness
        disappears: ``stop`` after ``link_grace_s`` seconds without it (default: a server
        restart does not stop the patient), or ``continue`` recording to the journal.
    torque_rate : N·m/s, the fastest a configuration change may move a joint's torque: the
        floor of every configuration fade.
    stop_blend_s : s, shortest and longest fade into a stop (the fade is as long as
        ``torque_rate`` asks, within these bounds).
    hold_speed : m/s; in a stop, above it the damping escalates (its torque by at most
        ``stop_torque_rate`` N·m/s) up to ``damping_max`` (N·s/m; the actuators' limits clip
        the torque), below it the extra damping relaxes at ``damping_rate`` (N·s/m per s).
    stop_grace_s : s after a stop from which a hand still faster than ``speed`` faults to
        torque off, if the robot is feeding it energy or the damping has been at its
        maximum for as long.
    torque_step : N·m, the most any fade (configuration, stop, emergency stop, release)
        or a stop's damping moves a joint's torque in one tick, at any loop rate: a fade
        lasts at least ``15‖Δ‖/(8·torque_step)`` ticks whatever its length in seconds.
    torque_slope : N·m/s, the fastest the torque written to a joint may change (CiA 402's
        torque slope, 0x6087): the last stage of every torque, with ``torque_step`` per tick
        at most; a limited sample is flagged like a saturated one. Power removal is exempt.
    estop_fade_s : s, shortest fade into an emergency stop (longer when ``stop_torque_rate``
        or ``torque_step`` asks, at most the longest stop fade).
    estop_rest_speed, estop_release_force, estop_brake_s, estop_release_s : the emergency
        stop brakes and holds (damping, model compensation, the human force cancelled)
        until the hand has been slower than ``estop_rest_speed`` (m/s) for 20 ms with the
        person's force below ``estop_release_force`` (N), or for ``estop_brake_s`` at most;
        then its torque fades to zero over ``estop_release_s`` at least (and as many ticks
        as ``torque_step`` asks), and motor power is removed with no torque applied.
    watchdog_s : s without a tick before the process's watchdog removes motor power.
    """

    torque: tuple[float, float] = (40.0, 25.0)
    speed: float = 2.0
    force: float = 80.0
    force_samples: int = 5
    stale_s: float = 0.005
    overrun_streak: int = 10
    link_policy: Literal["stop", "continue"] = "stop"
    link_grace_s: float = 10.0
    torque_rate: float = 200.0
    stop_blend_s: tuple[float, float] = (0.02, 0.05)
    hold_speed: float = 0.1
    damping_rate: float = 250.0
    damping_max: float = 400.0
    stop_torque_rate: float = 1000.0
    brake_tau_s: float = 0.05
    stop_grace_s: float = 0.3
    torque_step: float = 1.5
    torque_slope: float = 2000.0
    estop_fade_s: float = 0.005
    estop_rest_speed: float = 0.02
    estop_release_force: float = 10.0
    estop_brake_s: float = 1.0
    estop_release_s: float = 0.2
    watchdog_s: float = 0.25
    #: Accept a ``start`` only for the session the last accepted configuration was for
    #: (the server configures, then starts, in one exchange); ``rehab controller`` sets it.
    start_needs_config: bool = False

    def report(self) -> dict[str, float]:
        """The limits a stop is explained against (sent with each session's start)."""
        return {
            "speed": self.speed,
            "force": self.force,
            "force_samples": self.force_samples,
            "stale_s": self.stale_s,
            "watchdog_s": self.watchdog_s,
            "link_grace_s": self.link_grace_s,
        }

    def __post_init__(self) -> None:
        lo, hi = self.stop_blend_s
        positive = {
            "speed": self.speed,
            "force": self.force,
            "torque_rate": self.torque_rate,
            "hold_speed": self.hold_speed,
            "damping_rate": self.damping_rate,
            "stop_torque_rate": self.stop_torque_rate,
            "brake_tau_s": self.brake_tau_s,
            "watchdog_s": self.watchdog_s,
            "estop_rest_speed": self.estop_rest_speed,
            "torque_step": self.torque_step,
            "torque_slope": self.torque_slope,
            "estop_fade_s": self.estop_fade_s,
            "estop_release_force": self.estop_release_force,
            "estop_brake_s": self.estop_brake_s,
            "estop_release_s": self.estop_release_s,
        }
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"RuntimeLimits.{name} = {value!r} must be finite and > 0")
        if not (0.0 < lo <= hi <= 0.5):
            raise ValueError(
                f"RuntimeLimits.stop_blend_s = {self.stop_blend_s!r} needs 0 < lo ≤ hi ≤ 0.5 s"
            )
        if not all(math.isfinite(t) and t > 0.0 for t in self.torque):
            raise ValueError(f"RuntimeLimits.torque = {self.torque!r} must be finite and > 0")
        if not (0.0 <= self.damping_max < math.inf and 0.0 <= self.stop_grace_s < math.inf):
            raise ValueError("RuntimeLimits.damping_max and stop_grace_s must be finite and ≥ 0")
