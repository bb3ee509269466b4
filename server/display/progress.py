"""How far through the exercise the patient is, from the samples alone (pure, numpy only).

The rig streams no repetition counter; the desired point's place along the path says it.
:class:`Progress` follows the desired point from sample to sample: its nearest point on the
path (searched near the previous one, so a figure eight's crossing is not a jump), unwrapped
around a closed path (a line: the index distance travelled, there and back being one
repetition). The approach from where the hand was is not counted: counting starts within
:data:`ON_PATH_M` of the path's start (at most 0.1 s of the approach's end, at its 5 cm/s,
counts as exercise time).
The exercise time on the path is ``∫ w dt`` (the law's clock, which slows in the safety
stop's region), so the time left of a timed exercise does not run while the exercise pauses.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

#: A desired point farther than this from the path (m) is on its approach, not the path.
ON_PATH_M = 0.005


@dataclass
class Progress:
    """Repetitions and exercise time of one session, fed its samples in order."""

    points: NDArray[np.float64]  # (n, 2) the path once around (a line: end to end), m
    closed: bool
    period: float  # s per repetition
    repetitions: int | None = None
    duration: float | None = None  # s on the path
    steps: float = 0.0  # path points travelled (signed around a closed path)
    tau: float = 0.0  # s of exercise time on the path
    in_free: float = 0.0  # s in H-DR (region 0)
    total: float = 0.0  # s of session samples seen
    _index: int = -1
    _t: float = field(default=float("nan"))
    last_seq: int = -1

    def feed(self, samples: NDArray[np.void]) -> None:
        """Add samples (records with ``seq, t, x_des, region`` and ``w`` when there is one)
        newer than the last fed."""
        n = len(self.points)
        window = max(2, n // 8)
        # Stored summaries carry no w: their clock runs outside the safety stop's region.
        has_w = "w" in (samples.dtype.names or ())
        for s in samples:
            seq = int(s["seq"])
            if seq <= self.last_seq:
                continue
            self.last_seq = seq
            t = float(s["t"])
            dt = t - self._t if np.isfinite(self._t) else 0.0
            self._t = t
            dt = dt if 0.0 < dt < 1.0 else 0.0  # a gap (or the first sample) counts nothing
            self.total += dt
            region = int(s["region"])
            if region == 0:
                self.in_free += dt
            d = np.hypot(*(self.points - np.asarray(s["x_des"], dtype=np.float64)).T)
            if self._index < 0:
                # Counting starts at the path's start, where the approach ends (a figure
                # eight's start is its crossing: the approach may run along its other
                # branch, so anywhere else on the path does not count).
                if d[0] > ON_PATH_M:
                    continue
                nearest = 0
            else:
                offsets = np.arange(-window, window + 1)
                near = (self._index + offsets) % n if self.closed else self._index + offsets
                if not self.closed:
                    near = near[(near >= 0) & (near < n)]
                nearest = int(near[int(np.argmin(d[near]))])
                self.tau += dt * (max(0.0, float(s["w"])) if has_w else float(region < 2))
            if self._index >= 0:
                step = nearest - self._index
                if self.closed:
                    step = (step + n // 2) % n - n // 2
                    self.steps += step
                else:
                    self.steps += abs(step)
            self._index = nearest

    @property
    def laps(self) -> float:
        """Repetitions done, fractional."""
        n = len(self.points)
        per = n if self.closed else 2 * (n - 1)
        return max(0.0, self.steps) / per if per > 0 else 0.0

    @property
    def done(self) -> int:
        """Whole repetitions done (never more than asked for)."""
        done = int(self.laps + 0.02)  # the desired point rests a hair before the end
        return min(done, self.repetitions) if self.repetitions is not None else done

    def time_left(self) -> float | None:
        """Seconds of exercise left (``None`` for an exercise that runs until stopped)."""
        if self.duration is not None:
            return max(0.0, self.duration - self.tau)
        if self.repetitions is not None:
            return max(0.0, (self.repetitions - self.laps) * self.period)
        return None
