// A past session: the path with region circles and the hand's trace coloured by region;
// charts over time with every live parameter change marked; metrics with their meaning;
// safety stops; therapist notes; CSV export; the 3D replay.
import { useMemo, useState } from "preact/hooks";
import type { AlignedData } from "uplot";
import { ApiError, api, data, type Schemas, type SessionDetail } from "../api";
import { Chart, type Mark } from "../chart";
import { REGION_BANDS, REGION_COLOURS, REGION_NAMES, cm, regionColour } from "../regions";
import { ErrorBox, Loading, fmtDate, fmtDuration, useLoad } from "../ui";
import { Workspace, type ExerciseForm } from "../workspace";
import { ReportLink, StopRecords, WhatIfCard } from "./insight";
import { ViewerFrame } from "./live";

export type Overview = Schemas["OverviewOut"];

/** Chart width to ask the server for: one min/max bucket per CSS pixel of the page's
 * column, rounded up to 200 px so that nearby widths share the server's cache. */
function chartWidth(): number {
  const main = document.querySelector("main") ?? document.body;
  const w = Math.min(main.clientWidth || window.innerWidth, 2000);
  return Math.max(200, Math.ceil(w / 200) * 200);
}

type Note = { id?: number; at?: string; created_at?: string; username?: string; author?: string; text: string };

/** Each metric: label, how to show it, what it means in one line. */
const METRICS: [string, string, (v: unknown) => string, string][] = [
  ["duration_s", "Duration", (v) => fmtDuration(Number(v)), "how long the session ran"],
  ["rms_error_m", "Typical distance from the path", (v) => cm(Number(v), 2), "root-mean-square distance of the hand from the path: lower is more accurate"],
  ["max_error_m", "Largest distance from the path", (v) => cm(Number(v), 2), "the farthest the hand went from the path"],
  ["work_patient_J", "Patient's work", (v) => `${Number(v).toFixed(1)} J`, "energy the patient put into the movement: higher means more own effort"],
  ["work_robot_positive_J", "Robot's help", (v) => `${Number(v).toFixed(1)} J`, "energy the robot added to bring the hand back"],
  ["smoothness_sparc", "Smoothness (SPARC)", (v) => (v == null ? "—" : Number(v).toFixed(2)), "closer to 0 is smoother movement (about −1.5 is smooth, −3 jerky)"],
  ["repetitions_completed", "Repetitions", (v) => (v == null ? "—" : String(v)), "laps of the exercise path completed"],
  ["speed_tracking_rms_m_s", "Speed error", (v) => (v == null ? "—" : `${(Number(v) * 100).toFixed(1)} cm/s`), "how far the hand's speed was from the exercise's speed"],
  ["safety_stops", "Safety stops", (v) => String(v), "times the robot stopped for safety (listed below)"],
  ["missing_samples", "Missing samples", (v) => String(v ?? 0), "recorded data lost between rig and server: should be 0"],
];

function Metrics({ m }: { m: Record<string, unknown> }) {
  const tf = (m.time_fraction ?? {}) as Record<string, number>;
  return (
    <div class="metrics" data-testid="metrics">
      <dl class="metric-list">
        {METRICS.filter(([k]) => k in m).map(([k, label, fmt, meaning]) => (
          <div key={k} class="metric">
            <dt>{label}</dt>
            <dd class="value">{fmt(m[k])}</dd>
            <dd class="meaning">{meaning}</dd>
          </div>
        ))}
        <div class="metric">
          <dt>Time in each band</dt>
          <dd class="value">
            {REGION_NAMES.map((n, i) => (
              <span key={n} class="tf">
                <span class="swatch" style={{ background: REGION_COLOURS[i] }} /> {n} {((tf[n] ?? 0) * 100).toFixed(0)}%
              </span>
            ))}
          </dd>
          <dd class="meaning">more time in H-DR (free band) means the patient moved well on their own</dd>
        </div>
      </dl>
    </div>
  );
}

