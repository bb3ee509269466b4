// A past session: the path with region circles and the hand's trace coloured by region;
// charts over time with every live parameter change marked; metrics with their meaning;
// safety stops; therapist notes; CSV export; the 3D replay.
import { useMemo, useState } from "preact/hooks";
import type { AlignedData } from "uplot";
import { ApiError, api, data, type Schemas, type SessionDetail } from "../api";
import { GLOSSARY } from "../api/glossary";
import { Chart, type Band, type Mark } from "../chart";
import { REGION_BANDS, REGION_COLOURS, REGION_NAMES, cm, regionColour } from "../regions";
import { ErrorBox, Loading, fmtDate, fmtDuration, useLoad } from "../ui";
import { Workspace, type ExerciseForm } from "../workspace";
import { after, bandSteps, before, type BandStep, type ParamChange, type Radii } from "../changes";
import { Exports, StopRecords, WhatIfCard } from "./insight";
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

/** Each metric shown: key and how to show it; its label and meaning are the glossary's
 * (server/glossary.py, the PDF's words too). */
const METRIC_FORMATS: [keyof typeof GLOSSARY.metrics, (v: unknown) => string][] = [
  ["duration_s", (v) => fmtDuration(Number(v))],
  ["rms_error_m", (v) => cm(Number(v), 2)],
  ["max_error_m", (v) => cm(Number(v), 2)],
  ["work_patient_J", (v) => `${Number(v).toFixed(1)} J`],
  ["work_robot_positive_J", (v) => `${Number(v).toFixed(1)} J`],
  ["smoothness_sparc", (v) => (v == null ? "—" : Number(v).toFixed(2))],
  ["repetitions_completed", (v) => (v == null ? "—" : String(v))],
  ["speed_tracking_rms_m_s", (v) => (v == null ? "—" : `${(Number(v) * 100).toFixed(1)} cm/s`)],
  ["safety_stops", (v) => String(v)],
  ["missing_samples", (v) => String(v ?? 0)],
];
const METRICS: [string, string, (v: unknown) => string, string][] = METRIC_FORMATS.map(([k, fmt]) => [k, GLOSSARY.metrics[k].label, fmt, GLOSSARY.metrics[k].meaning]);

