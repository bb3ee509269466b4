"""What-if replays run in one separate worker process, bounded in wall time and CPU time.

The simulator's compiled loop holds the interpreter lock for the whole run; in the server's
own process it would stall every other request and the telemetry ingest. So a replay runs
in a child process (``spawn``: nothing of the server's state is inherited) that opens the
database itself, loads the session, fits the patient and simulates. The server's side only
sends ids and parameters and receives a small JSON-ready dict.

Bounds: at most one replay at a time on this server (:class:`BusyError` otherwise), one per user
(:class:`UserBusyError`); each job may use ``cpu_s`` seconds of CPU (``RLIMIT_CPU`` in the
worker: beyond it the kernel ends the process) and ``wall_s`` of wall time (the worker is
killed). Either loss is :class:`OverrunError`.

Warm worker: a fresh process spends seconds of CPU on imports and on loading the compiled
simulator before its first replay (tens of seconds on a loaded machine).
:meth:`ReplayPool.prestart` starts the worker in the background and runs :func:`warm` in it
(imports, and a 3 s fit and replay through every compiled function a job uses); the server
calls it at startup (``server.insight.router``), and the pool calls it again after it had to
end an overrunning worker. A job that arrives during the warm-up waits for it, and its wall
time budget starts after it.
"""

from __future__ import annotations

import logging
import os
import threading
from collections import OrderedDict
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from multiprocessing import get_context
from typing import Any

__all__ = [
    "BusyError",
    "OverrunError",
    "ReplayPool",
    "UserBusyError",
    "job",
    "pool",
    "shutdown",
    "warm",
]

log = logging.getLogger("rehab.insight")

#: Defaults: seconds of CPU and of wall time one replay may take.
CPU_S = 60.0
WALL_S = 90.0
#: Seconds of CPU the warm-up may take at least (it has its own bound, not a job's).
WARM_CPU_S = 60.0


class BusyError(Exception):
    """Another replay is running on this server."""


class UserBusyError(Exception):
    """This user already has a replay running."""


class OverrunError(Exception):
    """The replay went over its time or CPU budget (or its worker died)."""


class _AlreadyStartedError(Exception):
    """The worker runs already (no warm-up needed)."""


