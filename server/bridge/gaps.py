"""The gap filler: what is missing of a session is asked of the rig again (its replay
queryable), one query at a time per session, in pieces, with backoff, until it is stored,
the rig answers completely that it no longer holds it, or the bridge gives up on an absent
rig (``Settings.rig_journal_wait_s``).

Queries run on short-lived threads; their frames go back to the bridge's worker through
``post`` (``"replayed"``), which calls :meth:`GapFiller.replayed` in order with everything
else.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from typing import Any

from controller.protocol import ReplayRequest, TelemetryFrame, decode, encode
from controller.protocol.ranges import merge, subtract
from server.bridge.bus import BusAdapter
from server.bridge.ingest import SessionTrack

log = logging.getLogger("rehab.bridge")
REPLAY_PIECE = 100_000  # most samples per replay query (a session starts at 20 000)
REPLAY_PIECE_MIN = 1_000  # fewest samples per replay query (a slow rig: halved on timeouts)
RETRY_MIN_S, RETRY_MAX_S = 1.0, 30.0  # delays after a replay without a complete answer


class GapFiller:
    """Replays for the bridge's sessions (``tracks``, shared with the bridge)."""

    def __init__(
        self,
        bus: BusAdapter,
        tracks: dict[str, SessionTrack],
        counters: Any,
        post: Callable[[str, str, Any], None],
        on_stop: Callable[[SessionTrack], None],
        on_tail: Callable[[SessionTrack], None],
        refuse: Callable[[str, str], None],
    ) -> None:
        self.bus = bus
        self.tracks = tracks
        self.counters = counters
        self.post = post
        self.on_stop = on_stop  # a replayed sample flagged stopped: the rig's own stop
        self.on_tail = on_tail  # the tail of a session was fetched: it ends there
        self.refuse = refuse

    def fill(self, track: SessionTrack, now: float) -> None:
        """Ask for the first range the rig may still hold, one replay at a time per session
        (the rig serves replays slowly, on purpose), never before :attr:`SessionTrack.retry_at`
        (after a replay without a complete answer: 1 s, doubling to 30 s). A session whose
        tail is being fetched (``last_seq == -1``) asks for it again until the rig answers."""
        if track.inflight or now < track.retry_at:
            return
        if track.last_seq == -1:
            self.replay(track, (track.max_seen + 1, track.max_seen + 10_000_000))
            return
        for gap in track.wanted():
            if gap not in track.requested:
                self.counters.gaps_detected += 1
            self.replay(track, gap)
            return

    def replay(self, track: SessionTrack, gap: tuple[int, int]) -> None:
        """Ask the rig for a range of the session, on one replay thread at a time per
        session, in pieces of :attr:`SessionTrack.piece` samples. The worker gets back the
        frames, the ranges the rig answered it no longer holds, and whether every answer was
        complete (:meth:`replayed`)."""
        if self.bus.session is None or gap[1] < gap[0] or track.inflight:
            return  # one at a time: the worker asks for the rest when this one is back
        track.requested[gap] = time.monotonic()
        track.replay_attempts += 1
        track.inflight += 1
        self.counters.replay_requests += 1
        querier = self.bus.querier(track.rig_id)
        tail = track.last_seq == -1
        piece = max(REPLAY_PIECE_MIN, min(REPLAY_PIECE, track.piece))

        def run() -> None:
            frames: list[TelemetryFrame] = []
            gone: list[tuple[int, int]] = []
            outcome = "complete"
            lo = gap[0]
            try:
                while lo <= gap[1]:
                    hi = min(gap[1], lo + piece - 1)
                    got, outcome = self._piece(querier, track.session_id, lo, hi)
                    frames.extend(got)
                    if outcome != "complete":
                        break
                    held = merge([(f.first_seq, f.last_seq) for f in got])
                    gone.extend(subtract((lo, hi), held))
                    if tail and max((f.last_seq for f in got), default=lo - 1) < hi:
                        break  # the rig holds nothing more of the session
                    lo = hi + 1
            except Exception:
                outcome = "error"
                log.warning("replay of %s %s failed", track.session_id, gap, exc_info=True)
            self.post("replayed", track.rig_id, (track.session_id, frames, gone, outcome))

        threading.Thread(target=run, daemon=True, name="bridge-replay").start()

    def _piece(
        self, querier: Any, session_id: str, lo: int, hi: int
    ) -> tuple[list[TelemetryFrame], str]:
        """The frames the rig holds of ``[lo, hi]`` and how it answered: ``complete`` (the
        rig's whole answer: what is not in it, it no longer holds), ``timeout``, ``busy``
        (an error reply) or ``unreachable`` (no rig answers replays now). A frame outside
        the range asked for is not an answer (counted, dropped)."""
        if not querier.matching_status.matching:
            return [], "unreachable"
        frames: list[TelemetryFrame] = []
        outcome = "complete"
        request = ReplayRequest(from_seq=lo, to_seq=hi, session_id=session_id)
        for reply in querier.get(payload=encode(request)):
            if reply.ok is None:
                text = reply.err.payload.to_bytes()[:40] if reply.err is not None else b""
                outcome = "timeout" if text.startswith(b"Timeout") else "busy"
                continue
            frame = decode(
                str(reply.ok.key_expr).replace("/replay", "/telemetry"),
                reply.ok.payload.to_bytes(),
            )
            if not isinstance(frame, TelemetryFrame) or frame.session != session_id:
                continue
            if frame.first_seq < lo or frame.last_seq > hi:
                self.refuse(frame.rig, "replay-out-of-range")
                continue
            frames.append(frame)
        if outcome == "complete" and not frames and not querier.matching_status.matching:
            outcome = "unreachable"  # the rig left during the query: not its answer
        return frames, outcome

    def replayed(
        self, session_id: str, frames: list[TelemetryFrame], gone: list[Any], outcome: str
    ) -> None:
        """A replay's frames, and what it says of the rig: a complete answer marks what it
        did not hold as gone (and ends a tail being fetched); any other answer is asked
        again later, with backoff, in smaller pieces after a timeout."""
        track = self.tracks.get(session_id)
        if track is None:
            return
        track.inflight = max(0, track.inflight - 1)
        before = track.pending_count()
        for frame in frames:
            if track.add(frame.samples) is not None:
                self.on_stop(track)
        filled = track.pending_count() - before
        track.gaps_filled += filled
        self.counters.gap_samples_filled += filled
        if outcome == "complete":
            track.replay_failures, track.backoff, track.retry_at = 0, 0.0, 0.0
            track.piece = min(REPLAY_PIECE, track.piece * 2)
            if track.last_seq == -1:
                track.last_seq = track.max_seen
                self.on_tail(track)
            else:
                track.mark_gone([tuple(g) for g in gone])
            return
        track.replay_failures += 1
        self.counters.replay_failures += 1
        if outcome == "timeout":
            track.piece = max(REPLAY_PIECE_MIN, track.piece // 2)
        track.backoff = min(RETRY_MAX_S, max(RETRY_MIN_S, track.backoff * 2.0))
        track.retry_at = time.monotonic() + track.backoff
        if track.replay_failures in (1, 10) or track.replay_failures % 100 == 0:
            log.warning(
                "replay of %s: %s (%d in a row), asking again in %.0f s",
                session_id, outcome, track.replay_failures, track.backoff,
            )  # fmt: skip