function Metrics({ m, changed }: { m: Record<string, unknown>; changed: boolean }) {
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
          <dd class="meaning">
            more time in H-DR (free band) means the patient moved well on their own
            {changed ? "; each moment counts in the band of the a_h then in force (it changed live, see the charts)" : ""}
          </dd>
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

/** a_h (m) at the start when a live change moved it, else ``null``: the session's params
 * follow its live changes, so the starting value is the first such change's "before". */
function startAhOf(s: SessionDetail): number | null {
  const first = (s.param_changes ?? []).find((c) => typeof before(c).a_h === "number");
  return first ? (before(first).a_h as number) : null;
}

/** "a_h 2.0 cm" or "a_h 2.0 cm at the start, 3.0 cm at the end". */
function ahSummary(s: SessionDetail): string {
  const end = (s.params as Record<string, number>).a_h;
  const start = startAhOf(s);
  return start == null ? `a_h ${cm(end)}` : `a_h ${cm(start)} at the start, ${cm(end)} at the end`;
}

/** What a live change changed, in words: "a_h 2.0 cm → 3.0 cm", other values as sent. */
function changeWords(c: ParamChange, arrowOnly = false): string {
  const a = after(c);
  const b = before(c);
  const words = Object.keys(a).map((k) =>
    k === "a_h" ? `a_h ${arrowOnly ? "" : `${cm(Number(b.a_h))} `}→ ${cm(Number(a.a_h))}` : `${k} ${arrowOnly ? "" : `${String(b[k])} `}→ ${String(a[k])}`,
  );
  return words.length ? words.join(", ") : "parameters changed";
}

/** How a change moved the outer bands, in words ("a_r 5.2 → 7.1 cm, a_t 6.2 → 8.1 cm"), from
 * the radii the server computed on each side of it; "" when they did not move or are unknown. */
function bandWords(c: ParamChange): string {
  const b = c.radii_before as Radii | null | undefined;
  const a = c.radii_after as Radii | null | undefined;
  if (!b || !a) return "";
  const moved = (["a_r", "a_t"] as const).filter((k) => Math.abs(a[k] - b[k]) >= 0.0005);
  return moved.map((k) => `${k} ${(b[k] * 100).toFixed(1)} → ${cm(a[k])}`).join(", ");
}

/** The distance chart's shading (cm): H-DR, R-DR and the safety stop beyond a_r, one set per
 * step, each over its own time. */
function stepBands(steps: BandStep[], end: number): Band[] {
  return steps.flatMap((st, i) => {
    const r = st.radii;
    const span: [number, number] = [st.from, i + 1 < steps.length ? steps[i + 1].from : end];
    if (!r || span[1] <= span[0]) return [];
    return [
      { from: 0, to: r.a_h * 100, colour: REGION_BANDS.hdr, span },
      { from: r.a_h * 100, to: r.a_r * 100, colour: REGION_BANDS.rdr, span },
      { from: r.a_r * 100, to: r.a_t * 150, colour: REGION_BANDS.ssr, span },
    ];
  });
}

export function SessionReview({ sessionId }: { sessionId: string }) {
  const session = useLoad(async () => data(await api.GET("/api/sessions/{session_id}", { params: { path: { session_id: sessionId } } })) as SessionDetail, [sessionId]);
  // One request for everything drawn, sent at the same time as the session's own.
  const series = useLoad(async () => data(await api.GET("/api/sessions/{session_id}/overview", { params: { path: { session_id: sessionId }, query: { width: chartWidth() } } })), [sessionId]);
  const s = session.value;
  const d = series.value;

  // One source for the marks, their count and the bands' steps: the session's recorded
  // parameter changes (a config_applied event that changed nothing is not a change).
  const changes = s?.param_changes ?? [];
  const marks: Mark[] = useMemo(() => changes.map((c) => ({ at: c.t, label: changeWords(c, true) })), [s]);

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
  const mid = desired?.length ? desired[Math.floor(desired.length / 2)] : ex.center;
  const circles: [number, number, number, string][] | undefined = radii
    ? [
        [mid[0], mid[1], radii.a_h, REGION_COLOURS[0]],
        [mid[0], mid[1], radii.a_r, REGION_COLOURS[1]],
        [mid[0], mid[1], radii.a_t, REGION_COLOURS[2]],
      ]
    : undefined;
  const steps = radii ? bandSteps(changes, radii, t0) : [];
  const tEnd = charts?.distance[0].length ? Math.max(Number(d?.duration_s ?? 0), charts.distance[0][charts.distance[0].length - 1]) : Number(d?.duration_s ?? 0);
  const bands = stepBands(steps, tEnd);
  // Unknown radii come first (once unknown, every earlier step is): shaded from here on.
  const shadedFrom = steps.length && !steps[0].radii ? (steps.find((st) => st.radii)?.from ?? tEnd) : null;
  const endAh = `a_h ${cm(radii?.a_h)}`;
  const startAh = startAhOf(s);

  return (
    <main data-testid="review" data-ready={d && s ? "yes" : "no"}>
      <div class="title-row">
        <h1>
          Session of {s.patient_name ?? "—"} <span class="muted">{s.patient_code} · {fmtDate(s.started_at ?? s.created_at)}</span>
        </h1>
        <div class="row">
          <a class="button secondary" href={`/patients/${s.patient_id}`}>
            The patient
          </a>
        </div>
      </div>
      <p>
        State <strong>{s.state}</strong>
        {s.reason && s.reason !== s.state ? ` (${s.reason})` : ""} on {s.rig_id}; {ahSummary(s)}; {s.samples_stored} samples stored.
      </p>
      <Exports patientId={s.patient_id} session={s} />
      <ErrorBox error={series.error} />
      <div class="two-col">
        <section class="card">
          <h2>The path and the hand's trace</h2>
          <Workspace exercise={ex} desired={desired} trace={trace} regionRadii={circles} testId="review-path" fit />
          <p class="muted" data-testid="path-legend">
            Navy line: the path the rig asked for. The trace is coloured by the band the hand was in at each moment, with the parameters then in force (green free, amber restoring, red safety stop); the circles show a_h, a_r and a_t {startAh != null ? `at the end of the session (${endAh}; ${cm(startAh)} at the start)` : `(${endAh})`} around one point of the path. Bar: 5 cm.
          </p>
        </section>
        <section class="card">
          <h2>What the session measured</h2>
          {s.metrics ? <Metrics m={s.metrics as Record<string, unknown>} changed={startAh != null} /> : <p class="muted">The metrics are computed when the session ends.</p>}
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
              { label: "allowed force (N)", stroke: REGION_COLOURS[1], width: 1.5, dash: [6, 4] },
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
      <div class="muted" data-testid="param-changes">
        {changes.length ? (
          <>
            <p>
              {changes.length} live parameter change{changes.length > 1 ? "s" : ""}, marked on the charts (dashed lines); the distance chart shades each band with the radii in force at each moment.
            </p>
            <ul class="plain">
              {changes.map((c, i) => (
                <li key={i} data-testid="param-change">
                  at {(c.t - t0).toFixed(1)} s: {changeWords(c)}
                  {c.user ? ` by ${c.user}` : ""}
                  {c.reason ? ` (${c.reason})` : ""}
                  {bandWords(c) ? <span data-testid="param-change-bands"> — bands: {bandWords(c)}</span> : null}
                </li>
              ))}
            </ul>
            {shadedFrom != null && <p>The bands are not shaded before {shadedFrom.toFixed(1)} s: a change of a, p or h_t there moved them in a way this page does not compute.</p>}
          </>
        ) : (
          <p>No live parameter change in this session.</p>
        )}
      </div>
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
      {["completed", "stopped", "aborted"].includes(s.state) && <WhatIfCard sessionId={s.id} aH={Number((s.params as Record<string, number>).a_h ?? 0)} startAH={startAh} />}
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