@contextmanager
def _single_threaded_blas() -> Iterator[None]:
    """The worker inherits the environment at its start: one BLAS thread (the fit's small
    matrices only lose time to thread hand-offs on a busy machine)."""
    keys = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
    old = {k: os.environ.get(k) for k in keys}
    os.environ.update(dict.fromkeys(keys, "1"))
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class ReplayPool:
    """One worker process, one job at a time, with the bounds of the module docstring."""

    def __init__(self, cpu_s: float = CPU_S, wall_s: float = WALL_S) -> None:
        self.cpu_s = cpu_s
        self.wall_s = wall_s
        self._lock = threading.Lock()
        self._users: set[str] = set()
        self._users_lock = threading.Lock()
        self._executor_lock = threading.Lock()
        self._executor: ProcessPoolExecutor | None = None
        self._warming: Future[dict[str, Any]] | None = None
        self._starting: threading.Event | None = None
        self._keep_warm = False
        self._database_url: str | None = None

    def _submit(
        self, fn: Callable[..., dict[str, Any]], *args: Any, warming: bool = False
    ) -> Future[dict[str, Any]]:
        """``_bounded(cpu_s, fn, *args)`` in the worker (started here when there is none,
        with one BLAS thread in its environment: the process starts at its first submit).
        ``warming``: the warm-up, which only a worker of its own gets."""
        with self._executor_lock, _single_threaded_blas():
            if self._executor is None:
                self._executor = ProcessPoolExecutor(max_workers=1, mp_context=get_context("spawn"))
            elif warming:
                raise _AlreadyStartedError()
            cpu_s = max(self.cpu_s, WARM_CPU_S) if warming else self.cpu_s
            future = self._executor.submit(_bounded, cpu_s, fn, *args)
            if warming:
                self._warming = future
            return future

    def prestart(self, database_url: str | None = None) -> threading.Thread | None:
        """Start the worker and warm it (:func:`warm`) in the background, unless it runs
        already; returns at once (the thread that starts it, or ``None``). ``database_url``:
        the database the replays will read (its driver is imported too). From then on the
        pool warms a new worker again after it had to end one."""
        if database_url is not None:
            self._database_url = database_url
        with self._executor_lock:
            self._keep_warm = True
            if self._executor is not None or self._starting is not None:
                return None
            starting = self._starting = threading.Event()
        thread = threading.Thread(
            target=self._warm, args=(starting,), name="what-if warm-up", daemon=True
        )
        thread.start()
        return thread

    def _warm(self, starting: threading.Event) -> None:
        try:
            self._submit(warm, self._database_url, warming=True)
        except _AlreadyStartedError:
            pass
        except Exception:  # the next job starts a worker (cold) and says what is wrong
            log.warning("could not start the what-if worker", exc_info=True)
        finally:
            with self._executor_lock:
                if self._starting is starting:
                    self._starting = None
            starting.set()

    def warmed(self, timeout: float | None = None) -> dict[str, Any] | None:
        """Wait for a running warm-up (at most ``timeout`` s); its result (``wall_s``,
        ``cpu_s`` in the worker), or ``None`` when there is none or it failed or is late."""
        future = self._warming
        if future is None:
            return None
        try:
            return future.result(timeout=timeout)
        except FutureTimeout:
            return None
        except Exception:  # a warm-up that failed leaves a cold worker (or a broken pool)
            return None

    def _after_warm_up(self) -> None:
        """Wait (at most ``wall_s``) for a warm-up still running, so that a job's wall time
        budget does not include it; a warm-up that killed its worker takes the pool with it."""
        starting = self._starting
        if starting is not None:  # a warm-up about to be submitted: wait for it
            starting.wait(timeout=self.wall_s)
        warming = self._warming
        if warming is None:
            return
        try:
            warming.result(timeout=self.wall_s)
        except FutureTimeout:
            pass  # the job queues behind it
        except BrokenProcessPool:
            self._discard()
        except Exception:  # a warm-up that failed in Python leaves a cold worker
            pass
        with self._executor_lock:
            if self._warming is warming:
                self._warming = None

    def _rewarm(self) -> None:
        """After ending a worker: start and warm the next one if the pool keeps one warm."""
        if self._keep_warm:
            self.prestart()

    def _discard(self) -> None:
        """Kill the worker (a job overran) and forget the pool."""
        with self._executor_lock:
            executor, self._executor = self._executor, None
            self._warming = None
        if executor is None:
            return
        for process in list(getattr(executor, "_processes", {}).values()):
            process.kill()
        executor.shutdown(wait=False, cancel_futures=True)

    def run(self, user: str, fn: Callable[..., dict[str, Any]], *args: Any) -> dict[str, Any]:
        """``fn(*args)`` in the worker with the CPU bound applied there; raises
        :class:`UserBusyError`, :class:`BusyError` or :class:`OverrunError`."""
        with self._users_lock:
            if user in self._users:
                raise UserBusyError(user)
            self._users.add(user)
        try:
            if not self._lock.acquire(blocking=False):
                raise BusyError()
            try:
                self._after_warm_up()
                future = self._submit(fn, *args)
                try:
                    return future.result(timeout=self.wall_s)
                except FutureTimeout as exc:
                    self._discard()
                    self._rewarm()
                    raise OverrunError(f"the replay took longer than {self.wall_s:g} s") from exc
                except BrokenProcessPool as exc:
                    self._discard()
                    self._rewarm()
                    raise OverrunError(
                        f"the replay went over its {self.cpu_s:g} s of CPU (or its worker died)"
                    ) from exc
            finally:
                self._lock.release()
        finally:
            with self._users_lock:
                self._users.discard(user)

    def shutdown(self) -> None:
        """End the worker and do not warm another."""
        self._keep_warm = False
        self._discard()


def _bounded(cpu_s: float, fn: Callable[..., dict[str, Any]], *args: Any) -> dict[str, Any]:
    """Run ``fn`` with a soft CPU limit of ``cpu_s`` more seconds (runs in the worker)."""
    import resource

    used = resource.getrusage(resource.RUSAGE_SELF)
    spent = used.ru_utime + used.ru_stime
    _, hard = resource.getrlimit(resource.RLIMIT_CPU)
    soft = int(spent + cpu_s) + 1
    if hard != resource.RLIM_INFINITY:
        soft = min(soft, hard)
    resource.setrlimit(resource.RLIMIT_CPU, (soft, hard))
    try:
        return fn(*args)
    finally:
        resource.setrlimit(resource.RLIMIT_CPU, (hard, hard))


_POOL: list[ReplayPool] = []


def pool() -> ReplayPool:
    """The server process's replay pool (made on first use)."""
    if not _POOL:
        _POOL.append(ReplayPool())
    return _POOL[0]


def shutdown() -> None:
    """At the end of a server process: end the replay worker (its warm-up may run for tens
    of seconds, and a worker outlived ``rehab server`` with ~230 MB). multiprocessing's
    resource tracker then ends with the process: the worker no longer holds it open."""
    if _POOL:
        _POOL[0].shutdown()


# --------------------------------------------------------------------------- the job

#: Fits kept in the worker (by database, session and stored span): another ``a_h`` for
#: the same session only re-runs the simulator.
_FITS: OrderedDict[tuple[str, str, int, int], tuple[Any, dict[str, Any]]] = OrderedDict()
_FIT_CACHE = 4


