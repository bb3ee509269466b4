"""A simulator run as telemetry samples: the rows of :data:`controller.sim.loop.COLUMNS`
(one per control period, or per ``log_every`` periods) as
:data:`~controller.protocol.telemetry.SAMPLE_DTYPE` samples, filled the way the rig's runtime
fills its own: the *measured* force as ``f_h``, the stop latched in the flags. So a
simulated run is measured by the one analytics layer (:mod:`controller.analysis`) like a
stored session, and a what-if replay is compared with the recording it replays."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from controller.protocol.telemetry import (
    FLAG_FORCE_LIMIT,
    FLAG_SESSION,
    FLAG_STOPPED,
    FLAG_TORQUE_LIMIT,
    SAMPLE_DTYPE,
)
from controller.sim.loop import COL
from controller.sim.scenarios import SimResult

__all__ = ["samples_from_sim", "stop_index"]


def samples_from_sim(result: SimResult, *, t0: float = 0.0, first_seq: int = 0) -> NDArray[np.void]:
    """The log of ``result`` as telemetry samples: times ``t0 + t`` (s), ``seq`` from
    ``first_seq`` (one per log row), the session flag on every sample and the stop flag
    from the sample where the simulator latched a stop."""
    log = result.log
    n = log.shape[0]
    out = np.zeros(n, dtype=SAMPLE_DTYPE)
    out["seq"] = np.arange(first_seq, first_seq + n, dtype=np.uint64)
    out["t"] = t0 + log[:, COL["t"]]
    for name, col in (
        ("q", "q0"),
        ("qd", "qd0"),
        ("x", "x0"),
        ("x_des", "xs0"),
        ("f_h", "fm0"),
        ("f_allowed", "fa0"),
        ("tau", "tau0"),
    ):
        i = COL[col]
        out[name] = log[:, i : i + 2]
    out["region"] = log[:, COL["region"]].astype(np.uint8)
    out["sector"] = log[:, COL["sector"]].astype(np.uint8)
    out["k_p"] = log[:, COL["kappa"]]
    out["w"] = log[:, COL["w"]]
    flags = np.full(n, FLAG_SESSION, dtype=np.uint16)
    flags[log[:, COL["stopped"]] != 0] |= FLAG_STOPPED
    flags[(log[:, COL["tsat"]] != 0) | (log[:, COL["asat"]] != 0)] |= FLAG_TORQUE_LIMIT
    flags[log[:, COL["fsat"]] != 0] |= FLAG_FORCE_LIMIT
    out["flags"] = flags
    return out


def stop_index(result: SimResult) -> int | None:
    """Index of the first log row with a latched stop, or ``None``."""
    stopped = np.flatnonzero(result.log[:, COL["stopped"]] != 0)
    return int(stopped[0]) if stopped.size else None
