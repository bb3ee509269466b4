// Insight pieces of the session page: the what-if replay (try several a_h, adopt one as an
// audited change), each safety stop as a small multiple with its sentence, and the PDF report.
// The server's answers are described at the top of docs/insight.md.
import { useState } from "preact/hooks";
import { api, data, type Session, type SessionDetail } from "../api";
import { GLOSSARY } from "../api/glossary";
import { Chart } from "../chart";
import { REGION_COLOURS, cm, parseAhCm } from "../regions";
import { ErrorBox, Loading, useLoad } from "../ui";

/** Below this share of the recorded force explained (R²), a what-if carries a warning. */
const WEAK_FIT = 0.3;

type Metrics = {
  time_fraction?: Record<string, number>;
  rms_error_m?: number | null;
  max_error_m?: number | null;
  smoothness_sparc?: number | null;
  work_patient_J?: number | null;
  safety_stop?: boolean;
  /** A person pressed the emergency stop (never in a replay). */
  emergency_stop?: boolean;
  stopped_at_s?: number | null;
};
type WhatIf = {
  params: { a_h: number };
  original: { a_h: number };
  recorded: Metrics;
  predicted: Metrics;
  fit: { force_r2: number };
  timing: { wall_s: number };
  adopt: { reason: string };
};
type Stop = {
  t: number;
  cause: string;
  which: string;
  value: number | null;
  limit: number | null;
  unit: string;
  explanation: string;
  window: { t: number[]; distance_m: number[]; speed_m_s: number[]; f_h_N: number[]; f_allowed_N: number[] };
};

const pct = (v: number | undefined) => (v == null ? "—" : `${(v * 100).toFixed(0)}%`);

/** A stop's cause in words (the server's `cause`), the glossary's. */
const CAUSE_WORDS: Record<string, string> = GLOSSARY.stop_causes;

/** A value of a stop in its unit (metres shown in cm). */
const measure = (v: number, unit: string) => (unit === "m" ? cm(v) : `${v.toFixed(unit === "N" ? 0 : 2)} ${unit}`);

/** Time in the two safety-stop zones (TS-SR + SS-SR). */
const stopZone = (m: Metrics) => {
  const f = m.time_fraction;
  return f == null ? undefined : (f["TS-SR"] ?? 0) + (f["SS-SR"] ?? 0);
};

function row(label: string, rec: string, pred: string) {
  return (
    <tr key={label}>
      <th scope="row">{label}</th>
      <td>{rec}</td>
      <td>{pred}</td>
    </tr>
  );
}

/** The what-if card of an ended session; ``aH`` is its a_h (m) at the end (the session's params follow its live changes),
 * ``startAH`` the one at its start when a live change moved it, even back to where it began (else ``null``). */