def job(database_url: str, session_id: str, params: dict[str, Any]) -> dict[str, Any]:
    """Fit the session's patient (or take the cached fit) and replay it with ``params``
    (a :class:`~controller.law.LawParams` dict). Runs in the worker; returns the comparison
    of :func:`server.insight.whatif.compare`, ``{"error": ...}`` when the session cannot be
    replayed, and the CPU and wall seconds it took under ``timing``."""
    import resource
    import time

    from controller.law import ParameterError
    from controller.paths.trajectories import TrajectoryError
    from controller.protocol.messages import Exercise
    from server.db import Database
    from server.insight.simdata import law_params
    from server.insight.whatif import (
        FitError,
        compare,
        fit_patient,
        recorded_metrics,
        without_samples,
    )
    from server.sessions.models import TherapySession

    wall0 = time.perf_counter()
    cpu0 = resource.getrusage(resource.RUSAGE_SELF)
    db = Database(database_url)
    try:
        with db.sessions() as s:
            row = s.get(TherapySession, session_id)
            if row is None:
                return {"error": "session not found", "status": 404}
            key = (database_url, session_id, int(row.samples_stored), int(row.last_seq or -1))
            exercise = Exercise.model_validate(row.exercise)
            entry = _FITS.get(key)
            cached = entry is not None
            if entry is None:
                samples = summaries(s, session_id)
                try:
                    full = fit_patient(samples, exercise)
                except FitError as exc:
                    return {"error": str(exc), "status": 422}
                del samples
                entry = (without_samples(full), recorded_metrics(full))
                del full
                _FITS[key] = entry
                while len(_FITS) > _FIT_CACHE:
                    _FITS.popitem(last=False)
            fit, recorded = entry
    finally:
        db.engine.dispose()
    fitted_s = time.perf_counter() - wall0
    try:
        result = compare(fit, law_params(params), recorded)
    except (TrajectoryError, ParameterError) as exc:
        # the rig would refuse this exercise with these regions (e.g. a wider a_h moves a_t,
        # and the path must keep it clear of the arm's reach): say so, as the rig would
        return {"error": f"the rig would refuse this exercise with these parameters: {exc}",
                "status": 422}  # fmt: skip
    cpu1 = resource.getrusage(resource.RUSAGE_SELF)
    result["timing"] = {
        "wall_s": time.perf_counter() - wall0,
        "fit_wall_s": fitted_s,
        "cpu_s": (cpu1.ru_utime + cpu1.ru_stime) - (cpu0.ru_utime + cpu0.ru_stime),
        "fit_cached": cached,
    }
    return result


def summaries(db: Any, session_id: str) -> Any:
    """The session's stored 50 Hz summaries (``server.sessions.store``) in order: every
    ``SUMMARY_STRIDE``-th sample of each chunk, without the extra last sample each chunk
    keeps (so the rate stays uniform). What the fit and the recorded metrics read: a 30-minute
    session is 90 000 points instead of 1.8 million samples to decode."""
    import numpy as np

    from server.sessions.service import summary_samples

    data = summary_samples(db, session_id)
    if data.size > 2:
        gaps = np.diff(data["t"])
        typical = float(np.median(gaps))
        keep = np.ones(data.size, dtype=bool)
        keep[:-1] = gaps >= 0.5 * typical  # an extra last sample sits just before the next
        data = data[keep]
    return data


def warm(database_url: str | None = None) -> dict[str, Any]:
    """Make this worker warm (runs in it): import what a job imports (and the driver of
    ``database_url``, without connecting) and fit and replay a 3 s simulated session, which
    loads every compiled function a job runs (phase tracker, law, plant loop, open-loop
    force). Returns ``wall_s`` and ``cpu_s`` it took."""
    import resource
    import time

    wall0 = time.perf_counter()
    cpu0 = resource.getrusage(resource.RUSAGE_SELF)
    from controller.law.presets import STAGE_PRESETS
    from controller.protocol.messages import Exercise
    from controller.sim import patients as pt
    from controller.sim.scenarios import simulate
    from controller.sim.telemetry import samples_from_sim
    from server.db import Database
    from server.insight.simdata import law_params
    from server.insight.whatif import compare, fit_patient
    from server.sessions.models import TelemetryChunk, TherapySession
    from server.sessions.store import read_summary, summarise

    del TelemetryChunk, TherapySession  # imported for their mappers
    if database_url:
        Database(database_url).engine.dispose()
    exercise = Exercise(duration=3.0)
    law = law_params(STAGE_PRESETS[2].params.to_dict())
    recorded = samples_from_sim(simulate(law, exercise.path(), pt.IntentFollowing(), duration=3.0))
    read_summary(summarise(recorded[:1000]))
    compare(fit_patient(recorded, exercise), law.replace(a_h=1.5 * law.a_h))
    cpu1 = resource.getrusage(resource.RUSAGE_SELF)
    return {
        "wall_s": time.perf_counter() - wall0,
        "cpu_s": (cpu1.ru_utime + cpu1.ru_stime) - (cpu0.ru_utime + cpu0.ru_stime),
    }
