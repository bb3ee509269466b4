"""Rig presence: a rig is alive while its status or telemetry is fresh. Pure logic.

A liveliness token is not a sign of life: one identity may declare another's token (a
stolen certificate), and a token outlives a hung controller. What counts is that the rig
keeps speaking: an accepted status or telemetry frame (:meth:`RigPresence.heard`). Silent
for ``offline_s`` it is shown offline; for ``grace_s`` its running sessions are aborted
(``server.bridge.service``); a rig never heard counts as silent since the bridge started.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class RigPresence:
    offline_s: float
    grace_s: float
    started: float  # monotonic s the bridge started
    last: dict[str, float] = field(default_factory=dict)  # rig → when last heard
    shown: dict[str, bool] = field(default_factory=dict)  # rig → online as last written

    def heard(self, rig: str, now: float) -> bool:
        """The rig spoke at ``now``; ``True`` when it was silent (offline) until now."""
        back = not self.online(rig, now) if rig in self.last else True
        self.last[rig] = now
        return back

    def silent_for(self, rig: str, now: float) -> float:
        """s since the rig was last heard (never: since the bridge started)."""
        return max(0.0, now - self.last.get(rig, self.started))

    def online(self, rig: str, now: float) -> bool:
        return rig in self.last and self.silent_for(rig, now) <= self.offline_s

    def lost(self, rig: str, now: float) -> bool:
        """Silent for longer than the grace: its running sessions end."""
        return self.silent_for(rig, now) > self.grace_s

    def fell_silent(self, now: float) -> list[str]:
        """Rigs shown online that are silent for longer than ``offline_s`` now (each
        returned once until heard again)."""
        out = [r for r in self.last if self.shown.get(r, False) and not self.online(r, now)]
        for rig in out:
            self.shown[rig] = False
        return out
