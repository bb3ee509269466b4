"""viser servers on demand: one per watched rig (shared by its viewers) and one per reviewed
session (a playback per viewer). Each binds to 127.0.0.1 on an ephemeral port, starts with
its first viewer and stops ``linger_s`` after its last one left (a reload does not rebuild
the scene). The browser never reaches these ports: :mod:`server.viewer.router` relays."""

from __future__ import annotations

import contextlib
import io
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import fields
from typing import Any

import numpy as np
import viser

from controller.law import LawParams, radii
from controller.law.presets import SIM_DEFAULT
from controller.protocol import Exercise, ProtocolError, RigKeys, decode
from controller.protocol.live import LiveState
from server.viewer import geometry as g
from server.viewer.scene import RigScene, ViewSample, panel_text, sample_of

log = logging.getLogger("rehab.viewer")
DEFAULT_ARM = (0.4, 0.4)  # m, used until the rig says otherwise
REPLAY_HZ = 30.0
PROBE_PERIOD_S = 1000.0  # s, the probe's position carries the sample time modulo this


def law_params(values: dict[str, Any] | None) -> LawParams:
    """``LawParams`` from a stored or reported dict (unknown keys ignored)."""
    names = {f.name for f in fields(LawParams) if f.init}
    known = {k: (tuple(v) if isinstance(v, list) else v) for k, v in (values or {}).items()}
    try:
        return SIM_DEFAULT.replace(**{k: v for k, v in known.items() if k in names})
    except (ValueError, TypeError):
        return SIM_DEFAULT


def radii_of(values: dict[str, Any] | None) -> tuple[float, float, float]:
    r = radii(law_params(values))
    return (r.a_h, r.a_r, r.a_t)


class _SameTimestamp:
    """Stands in for the ``time`` module in viser's frame producer, whose only use of it is
    each frame's ``timestampSec`` (``time.perf_counter()``): every frame then carries the
    same one. viser's client paces the frames it receives to the spacing of those
    timestamps (a jitter buffer for smooth playback: a frame that comes early after a late
    one waits, until it is 100 ms behind). A live monitor wants the newest state on screen
    instead, and with equal timestamps the client applies each frame as it arrives
    (``WebsocketClientWorker.ts``: no delta to reproduce). On the loaded 2-core test machine
    this moved tick → page little (p50 66 → 46–60 ms, within the shared load's noise): there
    the page's main thread, busy drawing in software, holds frames back more than the pacing."""

    @staticmethod
    def perf_counter() -> float:
        return 0.0

    def __getattr__(self, name: str) -> Any:
        return getattr(time, name)


def _unpaced() -> None:
    """Install :class:`_SameTimestamp` in viser's frame producer (once)."""
    from viser.infra import _infra

    if getattr(_infra, "time", None) is time:
        setattr(_infra, "time", _SameTimestamp())  # noqa: B010 (viser does not export it)


def _viser_server(label: str) -> viser.ViserServer:
    _unpaced()
    with contextlib.redirect_stdout(io.StringIO()):  # viser's banner is not for the log
        server = viser.ViserServer(host="127.0.0.1", port=0, label=label, verbose=False)
    server.gui.configure_theme(
        control_layout="floating",
        control_width="medium",
        show_logo=False,
        show_share_button=False,
        brand_color=(46, 157, 91),
    )
    return server


def _aim(server: viser.ViserServer, centre: tuple[float, float]) -> None:
    """Initial camera of new viewers: above and in front of ``centre`` (m), looking at it."""
    cam = server.initial_camera
    cam.position = (centre[0], centre[1] - 0.45, 0.75)
    cam.look_at = (centre[0], centre[1] - 0.03, 0.0)
    cam.up = (0.0, 0.0, 1.0)


def _loop_text(status: Any) -> str:
    if status is None:
        return "no status yet"
    loop = status.loop
    return (
        f"{loop.rate_hz:.0f} Hz · jitter p99 {loop.jitter_p99_us:.0f} µs · "
        f"overruns {loop.overruns} · dropped {loop.dropped_samples} · {status.state}"
    )


class View:
    """Base: a viser server and a count of viewers."""

    def __init__(self, key: str, label: str) -> None:
        self.key = key
        self.server = _viser_server(label)
        self.port = self.server.get_port()
        self.viewers = 0
        self.idle_since: float | None = time.monotonic()
        self._halt = threading.Event()
        #: For benchmarks: the relay appends (Unix s, frame) once it handed a frame to the
        #: browser's connection; None (nothing kept) unless asked for.
        self.tap: deque[tuple[float, bytes | str]] | None = None

    def threads(self) -> list[threading.Thread]:
        """The threads this view runs (viser's server thread and the view's own)."""
        viser_thread = getattr(self.server, "_server_thread", None)  # viser keeps it private
        return [viser_thread] if isinstance(viser_thread, threading.Thread) else []

    def stop(self) -> None:
        """Stop the viser server (its port closes) and wait for the view's threads."""
        threads = self.threads()
        self._halt.set()
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                self.server.stop()
        except Exception:  # already stopping
            log.debug("viser stop failed", exc_info=True)
        _join(threads)