function Notes({ sessionId }: { sessionId: string }) {
  const [version, setVersion] = useState(0);
  const notes = useLoad(async () => {
    try {
      return data(await api.GET("/api/sessions/{session_id}/notes", { params: { path: { session_id: sessionId } } })) as Note[];
    } catch (e) {
      if (e instanceof ApiError && (e.status === 404 || e.status === 405)) return null;
      throw e;
    }
  }, [sessionId, version]);
  const [text, setText] = useState("");
  const [error, setError] = useState<unknown>(null);
  const add = async (e: Event) => {
    e.preventDefault();
    if (!text.trim()) return setError(new Error("Write the note first."));
    try {
      data(await api.POST("/api/sessions/{session_id}/notes", { params: { path: { session_id: sessionId } }, body: { text: text.trim() } }));
      setText("");
      setError(null);
      setVersion((v) => v + 1);
    } catch (err) {
      setError(err);
    }
  };
  if (notes.value === null) return <p class="muted">Notes are not available on this server version.</p>;
  return (
    <div data-testid="notes">
      <ErrorBox error={notes.error} />
      <ul class="plain notes">
        {(notes.value ?? []).map((n, i) => (
          <li key={n.id ?? i}>
            <span class="muted">
              {fmtDate(n.created_at ?? n.at)} {n.username ?? n.author ?? ""}:
            </span>{" "}
            {n.text}
          </li>
        ))}
      </ul>
      {notes.value && !notes.value.length && <p class="muted">No note yet.</p>}
      <form onSubmit={add} class="row">
        <label class="grow">
          New note
          <textarea rows={2} value={text} onInput={(e) => setText(e.currentTarget.value)} data-testid="note-text" />
        </label>
        <button type="submit" data-testid="note-add">
          Add the note
        </button>
      </form>
      <ErrorBox error={error} />
    </div>
  );
}

type ParamChange = { params?: { before?: Record<string, unknown>; after?: Record<string, unknown> } };

/** "a_h 2.0 cm" or "a_h 2.0 cm at the start, 3.0 cm at the end": the session's params follow
 * its live changes, so the starting value is the first change's "before". */
function ahSummary(s: SessionDetail): string {
  const end = (s.params as Record<string, number>).a_h;
  const changes = ((s as unknown as { param_changes?: ParamChange[] }).param_changes ?? []).filter(
    (c) => typeof c.params?.before?.a_h === "number",
  );
  if (!changes.length) return `a_h ${cm(end)}`;
  const start = changes[0].params?.before?.a_h as number;
  return `a_h ${cm(start)} at the start, ${cm(end)} at the end`;
}