export function WhatIfCard({ sessionId, aH, startAH = null }: { sessionId: string; aH: number; startAH?: number | null }) {
  const [value, setValue] = useState((aH * 100).toFixed(1));
  const [tries, setTries] = useState<WhatIf[]>([]);
  const [busy, setBusy] = useState(false);
  const [error, setError] = useState<unknown>(null);
  const [adopted, setAdopted] = useState<{ a_h: number; text: string } | null>(null);
  const parsed = parseAhCm(value);
  const run = async (e: Event) => {
    e.preventDefault();
    if (parsed.value == null) return;
    const a_h = parsed.value / 100;
    setBusy(true);
    setError(null);
    try {
      const out = data(await api.POST("/api/sessions/{session_id}/what-if", { params: { path: { session_id: sessionId } }, body: { a_h } })) as unknown as WhatIf;
      setTries((t) => [out, ...t.filter((x) => x.params.a_h !== out.params.a_h)].slice(0, 4));
    } catch (err) {
      setError(err);
    } finally {
      setBusy(false);
    }
  };
  const adopt = async (w: WhatIf) => {
    setError(null);
    try {
      const out = data(await api.POST("/api/sessions/{session_id}/what-if/adopt", { params: { path: { session_id: sessionId } }, body: { a_h: w.params.a_h, reason: "" } })) as unknown as { reason: string; changed: boolean };
      setAdopted({
        a_h: w.params.a_h,
        text: out.changed ? `The patient's a_h is now ${cm(w.params.a_h)}; the change is in the audit trail with the reason "${out.reason}".` : `${cm(w.params.a_h)} is already the patient's a_h; nothing changed.`,
      });
    } catch (err) {
      setError(err);
    }
  };
  return (
    <section class="card" data-testid="what-if">
      <h2>What if? Replay this session with another free band</h2>
      <p class="muted">
        A model of this patient, fitted to this recording, re-runs the exercise in the simulator with the a_h you choose. {startAH != null ? (
          <>
            This session's a_h changed live: {cm(startAH)} at the start, <span data-testid="what-if-session-a-h">{cm(aH)}</span> at the end (the changes are listed above); the recording compared below is the whole session.
          </>
        ) : (
          <>
            This session ran with a_h <span data-testid="what-if-session-a-h">{cm(aH)}</span> throughout.
          </>
        )} Read a prediction as a direction and a size, not a promise: a patient may move differently when the band changes.
      </p>
      <form onSubmit={run} class="row">
        <label>
          a_h (cm)
          <input type="text" inputMode="decimal" value={value} onInput={(e) => setValue(e.currentTarget.value)} aria-invalid={parsed.error ? "true" : undefined} aria-describedby="what-if-a-h-error" data-testid="what-if-a-h" />
        </label>
        <button type="submit" disabled={busy || parsed.value == null} data-testid="what-if-run">
          {busy ? "Replaying…" : "Replay"}
        </button>
      </form>
      {parsed.error && (
        <p class="error" role="alert" id="what-if-a-h-error" data-testid="what-if-a-h-error">
          {parsed.error}
        </p>
      )}
      {busy && <Loading what="the replay (a few seconds)" />}
      <ErrorBox error={error} />
      {adopted && <p data-testid="what-if-adopted">{adopted.text}</p>}
      {tries.map((w) => (
        <div key={w.params.a_h} class="what-if-result">
          <div class="table-wrap">
          <table class="list what-if" data-testid="what-if-table">
            <caption>
              a_h {cm(w.params.a_h)} — the model explains {(w.fit.force_r2 * 100).toFixed(0)}% of the patient's recorded force; replayed in {w.timing.wall_s.toFixed(1)} s
            </caption>
            <thead>
              <tr>
                <th />
                <th scope="col">recorded (a_h {cm(w.original.a_h)} at the end)</th>
                <th scope="col">predicted (a_h {cm(w.params.a_h)})</th>
              </tr>
            </thead>
            <tbody>
              {row("time in the free band: moving on their own", pct(w.recorded.time_fraction?.["H-DR"]), pct(w.predicted.time_fraction?.["H-DR"]))}
              {row("time in the restoring band: the robot brings the hand back", pct(w.recorded.time_fraction?.["R-DR"]), pct(w.predicted.time_fraction?.["R-DR"]))}
              {row("time in the safety-stop zones", pct(stopZone(w.recorded)), pct(stopZone(w.predicted)))}
              {row("typical distance from the path (RMS)", cm(w.recorded.rms_error_m, 2), cm(w.predicted.rms_error_m, 2))}
              {row("largest distance from the path", cm(w.recorded.max_error_m, 1), cm(w.predicted.max_error_m, 1))}
              {row("safety stop: the rig stopped on its own", w.recorded.safety_stop ? "yes" : "no", w.predicted.safety_stop ? "yes" : "no")}
              {w.recorded.emergency_stop && row("emergency stop pressed by a person", `yes${w.recorded.stopped_at_s != null ? `, at ${w.recorded.stopped_at_s.toFixed(1)} s` : ""}`, "not predicted: a replay has no one to press it")}
            </tbody>
          </table>
          </div>
          {w.recorded.emergency_stop && (
            <p class="muted" data-testid="what-if-estop">
              This session ended with an emergency stop that a person pressed: it is not a safety stop, and no free band, wider or narrower, would have avoided it.
            </p>
          )}
          {w.fit.force_r2 < WEAK_FIT && (
            <p class="notice" role="note" data-testid="what-if-weak">
              The patient model explains only {(w.fit.force_r2 * 100).toFixed(0)}% of the force this patient recorded: read this prediction as a rough guide, not a measurement, and
              weigh it against what you saw in the session.
            </p>
          )}
          {adopted?.a_h === w.params.a_h ? (
            <p class="muted">Adopted.</p>
          ) : (
            <button type="button" class="secondary" onClick={() => adopt(w)} data-testid="what-if-adopt">
              {w.fit.force_r2 < WEAK_FIT ? "Adopt anyway:" : "Adopt"} a_h {cm(w.params.a_h)} for this patient
            </button>
          )}
        </div>
      ))}
    </section>
  );
}