def _join(threads: list[threading.Thread], timeout_s: float = 5.0) -> None:
    """Wait up to ``timeout_s`` (s) in all for ``threads`` to end (never for the caller's)."""
    end = time.monotonic() + timeout_s
    for thread in threads:
        if thread is not threading.current_thread() and thread.ident is not None:
            thread.join(max(0.0, end - time.monotonic()))


class LiveView(View):
    """The live scene of one rig, fed by its latest-state messages (50 Hz) and the bridge's
    status (exercise, parameters, loop health)."""

    def __init__(self, rig: str, bridge: Any, *, probe: bool = False) -> None:
        super().__init__(f"rig:{rig}", f"rig {rig}")
        self.rig = rig
        self.bridge = bridge
        self.scene = RigScene(
            self.server.scene, self.server.gui, title=f"rig {rig}", flush=self.server.flush
        )
        _aim(self.server, (0.0, 0.45))
        # For benchmarks: a hidden scene node whose position carries each drawn state's
        # sample time, ``(wall mod 1000 s, seq, 0)`` (the seq makes every update differ);
        # moving a hidden node costs the page nothing, unlike re-rendering panel text.
        self.probe = (
            self.server.scene.add_frame("/probe", show_axes=False, visible=False) if probe else None
        )
        if probe:
            self.tap = deque(maxlen=20_000)
        self.latest: LiveState | None = None
        self.received = 0
        self.malformed = 0
        self.ages: deque[float] = deque(maxlen=3000)  # s, rig sender → this view, newest
        self._fresh = threading.Event()
        self._sub: Any = None
        self._last_sample: ViewSample | None = None
        if bridge is not None and getattr(bridge, "session", None) is not None:
            self._sub = bridge.session.declare_subscriber(RigKeys(rig).state, self._on_state)
        self._thread = threading.Thread(target=self._run, name=f"viewer-{rig}", daemon=True)
        self._thread.start()

    def _on_state(self, sample: Any) -> None:
        """Zenoh callback: decode, keep the newest, wake the view thread (nothing else)."""
        try:
            message = decode(str(sample.key_expr), sample.payload.to_bytes())
        except ProtocolError:
            self.malformed += 1
            return
        if isinstance(message, LiveState):
            self.latest = message
            self.received += 1
            self.ages.append(time.time() - message.wall)
            self._fresh.set()

    def _status(self) -> Any:
        live = self.bridge.live.get(self.rig) if self.bridge is not None else None
        return live.status if live is not None else None

    def _run(self) -> None:
        """Draw the newest state as soon as it arrives (states that came meanwhile are
        skipped, never queued), then, at 5 Hz, the slow parts."""
        next_slow = 0.0
        last_seq = -1
        while not self._halt.is_set():
            self._fresh.wait(0.2)
            self._fresh.clear()
            try:
                state = self.latest
                if state is not None and state.seq != last_seq:
                    last_seq = state.seq
                    self._show(state)
                now = time.monotonic()
                if now >= next_slow:
                    next_slow = now + 0.2
                    self._slow(state)
            except Exception:
                log.exception("viewer of %s failed on an update", self.rig)

    def _set_reach(self, status: Any, arm: tuple[float, float]) -> None:
        """What the rig's status says it is: an xy gantry (its rectangle, no arm) or a
        two-link arm of links ``arm`` (m; its latest state's, or the default)."""
        if status is not None and getattr(status, "kinematics", "two-link") == "xy":
            self.scene.set_gantry(status.workspace)
        else:
            self.scene.set_arm(*arm)

    def _show(self, state: LiveState) -> None:
        scene = self.scene
        self._set_reach(self._status(), state.arm)
        scene.set_geometry(
            None if scene.exercise is not None else self._exercise(),
            (state.a_h, state.a_r, state.a_t),
        )
        sample = ViewSample(
            wall=state.wall,
            t=state.t,
            seq=state.seq,
            q=state.q,
            x=state.x,
            x_des=state.x_des,
            f_h=state.f_h,
            f_allowed=state.f_allowed,
            region=state.region,
            state=state.state,
            session_id=state.session_id,
        )
        self._last_sample = sample
        with self.server.atomic():  # one state, one frame to the browser
            if self.probe is not None:
                self.probe.position = (state.wall % PROBE_PERIOD_S, float(state.seq), 0.0)
            scene.show(sample)
        self.server.flush()  # now, not at the end of viser's 1/60 s window

    def _exercise(self) -> Exercise | None:
        status = self._status()
        return status.exercise if status is not None else None

    def _slow(self, state: LiveState | None) -> None:
        """5 Hz: exercise and radii from the status when needed, the panel; without
        latest-state messages (an older rig) the newest stored-rate sample is shown."""
        status = self._status()
        fresh = state is not None and time.time() - state.wall < 1.0
        if status is not None:
            values = (
                (state.a_h, state.a_r, state.a_t) if fresh and state else radii_of(status.params)
            )
            if status.exercise is not None:
                self.scene.set_geometry(status.exercise, values)
            if not fresh:
                self._set_reach(status, DEFAULT_ARM)
                samples = self.bridge.live_samples(self.rig)
                if samples.size:
                    self._last_sample = sample_of(
                        samples[-1], time.time(), status.state, status.session_id
                    )
                    self.scene.show(self._last_sample)
        elif self.scene.kinematics is None:
            self.scene.set_arm(*DEFAULT_ARM)
        s = self._last_sample
        self.scene.set_panel(
            panel_text(
                rig=self.rig,
                session=(s.session_id if s else (status.session_id if status else "")),
                sample=s,
                loop=_loop_text(status),
            )
        )

    def threads(self) -> list[threading.Thread]:
        return [*super().threads(), self._thread]

    def stop(self) -> None:
        if self._sub is not None:
            try:
                self._sub.undeclare()
            except Exception:
                log.debug("undeclare failed", exc_info=True)
        self._halt.set()
        self._fresh.set()  # wake the view's thread so that it sees the halt
        _join([self._thread])  # no update after viser stopped
        super().stop()


