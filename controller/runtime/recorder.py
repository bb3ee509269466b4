"""The rig's record: each tick's sample into telemetry frames, each frame into the ring (what
a replay serves), the sender's hand-off queue and, during a session, the session's journal.

Loop thread: :meth:`Recorder.put` / :meth:`Recorder.slot` then :meth:`Recorder.commit`
each tick, :meth:`Recorder.open_session` / :meth:`Recorder.close_session` at a session's
ends. Any thread: :meth:`Recorder.replay`, :meth:`Recorder.stored` (the server's
acknowledgement, from the link's callback thread). The sender thread pops
:attr:`Recorder.handoff` (frame, journal) pairs, journals and sends them.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from controller.protocol import telemetry as tm
from controller.runtime.frames import FrameBuilder, FrameRing, SessionJournal


class Recorder:
    """Frames of ``frame_size`` samples of rig ``rig_id``: the newest ``ring_capacity``
    frames kept for replay, at most ``handoff_capacity`` waiting for the sender (the oldest
    dropped beyond, counted through ``on_drop(samples)``), a journal per session in
    ``journal_dir`` when given. ``wake`` is set whenever a frame waits."""

    def __init__(
        self,
        rig_id: str,
        *,
        wake: threading.Event,
        on_drop: Callable[[int], None],
        journal_dir: Path | None = None,
        frame_size: int = 50,
        handoff_capacity: int = 2000,
        ring_capacity: int = 6000,
    ) -> None:
        self.rig_id = rig_id
        self.wake = wake
        self._on_drop = on_drop
        self.journal_dir = journal_dir
        self.builder = FrameBuilder(rig_id, frame_size)
        self.ring = FrameRing(ring_capacity)
        self.handoff: deque[tuple[Any, ...]] = deque()
        self.handoff_capacity = handoff_capacity
        #: the running session's journal (``None`` between sessions or without a directory)
        self.journal: SessionJournal | None = None
        #: every journal still held, by session id (ended ones until the server stored them)
        self.journals: dict[str, SessionJournal] = {}
        #: The last sample number of each ended session whose journal is still held: the
        #: journal's own index lags it by the frames still waiting for the sender.
        self.session_last: dict[str, int] = {}

    # ------------------------------------------------------------------ loop thread

    def put(self, values: tuple[Any, ...]) -> bool:
        """The tick's sample as plain numbers, in ``SAMPLE_DTYPE``'s order; ``False`` when
        a value does not fit its column (then fill :meth:`slot` field by field)."""
        return self.builder.put(values)

    def slot(self) -> Any:
        """The tick's sample slot, to fill field by field."""
        return self.builder.slot()

    def commit(self, session_id: str) -> None:
        """The sample is complete: a full frame goes to the ring and the sender."""
        frame = self.builder.commit(session_id)
        if frame is not None:
            self._hand_off(frame)

    def flush(self) -> None:
        """The samples so far as a (short) frame, at a session's ends."""
        frame = self.builder.flush()
        if frame is not None:
            self._hand_off(frame)

    def open_session(self, session_id: str) -> None:
        """Frames from now on belong to ``session_id``, journalled when there is a directory."""
        self.flush()
        if self.journal_dir is not None:
            self.journal = SessionJournal(self.journal_dir, self.rig_id, session_id)
            self.journals[session_id] = self.journal

    def close_session(self, session_id: str, last_seq: int) -> None:
        """``session_id`` ended with sample ``last_seq``: its last frame goes out, its journal
        is kept until the server has stored it up to ``last_seq``."""
        self.flush()
        if session_id in self.journals:
            self.session_last[session_id] = last_seq
        self.journal = None

    def _hand_off(self, frame: tm.TelemetryFrame) -> None:
        self.ring.append(frame)
        if len(self.handoff) >= self.handoff_capacity:
            dropped = self.handoff.popleft()
            self._on_drop(len(dropped[0]))
        self.handoff.append((frame, self.journal))
        self.wake.set()

    # ------------------------------------------------------------------ any thread

    def replay(self, first: int, last: int, session: str = "") -> list[tm.TelemetryFrame]:
        """Frames still held for ``[first, last]`` (of ``session`` only, when given): the ring
        first, then the journals."""
        frames = [f for f in self.ring.collect(first, last) if not session or f.session == session]
        have = {int(s) for f in frames for s in f.samples["seq"]}
        if len(have) < last - first + 1:
            journals = (
                [self.journals[session]]
                if session in self.journals
                else list(self.journals.values())
            )
            for journal in journals:
                for frame in journal.collect(first, last):
                    keep = ~np.isin(frame.samples["seq"], list(have))
                    if keep.any():
                        frames.append(
                            tm.TelemetryFrame(frame.rig, frame.session, frame.samples[keep])
                        )
                        have.update(int(s) for s in frame.samples["seq"][keep])
        frames.sort(key=lambda f: f.first_seq)
        return frames

    def stored(self, session: str, up_to_seq: int, running: str) -> None:
        """The server stored ``session`` up to ``up_to_seq``: its journal is dropped once
        that covers the session's last sample (never the ``running`` session's)."""
        journal = self.journals.get(session)
        if journal is None or session == running:
            return
        # The session's own last sample when it ended here (frames of it may still wait
        # for the sender, not yet in the journal); the journal's last for a reloaded one.
        last = self.session_last.get(session, journal.last_seq)
        if last is None or up_to_seq >= last:
            journal.delete()
            self.journals.pop(session, None)
            self.session_last.pop(session, None)
