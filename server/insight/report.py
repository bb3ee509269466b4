"""The session report: a PDF for the patient's file, built with reportlab (layout) and
matplotlib (figures, Agg backend, PNG in memory; no fonts or files fetched).

Contents: patient, therapist, date, exercise; the law parameters and their live changes;
the path with the region bands and the hand's trace by region; distance to the path over
time with the live changes marked; the metrics with a meaning each; the safety stops with
their explanation and a small plot each; the therapist's notes; progress against the
patient's earlier sessions.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from datetime import UTC, datetime, tzinfo
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure
from reportlab.lib import colors  # type: ignore[import-untyped]
from reportlab.lib.pagesizes import A4  # type: ignore[import-untyped]
from reportlab.lib.styles import ParagraphStyle, getSampleStyleSheet  # type: ignore[import-untyped]
from reportlab.lib.units import cm  # type: ignore[import-untyped]
from reportlab.platypus import (  # type: ignore[import-untyped]
    Flowable,
    Image,
    KeepTogether,
    Paragraph,
    SimpleDocTemplate,
    Spacer,
    Table,
    TableStyle,
)
from sqlalchemy import select
from sqlalchemy.orm import Session

from controller.analysis.metrics import REGION_NAMES
from controller.law import ParameterError, radii
from server import glossary
from server.auth.models import User
from server.insight import forensics
from server.insight.simdata import law_params
from server.sessions import service
from server.sessions.models import TherapySession

__all__ = ["METRIC_MEANINGS", "session_report"]

REGION_COLOURS = ("#2e7d32", "#f9a825", "#ef6c00", "#c62828")

#: The metrics the report lists, in order; their words are the glossary's
#: (:data:`server.glossary.METRICS`), as on the dashboard.
REPORT_METRICS = (
    "time_fraction.H-DR", "time_fraction.R-DR", "time_fraction.TS-SR", "time_fraction.SS-SR",
    "rms_error_m", "max_error_m", "smoothness_sparc", "work_patient_J",
    "speed_tracking_rms_m_s", "repetitions_completed", "safety_stops", "duration_s",
)  # fmt: skip
#: (metric key, label, meaning in plain words).
METRIC_MEANINGS: tuple[tuple[str, str, str], ...] = tuple(
    (key, *glossary.METRICS[key]) for key in REPORT_METRICS
)


#: Law parameters the report lists: key, words, unit, factor from SI to that unit.
PARAMETERS: tuple[tuple[str, str, str, float], ...] = (
    ("a_h", "free band a_h: the patient moves on their own within it", "cm", 100.0),
    ("a", "steepness a of the robot's restoring stiffness", "1/m²", 1.0),
    ("k1", "restoring stiffness scale k1 (peak 4·k1/27)", "N/m", 1.0),
    ("p", "end of the restoring band p (stiffness fraction)", "", 1.0),
    ("h_t", "width h_t of the slowing zone before the stop", "cm", 100.0),
    ("force_limit", "largest force the robot commands", "N", 1.0),
    ("speed_limit", "hand speed that stops the robot", "m/s", 1.0),
)


def _param(value: Any, unit: str, scale: float) -> str:
    if isinstance(value, int | float) and not isinstance(value, bool):
        return f"{scale * float(value):.4g} {unit}".strip()
    return "n/a" if value is None else str(value)


def _get(metrics: dict[str, Any], key: str) -> Any:
    node: Any = metrics
    for part in key.split("."):
        node = node.get(part) if isinstance(node, dict) else None
    return node


def _fmt(key: str, value: Any) -> str:
    if value is None:
        return "n/a"
    if key.startswith("time_fraction"):
        return f"{100.0 * float(value):.1f} %"
    if key.endswith("_error_m"):
        return f"{100.0 * float(value):.2f} cm"
    if key.endswith("_m_s"):
        return f"{100.0 * float(value):.2f} cm/s"
    if key.endswith("_J"):
        return f"{float(value):.1f} J"
    if key == "duration_s":
        return f"{float(value) / 60.0:.1f} min"
    if isinstance(value, float):
        return f"{value:.2f}"
    return str(value)


def _png(fig: Figure, width_cm: float) -> Image:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=150, bbox_inches="tight")
    plt.close(fig)
    buf.seek(0)
    w, h = fig.get_size_inches()
    return Image(buf, width=width_cm * cm, height=width_cm * cm * h / w)


def _offset_curves(path: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray]:
    """The path offset by ±r along its normals (the edges of a band)."""
    d = np.gradient(path, axis=0)
    n = np.stack([-d[:, 1], d[:, 0]], axis=-1)
    n /= np.maximum(np.hypot(n[:, 0], n[:, 1]), 1e-12)[:, None]
    return path + r * n, path - r * n


def _path_figure(row: TherapySession, data: dict[str, Any], band: dict[str, float]) -> Image:
    fig, ax = plt.subplots(figsize=(6.0, 5.0))
    x = np.asarray(data["x"], dtype=float).reshape(-1, 2)
    region = np.asarray(data["region"], dtype=int)
    try:
        from controller.protocol.messages import Exercise

        trajectory = Exercise.model_validate(row.exercise).path()
        phi = np.linspace(0.0, 2.0 * math.pi, 721)
        path = trajectory.path(phi)[0]
    except (ValueError, TypeError):
        path = np.asarray(data["x_des"], dtype=float).reshape(-1, 2)
    labels = (("a_t", "stop radius (SS-SR)"), ("a_r", "R-DR edge"), ("a_h", "free band (H-DR)"))
    for key, label in labels:
        r = band.get(key)
        if not r:
            continue
        colour = {"a_h": REGION_COLOURS[0], "a_r": REGION_COLOURS[1], "a_t": REGION_COLOURS[3]}
        for k, edge in enumerate(_offset_curves(path, r)):
            ax.plot(edge[:, 0] * 100, edge[:, 1] * 100, color=colour[key], lw=0.8,
                    ls="--", label=f"{label} ±{100 * r:.1f} cm" if k == 0 else None)  # fmt: skip
    ax.plot(path[:, 0] * 100, path[:, 1] * 100, color="black", lw=1.0, label="path")
    for code, name in enumerate(REGION_NAMES):
        sel = region == code
        if np.any(sel):
            ax.scatter(x[sel, 0] * 100, x[sel, 1] * 100, s=1.5, color=REGION_COLOURS[code],
                       label=f"hand in {name}")  # fmt: skip
    ax.set_aspect("equal")
    ax.set_xlabel("x (cm)")
    ax.set_ylabel("y (cm)")
    ax.legend(fontsize=6, loc="upper right", markerscale=4)
    ax.set_title("Path, bands and the hand's trace by region", fontsize=9)
    return _png(fig, 10.5)


def _band_steps(
    row_params: dict[str, Any],
    start: dict[str, float],
    changes: Sequence[Any],
    t0: float,
    t_end: float,
) -> dict[str, tuple[list[float], list[float]]]:
    """Each radius (cm) over time (s from ``t0``) as steps: the values at the start, then
    after each live change (the radii of the parameters in force from it on)."""
    times = [0.0]
    values = [start]
    for c in changes:
        try:
            after = radii(law_params(forensics.params_at(row_params, changes, c.seq))).as_dict()
        except (ParameterError, TypeError, ValueError):
            continue
        times.append(max(0.0, float(c.t) - t0))
        values.append(after)
    times.append(max(t_end, times[-1]))
    values.append(values[-1])
    return {
        key: (times, [100.0 * float(v.get(key, math.nan)) for v in values])
        for key in ("a_h", "a_r", "a_t")
        if start.get(key)
    }


def _time_figure(
    data: dict[str, Any],
    row_params: dict[str, Any],
    start: dict[str, float],
    changes: Sequence[Any],
) -> Image:
    fig, ax = plt.subplots(figsize=(7.0, 2.6))
    t_rig = np.asarray(data["t"], dtype=float)
    t0 = float(t_rig[0]) if t_rig.size else 0.0
    t = t_rig - t0
    error = np.asarray(data["error_m"], dtype=float) * 100
    ax.plot(t, error, color="#1565c0", lw=0.7, label="distance to the path")
    words = {"a_h": "free band ends (a_h)", "a_r": "restoring band ends (a_r)",
             "a_t": "the robot stops (a_t)"}  # fmt: skip
    colours = {"a_h": REGION_COLOURS[0], "a_r": REGION_COLOURS[1], "a_t": REGION_COLOURS[3]}
    end = float(t[-1]) if t.size else 0.0
    for key, (times, values) in _band_steps(row_params, start, changes, t0, end).items():
        ax.step(times, values, where="post", color=colours[key], lw=0.8, ls="--",
                label=words[key])  # fmt: skip
    for c in changes:
        ax.axvline(c.t - t0, color="#6a1b9a", lw=0.8)
        ax.text(c.t - t0, ax.get_ylim()[1] * 0.95, f" a_h {100 * (c.a_h or 0):.1f} cm",
                fontsize=6, color="#6a1b9a", rotation=90, va="top")  # fmt: skip
    ax.set_xlabel("time (s)")
    ax.set_ylabel("cm")
    ax.legend(fontsize=6, loc="upper left")
    ax.set_title("Distance to the desired point over time (live changes in purple)", fontsize=9)
    return _png(fig, 16.0)


def _stop_figure(stop: dict[str, Any]) -> Image:
    w = stop["window"]
    t = np.asarray(w["t"], dtype=float)
    fig, axes = plt.subplots(1, 3, figsize=(7.5, 1.8))
    axes[0].plot(t, np.asarray(w["distance_m"]) * 100, lw=0.8)
    axes[0].set_title("distance (cm)", fontsize=7)
    axes[1].plot(t, w["speed_m_s"], lw=0.8, color="#ef6c00")
    axes[1].set_title("speed (m/s)", fontsize=7)
    axes[2].plot(t, w["f_h_N"], lw=0.8, color="#c62828", label="human")
    axes[2].plot(t, w["f_allowed_N"], lw=0.8, color="#2e7d32", label="allowed")
    axes[2].set_title("force (N)", fontsize=7)
    axes[2].legend(fontsize=5)
    for ax in axes:
        ax.axvline(0.0, color="black", lw=0.6)
        ax.tick_params(labelsize=6)
        ax.set_xlabel("s from the stop", fontsize=6)
    fig.tight_layout()
    return _png(fig, 16.0)


def _progress_figure(history: Sequence[TherapySession]) -> Image:
    fig, ax = plt.subplots(figsize=(7.0, 2.2))
    hdr = [
        100 * float((r.metrics or {}).get("time_fraction", {}).get("H-DR", 0.0)) for r in history
    ]
    a_h = [100 * float((r.params or {}).get("a_h") or 0.0) for r in history]
    idx = np.arange(1, len(history) + 1)
    ax.plot(idx, hdr, marker="o", color=REGION_COLOURS[0], label="time in H-DR (%)")
    ax2 = ax.twinx()
    ax2.step(idx, a_h, where="mid", color="#6a1b9a", label="a_h (cm)")
    ax.set_xlabel("session")
    ax.set_ylabel("% in H-DR")
    ax2.set_ylabel("a_h (cm)")
    ax.set_xticks(idx)
    ax.set_title("Progress across sessions", fontsize=9)
    return _png(fig, 16.0)


def _table(rows: list[list[Any]], widths: Sequence[float], header: bool = True) -> Table:
    table = Table(rows, colWidths=[w * cm for w in widths], repeatRows=1 if header else 0)
    style = [
        ("FONTSIZE", (0, 0), (-1, -1), 8),
        ("VALIGN", (0, 0), (-1, -1), "TOP"),
        ("GRID", (0, 0), (-1, -1), 0.25, colors.grey),
    ]
    if header:
        style += [("BACKGROUND", (0, 0), (-1, 0), colors.HexColor("#e3f2fd"))]
    table.setStyle(TableStyle(style))
    return table


def _when(value: datetime | None, zone: tzinfo) -> str:
    """A stored time (UTC) in the clinic's ``zone``, with the zone's name."""
    if value is None:
        return "n/a"
    local = (value if value.tzinfo else value.replace(tzinfo=UTC)).astimezone(zone)
    return local.strftime("%Y-%m-%d %H:%M ") + (local.tzname() or "")


def session_report(db: Session, row: TherapySession, zone: tzinfo = UTC) -> bytes:
    """The PDF bytes of the session's report; times in the clinic's ``zone``."""
    styles = getSampleStyleSheet()
    small = ParagraphStyle("small", parent=styles["BodyText"], fontSize=8, leading=10)
    h2 = styles["Heading2"]
    patient = row.patient
    therapist = db.scalar(select(User).where(User.username == row.created_by))
    therapist_name = (therapist.full_name or therapist.username) if therapist else row.created_by
    changes = service.param_changes_of(db, row.id)
    params = forensics.params_at(row.params or {}, changes, -1)  # the starting values
    try:
        band = radii(law_params(row.params or {})).as_dict()
    except (ParameterError, TypeError, ValueError):
        band = {}
    metrics = row.metrics or {}
    t0 = row_t0(db, row)
    story: list[Flowable] = []
    story.append(Paragraph("Session report", styles["Title"]))
    ex = row.exercise or {}
    size = ", ".join(f"{100 * float(v):.0f} cm" for v in ex.get("size", []))
    exercise = (
        f"{ex.get('kind', '?')}, size {size}, {ex.get('period', '?')} s per repetition"
        + (f", {ex['repetitions']} repetitions" if ex.get("repetitions") else "")
        + (f", {float(ex['duration']):.0f} s" if ex.get("duration") else "")
    )
    facts = [
        ["Patient", f"{patient.name} ({patient.code})"],
        ["Date of birth", patient.date_of_birth.isoformat() if patient.date_of_birth else "n/a"],
        ["Affected side", patient.affected_side or "n/a"],
        ["Therapist", therapist_name or "n/a"],
        ["Date", _when(row.started_at or row.created_at, zone)],
        [
            "Ended",
            f"{_when(row.ended_at, zone)} — {row.state}"
            + (f" ({row.reason})" if row.reason and row.reason != row.state else ""),
        ],
        ["Rig", row.rig_id],
        ["Exercise", exercise],
        ["Session", row.id],
    ]
    story.append(_table([[Paragraph(k, small), Paragraph(str(v), small)] for k, v in facts],
                        (4, 13), header=False))  # fmt: skip
    story.append(Paragraph("Parameters and live changes", h2))
    prow = [["parameter", "at the start", "at the end"]]
    for key, label, unit, scale in PARAMETERS:
        if key in (row.params or {}):
            prow.append(
                [
                    Paragraph(label, small),
                    _param(params.get(key), unit, scale),
                    _param((row.params or {}).get(key), unit, scale),
                ]
            )
    story.append(_table(prow, (7, 5, 5)))
    if band:
        text = "; ".join(
            f"{glossary.RADII[k]} ({k}) {100 * v:.1f} cm"
            for k, v in band.items()
            if k in glossary.RADII
        )
        story.append(Paragraph(f"Distances from the path at the end: {text}.", small))
    if changes:
        crow = [["time (s)", "a_h after", "by", "reason"]]
        for c in changes:
            crow.append([f"{c.t - t0:.1f}", f"{100 * (c.a_h or 0):.1f} cm", c.user,
                         Paragraph(c.reason or "", small)])  # fmt: skip
        story.append(Spacer(1, 4))
        story.append(_table(crow, (2.5, 3, 3, 8.5)))
    else:
        story.append(Paragraph("No live parameter change.", small))
    data = service.series(db, row.id, 4000)
    if data["t"]:
        story.append(KeepTogether([Paragraph("The path", h2), _path_figure(row, data, band)]))
        try:
            first = radii(law_params(params)).as_dict()
        except (ParameterError, TypeError, ValueError):
            first = band
        story.append(_time_figure(data, row.params or {}, first, changes))
    story.append(Paragraph("Metrics", h2))
    mrows = [["metric", "value", "what it means"]]
    for key, label, meaning in METRIC_MEANINGS:
        mrows.append(
            [Paragraph(label, small), _fmt(key, _get(metrics, key)), Paragraph(meaning, small)]
        )
    story.append(_table(mrows, (5.5, 3, 8.5)))
    story.append(Paragraph("Safety stops", h2))
    stops = forensics.session_stops(db, row, step=5)
    if not stops:
        story.append(Paragraph("No safety stop or fault in this session.", small))
    for i, stop in enumerate(stops, 1):
        value = stop.get("value")
        limit = stop.get("limit")
        vs = ""
        if isinstance(value, float) and isinstance(limit, float):
            scale, unit = (100.0, "cm") if stop["unit"] == "m" else (1.0, stop["unit"])
            vs = f" — {scale * value:.3g} {unit} against the limit {scale * limit:.3g} {unit}"
        block: list[Flowable] = [
            Paragraph(
                f"<b>Stop {i}</b> at {stop['t'] - t0:.1f} s: "
                f"{glossary.STOP_CAUSES.get(str(stop['cause']), str(stop['cause']))}"
                f" ({stop['which']}){vs}. {stop['explanation']}",
                small,
            ),
            _stop_figure(stop),
        ]
        story.append(KeepTogether(block))
    story.append(Paragraph("Therapist's notes", h2))
    notes = service.notes_of(db, row.id)
    if not notes:
        story.append(Paragraph("No notes.", small))
    for note in notes:
        text = note.text.replace("&", "&amp;").replace("<", "&lt;").replace("\n", "<br/>")
        when = _when(note.created_at, zone)
        story.append(Paragraph(f"<b>{note.author}</b>, {when}: {text}", small))
    story.append(Paragraph("Progress against earlier sessions", h2))
    history = [
        r
        for r in db.scalars(
            select(TherapySession)
            .where(TherapySession.patient_id == row.patient_id)
            .order_by(TherapySession.created_at)
        )
        if r.metrics is not None and r.created_at <= row.created_at
    ][-10:]
    hrows = [["date", "a_h", "H-DR", "RMS", "stops", "SPARC"]]
    for r in history:
        m = r.metrics or {}
        mark = " (this)" if r.id == row.id else ""
        hrows.append([
            _when(r.started_at or r.created_at, zone)[:16] + mark,
            _fmt("rms_error_m", (r.params or {}).get("a_h")),
            _fmt("time_fraction.H-DR", _get(m, "time_fraction.H-DR")),
            _fmt("rms_error_m", m.get("rms_error_m")),
            str(m.get("safety_stops", "n/a")),
            _fmt("smoothness_sparc", m.get("smoothness_sparc")),
        ])  # fmt: skip
    story.append(_table(hrows, (4.5, 2.5, 2.5, 2.5, 2, 2.5)))
    if len(history) >= 2:
        story.append(_progress_figure(history))
    buf = io.BytesIO()
    doc = SimpleDocTemplate(
        buf,
        pagesize=A4,
        leftMargin=2 * cm,
        rightMargin=2 * cm,
        topMargin=1.8 * cm,
        bottomMargin=1.8 * cm,
        title=f"Session report {patient.code}",
        author="rehab",
    )

    def footer(canvas: Any, document: Any) -> None:
        canvas.saveState()
        canvas.setFont("Helvetica", 7)
        canvas.drawString(2 * cm, 1.0 * cm, f"{patient.code} — session {row.id}")
        canvas.drawRightString(A4[0] - 2 * cm, 1.0 * cm, f"page {document.page}")
        canvas.restoreState()

    doc.build(story, onFirstPage=footer, onLaterPages=footer)
    return buf.getvalue()


def row_t0(db: Session, row: TherapySession) -> float:
    """Rig time (s) of the session's first stored sample (0 when none)."""
    if row.first_seq is None:
        return 0.0
    first = service.load_samples(db, row.id, row.first_seq, row.first_seq)
    if first.size:
        return float(first["t"][0])
    return 0.0
