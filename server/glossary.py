"""The product's words for the bands' radii, the regions, a session's metrics and the causes
of a stop: one source for the dashboard (``web/src/api/glossary.ts``, written from
:func:`as_json` by ``rehab web client`` beside the typed client and held current by
``tests/web/test_client.py``), the PDF report (:mod:`server.insight.report`) and the API's
field descriptions.

The radii are those of ``controller.law.radii`` (docs/control-law.md): ``a_i`` is where the
restoring stiffness ``k_p`` peaks (``v = 1/3`` maximises ``(1 − v)² v``), not where the
exercise slows (that is TS-SR, from ``a_r`` to ``a_t``)."""

from __future__ import annotations

from typing import Any

__all__ = ["METRICS", "RADII", "REGIONS", "STOP_CAUSES", "as_json", "radius_description"]

#: What each radius (m from the path) marks.
RADII: dict[str, str] = {
    "a_h": "edge of the free band (H-DR)",
    "a_i": "where the robot pulls back hardest (the restoring stiffness k_p peaks)",
    "a_r": "edge of the restoring band (R-DR)",
    "a_t": "beyond it the robot holds still (safety stop)",
}

#: Each region's meaning for a therapist, by its name (in region-code order 0…3).
REGIONS: dict[str, str] = {
    "H-DR": "free band: the patient moves on their own",
    "R-DR": "restoring band: the robot brings the hand back",
    "TS-SR": "safety stop: the exercise slows and pauses",
    "SS-SR": "safety stop: the robot holds still",
}

#: A stop's cause (``server.insight.forensics.classify``) in words.
STOP_CAUSES: dict[str, str] = {
    "region": "the hand left the safe zone",
    "speed": "the hand moved too fast",
    "force": "the patient pushed too hard",
    "watchdog": "a controller safeguard",
    "emergency stop": "emergency stop pressed by a person",
    "other": "stop",
}

#: A session's metrics (``controller.analysis.metrics.session_metrics``): key (dotted into
#: ``time_fraction``) → (label, what it means in one line).
METRICS: dict[str, tuple[str, str]] = {
    "duration_s": ("Duration", "how long the session ran"),
    "time_fraction.H-DR": ("Time in the free band (H-DR)",
                           "moving on their own, within a_h of the path"),
    "time_fraction.R-DR": ("Time in the restoring band (R-DR)",
                           "the robot brought the hand back toward the path"),
    "time_fraction.TS-SR": ("Time in the slowing zone (TS-SR)",
                            "close to the safety limit: the exercise slows and pauses"),
    "time_fraction.SS-SR": ("Time in the stop zone (SS-SR)",
                            "beyond a_t: the robot holds still"),
    "rms_error_m": ("Typical distance from the path",
                    "root-mean-square distance of the hand from the path: lower is more accurate"),
    "max_error_m": ("Largest distance from the path", "the farthest the hand went from the path"),
    "work_patient_J": ("Patient's work",
                       "work of the patient's force that the robot let through: higher means "
                       "more own effort"),
    "work_robot_positive_J": ("Robot's help", "energy the robot added to bring the hand back"),
    "smoothness_sparc": ("Smoothness (SPARC)",
                         "closer to 0 is smoother movement (about −1.5 is smooth, −3 jerky)"),
    "repetitions_completed": ("Repetitions", "laps of the exercise path completed"),
    "speed_tracking_rms_m_s": ("Speed error",
                               "how far the hand's speed was from the exercise's speed"),
    "safety_stops": ("Safety stops",
                     "times the robot stopped: its own safety stops and emergency stops "
                     "(listed with the stops)"),
    "missing_samples": ("Missing samples",
                        "recorded data lost between rig and server: should be 0"),
}  # fmt: skip


def radius_description(key: str) -> str:
    """The API's description of radius ``key``: its words and unit (m)."""
    return f"{key}: {RADII[key]}, m"


def as_json() -> dict[str, Any]:
    """The glossary as plain JSON (what the dashboard's generated module holds)."""
    return {
        "radii": RADII,
        "regions": REGIONS,
        "stop_causes": STOP_CAUSES,
        "metrics": {k: {"label": label, "meaning": m} for k, (label, m) in METRICS.items()},
    }
