// Progress: each metric across the patient's sessions, with the a_h in force during each.
import { api, data, getJson } from "../api";
import { Chart } from "../chart";
import { REGION_COLOURS } from "../regions";
import { ErrorBox, Loading, fmtDate, useLoad } from "../ui";
import { StopsAcrossSessions } from "./insight";

type ProgressOut = {
  sessions: { id: string; started_at: string | null; state: string; a_h: number | null }[];
  series: Record<string, (number | null)[]>;
  recommendation: { recommended_a_h: number; change: string; reason: string };
  current_a_h: number;
};

type Axis = "zero" | "percent" | "sparc";

/** Each plot: the series key, its title, the legend's words, the axis unit, the value shown
 * (from SI), and whether the axis starts at 0 (so that a small change is not drawn as a
 * big one; SPARC, negative, spans down to −4 at least: −1.5 is smooth, −3 jerky). */
const PLOTS: [string, string, string, string, (v: number) => number, Axis][] = [
  ["time_fraction_hdr", "Time in the free band (%)", "time in the free band (%)", "%", (v) => v * 100, "percent"],
  ["rms_error_m", "Typical distance from the path (cm)", "typical distance (cm)", "cm", (v) => v * 100, "zero"],
  ["work_patient_J_per_min", "Patient's work per minute (J/min)", "patient's work (J/min)", "J/min", (v) => v, "zero"],
  ["smoothness_sparc", "Smoothness (SPARC, closer to 0 is smoother)", "SPARC", "SPARC", (v) => v, "sparc"],
  ["safety_stops", "Safety stops", "safety stops", "count", (v) => v, "zero"],
];

function yRange(values: (number | null)[], kind: Axis): [number, number] {
  if (kind === "percent") return [0, 100];
  if (kind === "sparc") return [Math.min(-4, ...values.map((v) => (v ?? 0) - 0.2)), 0];
  const top = Math.max(0, ...values.map((v) => v ?? 0));
  return [0, top > 0 ? top * 1.2 : 1];
}

export function Progress({ patientId }: { patientId: number }) {
  const patient = useLoad(async () => data(await api.GET("/api/patients/{patient_id}", { params: { path: { patient_id: patientId } } })), [patientId]);
  const prog = useLoad(() => getJson<ProgressOut>(`/api/patients/${patientId}/progress`), [patientId]);
  const p = prog.value;
  if (prog.error || patient.error) return <main><ErrorBox error={prog.error ?? patient.error} /></main>;
  if (!p) return <main><Loading what="the progress" /></main>;
  const n = p.sessions.length;
  const x = p.sessions.map((_, i) => i + 1);
  const ah = (p.series.a_h ?? p.sessions.map((s) => s.a_h)).map((v) => (v == null ? null : v * 100));
  return (
    <main>
      <h1>
        Progress of {patient.value?.name ?? "…"} <span class="muted">{patient.value?.code}</span>
      </h1>
      <p>
        <a href={`/patients/${patientId}`}>Back to the patient</a>
      </p>
      {!n ? (
        <p class="muted">No finished session yet: progress appears after the first one.</p>
      ) : (
        <div class="charts" data-testid="progress-charts">
          {PLOTS.filter(([k]) => k in p.series).map(([k, title, legend, unit, f, kind]) => {
            const values = p.series[k].map((v) => (v == null ? null : f(v)));
            return (
            <Chart
              key={k}
              title={`${title}, with a_h (cm) in force`}
              data={[x, values, ah] as unknown as [number[], number[], number[]]}
              series={[
                { label: legend, stroke: "#1f3a93", width: 2, points: { show: true, size: 7 } },
                { label: "a_h in force (cm)", stroke: REGION_COLOURS[0], width: 2, dash: [5, 4], scale: "y2", points: { show: true, size: 6 } },
              ]}
              y2Label="a_h (cm)"
              xTicks={{ splits: x, labels: x.map(String) }}
              xRange={[0.5, Math.max(1, n) + 0.5]}
              xLabel="session number"
              yLabel={unit}
              yRange={yRange(values, kind)}
              height={190}
            />
            );
          })}
        </div>
      )}
      <StopsAcrossSessions patientId={patientId} />
      <section class="card">
        <h2>Sessions</h2>
        <ol>
          {p.sessions.map((s) => (
            <li key={s.id}>
              <a href={`/sessions/${s.id}`}>{fmtDate(s.started_at)}</a> — {s.state}, a_h {s.a_h == null ? "—" : `${(s.a_h * 100).toFixed(1)} cm`}
            </li>
          ))}
        </ol>
      </section>
    </main>
  );
}