class Recording:
    """A stored session, decimated for playback: samples at ``REPLAY_HZ``-ish and the radii
    in force at each (the start parameters, then every applied change). ``gantry``: the
    rig is an xy gantry of this reach ``(x_lo, x_hi, y_lo, y_hi)`` (m; from its status),
    drawn instead of an arm fitted to the joints."""

    def __init__(
        self,
        session_id: str,
        rig: str,
        exercise: Exercise,
        samples: np.ndarray,
        changes: list[tuple[int, tuple[float, float, float]]],
        gantry: tuple[float, float, float, float] | None = None,
    ) -> None:
        self.session_id, self.rig, self.exercise = session_id, rig, exercise
        self.gantry = gantry
        stride = 20  # 1 kHz → 50 Hz
        self.samples = samples[::stride] if samples.size else samples
        self.changes = sorted(changes)
        arm = None
        if samples.size and gantry is None:
            pick = samples[:: max(1, samples.size // 2000)]
            arm = g.arm_lengths(pick["q"], pick["x"])
        self.arm = arm or DEFAULT_ARM
        t = self.samples["t"] if self.samples.size else np.zeros(1)
        self.t0 = float(t[0])
        self.duration = float(t[-1] - t[0]) if self.samples.size else 0.0

    def radii_at(self, seq: int) -> tuple[float, float, float]:
        current = self.changes[0][1]
        for at, values in self.changes:
            if at <= seq:
                current = values
        return current

    def index_at(self, elapsed: float) -> int:
        if not self.samples.size:
            return -1
        i = int(np.searchsorted(self.samples["t"], self.t0 + elapsed, side="right")) - 1
        return max(0, min(i, self.samples.size - 1))


class _Playback:
    """One viewer's playback: its own scene, play/pause and a time slider."""

    def __init__(self, client: Any, rec: Recording) -> None:
        self.client, self.rec = client, rec
        self.scene = RigScene(
            client.scene,
            client.gui,
            title=f"session {rec.session_id[:8]}",
            flush=client.flush,
        )
        if rec.gantry is not None:
            self.scene.set_gantry(rec.gantry)
        else:
            self.scene.set_arm(*rec.arm)
        self.scene.set_geometry(rec.exercise, rec.changes[0][1])
        gui = client.gui
        self.play = gui.add_button("Play / pause")
        self.time = gui.add_slider(
            "Time (s)", min=0.0, max=max(rec.duration, 0.1), step=0.1, initial_value=0.0
        )
        self.playing = rec.samples.size > 0
        self._halt = threading.Event()
        self._seeking = False
        self._elapsed = 0.0

        self.play.on_click(self._toggle)
        self.time.on_update(self._seek)

        self._thread = threading.Thread(target=self._run, daemon=True, name="viewer-replay")
        self._thread.start()

    def _toggle(self, _: Any) -> None:
        self.playing = not self.playing

    def _seek(self, _: Any) -> None:
        if not self._seeking:
            self._elapsed = float(self.time.value)
            self.scene.clear_trail()
            self._draw()

    def _draw(self) -> None:
        rec = self.rec
        i = rec.index_at(self._elapsed)
        if i < 0:
            self.scene.set_panel(f"**Session** {rec.session_id} · no stored telemetry")
            return
        record = rec.samples[i]
        seq = int(record["seq"])
        self.scene.set_geometry(rec.exercise, rec.radii_at(seq))
        sample = sample_of(record, float(record["t"]), "replay", rec.session_id)
        self.scene.show(sample)
        self.scene.set_panel(
            panel_text(
                rig=rec.rig,
                session=rec.session_id,
                sample=sample,
                loop="replay of stored telemetry",
                extra=f"**Time** {self._elapsed:.1f} / {rec.duration:.1f} s",
            )
        )

    def _run(self) -> None:
        period = 1.0 / REPLAY_HZ
        last = time.monotonic()
        while not self._halt.wait(period):
            now = time.monotonic()
            step, last = now - last, now
            if not self.playing:
                continue
            self._elapsed += step
            if self._elapsed > self.rec.duration:
                self._elapsed, self.playing = self.rec.duration, False
            try:
                self._seeking = True
                self.time.value = round(self._elapsed, 1)
            finally:
                self._seeking = False
            try:
                self._draw()
            except Exception:
                log.exception("replay of %s failed", self.rec.session_id)

    def stop(self) -> None:
        self._halt.set()


class ReplayView(View):
    """A stored session in the scene; every viewer gets its own playback."""

    def __init__(self, rec: Recording) -> None:
        super().__init__(f"session:{rec.session_id}", f"session {rec.session_id[:8]}")
        self.rec = rec
        self.playbacks: dict[int, _Playback] = {}
        cx, cy = rec.exercise.center
        _aim(self.server, (cx, cy))

        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)

    def _connect(self, client: Any) -> None:
        self.playbacks[client.client_id] = _Playback(client, self.rec)

    def _disconnect(self, client: Any) -> None:
        playback = self.playbacks.pop(client.client_id, None)
        if playback is not None:
            playback.stop()

    def threads(self) -> list[threading.Thread]:
        return [*super().threads(), *(p._thread for p in list(self.playbacks.values()))]

    def stop(self) -> None:
        playbacks = list(self.playbacks.values())
        for playback in playbacks:
            playback.stop()
        _join([p._thread for p in playbacks])  # no update after viser stopped
        super().stop()


class ViewerHub:
    """The running views of one app, started and stopped with their viewers; :meth:`stop_all`
    (the app's shutdown) stops every view and timer, and no view starts after it."""

    def __init__(self, linger_s: float = 5.0, probe: bool = False) -> None:
        self.linger_s = linger_s
        self.probe = probe
        self.views: dict[str, View] = {}
        self.closed = False
        self._lock = threading.Lock()
        self._timers: set[threading.Timer] = set()

    def acquire(self, key: str, make: Callable[[], View]) -> View:
        """The view for ``key`` (made if needed), counting one more viewer; ``RuntimeError``
        once the hub is stopped."""
        with self._lock:
            if self.closed:
                raise RuntimeError("the viewer is shutting down")
            view = self.views.get(key)
            if view is None:
                view = self.views[key] = make()
            view.viewers += 1
            view.idle_since = None
            return view

    def release(self, view: View) -> None:
        with self._lock:
            view.viewers = max(0, view.viewers - 1)
            if view.viewers == 0:
                view.idle_since = time.monotonic()
            if self.closed:
                return
            timer = threading.Timer(self.linger_s + 0.05, self._reap_by_timer)
            timer.daemon = True
            timer.name = "viewer-reaper"
            self._timers.add(timer)
        timer.start()

    def _reap_by_timer(self) -> None:
        with self._lock:
            self._timers.discard(threading.current_thread())
        self.reap()

    def reap(self) -> None:
        """Stop views without viewers for ``linger_s``."""
        now = time.monotonic()
        with self._lock:
            gone = [
                k
                for k, v in self.views.items()
                if v.viewers == 0
                and v.idle_since is not None
                and now - v.idle_since >= self.linger_s
            ]
            stopped = [self.views.pop(k) for k in gone]
        for view in stopped:
            view.stop()

    def stop_all(self) -> None:
        """Stop every view (their viser servers and threads) and the pending reapers."""
        with self._lock:
            self.closed = True
            views, self.views = list(self.views.values()), {}
            timers, self._timers = list(self._timers), set()
        for timer in timers:
            timer.cancel()
        for view in views:
            view.stop()
        _join(list(timers))

    def threads(self) -> list[threading.Thread]:
        """Every thread the hub's views and timers run (alive or not)."""
        with self._lock:
            views, timers = list(self.views.values()), list(self._timers)
        return [*timers, *(t for v in views for t in v.threads())]

    def live(self, rig: str) -> LiveView | None:
        view = self.views.get(f"rig:{rig}")
        return view if isinstance(view, LiveView) else None
