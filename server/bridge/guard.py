"""Defence in depth behind the bus's access control: what the bridge checks in what a rig
says before it can touch a session. Pure logic, no I/O (``server.bridge.service`` counts and
logs what these refuse).

The ACL (``controller.protocol.acl``) already lets a rig publish only on its own keys; these
checks hold even against a rig whose own certificate was stolen, or a bus run without TLS:

* a telemetry frame must name the rig of the key it came on;
* every frame, status and event must continue the rig's own sequence numbers
  (:class:`SequenceClock`): nothing may start more than a status period's worth of samples
  (:func:`ahead_limit`) beyond the newest sequence number the rig has shown, plus what the
  rig's clock can have advanced since then in real time. A real rig's frames follow one
  another and its status comes 5 times per second, so its messages never lead by more;
* whether a state-changing event is the rig's own is decided against its status
  (:mod:`server.bridge.tracker`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: Events that change a session's state.
STATE_EVENTS = ("session_ended", "safety_stop", "emergency_stop", "fault")
#: The rig's status period (s): 5 Hz (``controller.runtime.link.Sender``).
STATUS_PERIOD_S = 0.2
#: Samples of one telemetry frame (50 ms at 1 kHz).
FRAME_SAMPLES = 50
#: Rates a rig may claim (Hz): below, the law's own 1 kHz is assumed; above, it is clamped.
RATE_MIN_HZ, RATE_MAX_HZ = 1000.0, 10_000.0
#: How much faster than real time a rig's sequence may run (clock drift, bursts), a factor.
DRIFT = 1.25


def ahead_limit(rate_hz: float | None) -> int:
    """Samples a message may lead the newest sequence number known of its rig at once: one
    status period at the rig's rate (1 kHz until a status says, at most 10 kHz) plus a
    frame: 250 at 1 kHz."""
    rate = rate_hz if rate_hz is not None and math.isfinite(rate_hz) else RATE_MIN_HZ
    rate = min(RATE_MAX_HZ, max(RATE_MIN_HZ, rate))
    return math.ceil(rate * STATUS_PERIOD_S) + FRAME_SAMPLES


@dataclass
class SequenceClock:
    """The newest sequence number a rig has shown (``newest``, at monotonic ``at`` s) and
    the furthest a message may start beyond it: :func:`ahead_limit` plus what the rig's
    clock can have advanced since (``rate_hz`` × elapsed × :data:`DRIFT`)."""

    newest: int = -1
    at: float = 0.0
    rate_hz: float = RATE_MIN_HZ

    def limit(self, now: float) -> int:
        """The highest sequence number a message may start at, at monotonic ``now``."""
        rate = min(RATE_MAX_HZ, max(RATE_MIN_HZ, self.rate_hz))
        elapsed = max(0.0, now - self.at)
        return self.newest + ahead_limit(rate) + math.ceil(rate * elapsed * DRIFT)

    def ahead(self, first_seq: int, now: float) -> bool:
        """Whether a message starting at ``first_seq`` leads the rig by too much (never
        before the rig has shown a sequence number)."""
        return self.newest >= 0 and first_seq > self.limit(now)

    def saw(self, last_seq: int, now: float) -> None:
        """The rig showed ``last_seq`` (an accepted frame's last sample, a status)."""
        if last_seq > self.newest:
            self.newest, self.at = last_seq, now


def frame_violation(
    key_rig: str, frame_rig: str, first_seq: int, clock: SequenceClock | None, now: float
) -> str | None:
    """Why a frame must be dropped (``"rig-mismatch"``, ``"seq-ahead"``), or ``None``.
    ``clock``: the rig's, ``None`` while no status of it has been heard (then only the rig
    name is checked: a server back after a long absence does not refuse the stream)."""
    if frame_rig != key_rig:
        return "rig-mismatch"
    if clock is not None and clock.ahead(first_seq, now):
        return "seq-ahead"
    return None