export function StopRecords({ sessionId, t0 }: { sessionId: string; t0: number }) {
  const stops = useLoad(async () => {
    const out = data(await api.GET("/api/sessions/{session_id}/stops", { params: { path: { session_id: sessionId }, query: { step: 5 } } })) as unknown as { stops: Stop[] };
    return out.stops;
  }, [sessionId]);
  if (stops.error) return <ErrorBox error={stops.error} />;
  if (!stops.value) return <Loading what="the stops" />;
  if (!stops.value.length) return null;
  return (
    <div data-testid="stop-records">
      {stops.value.map((s, i) => (
        <div key={i} class="stop-record">
          <p>
            <strong>
              at {(s.t - t0).toFixed(1)} s — {CAUSE_WORDS[s.cause] ?? s.cause} ({s.which})
            </strong>
            {s.value != null && s.limit != null ? `: ${measure(s.value, s.unit)} against the limit ${measure(s.limit, s.unit)}. ` : ". "}
            <span data-testid="stop-explanation">{s.explanation}</span>
          </p>
          <div class="stop-charts">
            <Chart title="distance (cm)" testId={`stop-${i}-distance`} data={[s.window.t, s.window.distance_m.map((v) => v * 100)]} series={[{ label: "distance (cm)", stroke: "#1f2937", width: 1.5 }]} xLabel="s from the stop" yLabel="cm" height={140} />
            <Chart title="speed (m/s)" testId={`stop-${i}-speed`} data={[s.window.t, s.window.speed_m_s]} series={[{ label: "speed (m/s)", stroke: REGION_COLOURS[1], width: 1.5 }]} xLabel="s from the stop" yLabel="m/s" height={140} />
            <Chart
              title="force (N)"
              testId={`stop-${i}-force`}
              data={[s.window.t, s.window.f_h_N, s.window.f_allowed_N]}
              series={[
                { label: "patient (N)", stroke: "#1f3a93", width: 1.5 },
                { label: "allowed (N)", stroke: REGION_COLOURS[0], width: 1.5, dash: [6, 4] },
              ]}
              xLabel="s from the stop"
              yLabel="N"
              height={140}
            />
          </div>
        </div>
      ))}
    </div>
  );
}

/** The CSV export's size for ``samples`` rows (about 170 bytes each, see the API), in words. */
function csvSize(samples: number): string {
  const mb = (samples * 170) / 1e6;
  return mb < 1 ? `${Math.max(1, Math.round(mb * 1000))} kB` : `${mb < 10 ? mb.toFixed(1) : Math.round(mb)} MB`;
}

/** States of a session that has something to report. */
export const ENDED = ["completed", "stopped", "aborted"];

/** Every download of a session and its patient, together (review and patient pages): the
 * session's PDF report, its 50 Hz spreadsheet CSV, every sample as CSV or Parquet, and the
 * patient's FHIR record. Without ``session`` (a patient with no ended session yet), the
 * FHIR record alone. */
export function Exports({ patientId, session: s, label }: { patientId: number; session?: SessionDetail | Session | null; label?: string }) {
  const n = (s as SessionDetail | undefined)?.samples_stored ?? 0;
  const ended = s != null && ENDED.includes(s.state);
  return (
    <div class="row exports" data-testid="exports">
      <span class="muted">{label ?? "Download:"}</span>
      {ended && (
        <a class="button secondary" href={`/api/sessions/${s.id}/report.pdf`} download data-testid="report-pdf">
          Report (PDF)
        </a>
      )}
      {s && (
        <>
          <a class="button secondary" href={`/api/sessions/${s.id}/export-50hz.csv`} download data-testid="csv-50hz">
            Spreadsheet (CSV, 50 rows a second{n ? `, about ${csvSize(n / 20)}` : ""})
          </a>
          <a class="button secondary" href={`/api/sessions/${s.id}/export.csv`} download data-testid="csv">
            Export CSV (every sample{n ? `, about ${csvSize(n)}` : ""})
          </a>
          <a class="button secondary" href={`/api/sessions/${s.id}/export.parquet`} download data-testid="parquet">
            Parquet for analysis (every sample)
          </a>
        </>
      )}
      <a class="button secondary" href={`/api/patients/${patientId}/fhir`} download data-testid="fhir">
        The patient's FHIR record
      </a>
    </div>
  );
}

type StopsSummary = { summary: string; by_cause: Record<string, number>; per_hour: number | null };

/** How often and why the patient's sessions stopped (progress page). */
export function StopsAcrossSessions({ patientId }: { patientId: number }) {
  const stops = useLoad(async () => data(await api.GET("/api/patients/{patient_id}/stops", { params: { path: { patient_id: patientId } } })) as unknown as StopsSummary, [patientId]);
  if (stops.error) return <ErrorBox error={stops.error} />;
  if (!stops.value) return <Loading what="the safety stops" />;
  const s = stops.value;
  return (
    <section class="card" data-testid="stops-summary">
      <h2>Safety stops across sessions</h2>
      <p>
        {s.summary}
        {s.per_hour != null && s.per_hour > 0 ? ` About ${s.per_hour.toFixed(1)} per hour of exercise.` : ""}
      </p>
    </section>
  );
}