export function SessionReview({ sessionId }: { sessionId: string }) {
  const session = useLoad(async () => data(await api.GET("/api/sessions/{session_id}", { params: { path: { session_id: sessionId } } })) as SessionDetail, [sessionId]);
  // One request for everything drawn, sent at the same time as the session's own.
  const series = useLoad(async () => data(await api.GET("/api/sessions/{session_id}/overview", { params: { path: { session_id: sessionId }, query: { width: chartWidth() } } })), [sessionId]);
  const s = session.value;
  const d = series.value;

  const marks: Mark[] = useMemo(() => {
    if (!s) return [];
    const changes = ((s as unknown as { param_changes?: { t?: number; a_h?: number; params?: Record<string, number> }[] }).param_changes ?? []).map((c) => ({
      at: Number(c.t),
      label: `a_h → ${cm(c.a_h ?? c.params?.a_h)}`,
    }));
    if (changes.length) return changes;
    return (s.events ?? [])
      .filter((e) => e.kind === "config_applied")
      .map((e) => {
        const a = (e.snapshot as Record<string, unknown>)?.a_h as number | undefined;
        return { at: e.t, label: a != null ? `a_h → ${cm(a)}` : "parameters changed" };
      });
  }, [s]);

  const stops = (s?.events ?? []).filter((e) => ["safety_stop", "emergency_stop", "fault"].includes(e.kind));
  const t0 = d?.t0 ?? 0;
  const shifted = (m: Mark[]) => m.map((x) => ({ ...x, at: x.at - t0 }));
  const trace = useMemo(() => (d ? { points: d.trace.x as [number, number][], colours: d.trace.region.map(regionColour) } : undefined), [d]);
  const charts = useMemo(() => {
    if (!d) return null;
    const c = d.charts;
    return { distance: [c.t, c.error_cm] as AlignedData, force: [c.t, c.force_n, c.allowed_n] as AlignedData, kp: [c.t, c.k_p] as AlignedData };
  }, [d]);

  if (session.error) return <main><ErrorBox error={session.error} /></main>;
  if (!s) return <main><Loading what="the session" /></main>;
  const ex = s.exercise as unknown as ExerciseForm;
  const radii = d?.radii as { a_h: number; a_i: number; a_r: number; a_t: number } | undefined;
  const desired = d?.trace.x_des as [number, number][] | undefined;
  const mid = desired && desired.length ? desired[Math.floor(desired.length / 2)] : ex.center;
  const circles: [number, number, number, string][] | undefined = radii
    ? [
        [mid[0], mid[1], radii.a_h, REGION_COLOURS[0]],
        [mid[0], mid[1], radii.a_r, REGION_COLOURS[1]],
        [mid[0], mid[1], radii.a_t, REGION_COLOURS[2]],
      ]
    : undefined;
  const bands = radii
    ? [
        { from: 0, to: radii.a_h * 100, colour: REGION_BANDS.hdr },
        { from: radii.a_h * 100, to: radii.a_r * 100, colour: REGION_BANDS.rdr },
        { from: radii.a_r * 100, to: radii.a_t * 150, colour: REGION_BANDS.ssr },
      ]
    : [];

  return (
    <main data-testid="review" data-ready={d && s ? "yes" : "no"}>
      <div class="title-row">
        <h1>
          Session of {s.patient_name ?? "—"} <span class="muted">{s.patient_code} · {fmtDate(s.started_at ?? s.created_at)}</span>
        </h1>
        <div class="row">
          <a class="button secondary" href={`/api/sessions/${s.id}/export.csv`} download data-testid="csv">
            Export CSV (every sample)
          </a>
          {["completed", "stopped", "aborted"].includes(s.state) && <ReportLink sessionId={s.id} />}
          <a class="button secondary" href={`/patients/${s.patient_id}`}>
            The patient
          </a>
        </div>
      </div>
      <p>
        State <strong>{s.state}</strong>
        {s.reason && s.reason !== s.state ? ` (${s.reason})` : ""} on {s.rig_id}; {ahSummary(s)}; {s.samples_stored} samples stored.
      </p>
      <ErrorBox error={series.error} />
      <div class="two-col">
        <section class="card">
          <h2>The path and the hand's trace</h2>
          <Workspace exercise={ex} desired={desired} trace={trace} regionRadii={circles} testId="review-path" fit />
          <p class="muted">Dashed: the path the rig asked for. The trace is coloured by band (green free, amber restoring, red safety stop); the circles show a_h, a_r and a_t around one point of the path. Bar: 5 cm.</p>
        </section>
        <section class="card">
          <h2>What the session measured</h2>
          {s.metrics ? <Metrics m={s.metrics as Record<string, unknown>} /> : <p class="muted">The metrics are computed when the session ends.</p>}
        </section>
      </div>
      {charts ? (
        <div class="charts">
          <Chart title="Distance to the path (cm), with the bands and the parameter changes" testId="review-distance" data={charts.distance} series={[{ label: "distance (cm)", stroke: "#1f2937", width: 1.5 }]} xLabel="time (s)" yLabel="cm" yBands={bands} marks={shifted(marks)} />
          <Chart
            title="Patient's force and the force allowed (N)"
            testId="review-force"
            data={charts.force}
            series={[
              { label: "patient's force (N)", stroke: "#1f3a93", width: 1.5 },
              { label: "allowed force (N)", stroke: "#e0a100", width: 1.5, dash: [6, 4] },
            ]}
            xLabel="time (s)"
            yLabel="N"
            marks={shifted(marks)}
          />
          <Chart title="Restoring stiffness applied (N/m)" testId="review-kp" data={charts.kp} series={[{ label: "k_p (N/m)", stroke: "#6b21a8", width: 1.5 }]} xLabel="time (s)" yLabel="N/m" marks={shifted(marks)} height={180} />
        </div>
      ) : (
        <Loading what="the charts" />
      )}
      <p class="muted" data-testid="param-changes">
        {marks.length ? `${marks.length} live parameter change${marks.length > 1 ? "s" : ""} marked (dashed lines).` : "No live parameter change in this session."}
      </p>
      <section class="card">
        <h2>Safety stops</h2>
        {stops.length ? (
          <ul class="plain" data-testid="stops">
            {stops.map((e, i) => (
              <li key={i}>
                at {(e.t - t0).toFixed(1)} s — {e.kind.replace("_", " ")}: {e.detail || "no detail"}
              </li>
            ))}
          </ul>
        ) : (
          <p class="muted">No safety stop.</p>
        )}
        {stops.length > 0 && <StopRecords sessionId={s.id} t0={t0} />}
      </section>
      {["completed", "stopped", "aborted"].includes(s.state) && <WhatIfCard sessionId={s.id} aH={Number((s.params as Record<string, number>).a_h ?? 0)} />}
      <section class="card">
        <h2>Notes</h2>
        <Notes sessionId={s.id} />
      </section>
      <section class="card">
        <h2>3D replay</h2>
        <ViewerFrame src={`/viewer/session/${encodeURIComponent(s.id)}/`} title="3D replay of the session" />
      </section>
    </main>
  );
}
