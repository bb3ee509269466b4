// Start a session: pick an online rig (busy rigs show the session that holds them), set the
// exercise (drawn to scale in the workspace), start; a created session can be cancelled.
import { useState } from "preact/hooks";
import { api, data, type Session } from "../api";
import { useRigs } from "../main";
import { navigate } from "../router";
import { ErrorBox, Loading, useLoad } from "../ui";
import { Workspace, type ExerciseForm } from "../workspace";
import { cm } from "../regions";

export function NewSession({ patientId }: { patientId: number }) {
  const rigs = useRigs();
  const patient = useLoad(async () => (patientId ? data(await api.GET("/api/patients/{patient_id}", { params: { path: { patient_id: patientId } } })) : undefined), [patientId]);
  const [rigId, setRigId] = useState("");
  const [ex, setEx] = useState<ExerciseForm>({ kind: "circle", center: [0, 0.45], size: [0.1, 0.1], angle: 0, period: 8, repetitions: null, duration: null });
  const [limit, setLimit] = useState<"open" | "repetitions" | "duration">("open");
  const [error, setError] = useState<unknown>(null);
  const [created, setCreated] = useState<Session | null>(null);
  const [busy, setBusy] = useState(false);

  const online = rigs.filter((r) => r.online);
  const free = online.filter((r) => r.state !== "running" && !r.session_id);
  const chosen = rigId || free[0]?.id || "";
  const set = (patch: Partial<ExerciseForm>) => setEx({ ...ex, ...patch });
  // The chosen rig's arm from /api/rigs (the nominal arm when the rig does not report its own).
  const geometry = online.find((r) => r.id === chosen)?.geometry ?? rigs[0]?.geometry;

  const exercise = () => ({
    kind: ex.kind,
    center: ex.center,
    size: ex.kind === "circle" ? ([ex.size[0], ex.size[0]] as [number, number]) : ex.size,
    angle: ex.angle,
    period: ex.period,
    repetitions: limit === "repetitions" ? ex.repetitions ?? 10 : null,
    duration: limit === "duration" ? ex.duration ?? 300 : null,
  });

  const create = async (start: boolean) => {
    setBusy(true);
    setError(null);
    try {
      const s = data(await api.POST("/api/sessions", { body: { patient_id: patientId, rig_id: chosen, exercise: exercise(), start } }));
      if (start) navigate(`/sessions/${s.id}/live`);
      else setCreated(s);
    } catch (e) {
      setError(e);
    } finally {
      setBusy(false);
    }
  };
  const startCreated = async () => {
    if (!created) return;
    try {
      data(await api.POST("/api/sessions/{session_id}/start", { params: { path: { session_id: created.id } } }));
      navigate(`/sessions/${created.id}/live`);
    } catch (e) {
      setError(e);
    }
  };
  const cancel = async () => {
    if (!created) return;
    try {
      data(await api.POST("/api/sessions/{session_id}/cancel", { params: { path: { session_id: created.id } }, body: { reason: "cancelled before start" } }));
      setCreated(null);
    } catch (e) {
      setError(e);
    }
  };

  if (!patientId) return <main><p class="error">Choose a patient first: open the patient and press “Start a session”.</p></main>;
  if (patient.error) return <main><ErrorBox error={patient.error} /></main>;
  const p = patient.value;
  if (!p) return <main><Loading what="the patient" /></main>;
  const reach = geometry?.reach_max_m ?? 0.8;
  const inner = geometry?.reach_min_m ?? 0;
  const clearance = (geometry?.margin_m ?? 0.02) + p.effective.radii.a_t;
  const num = (v: string, fallback: number) => (Number.isFinite(Number(v)) && v !== "" ? Number(v) : fallback);

  return (
    <main>
      <h1>
        Start a session for {p.name} <span class="muted">{p.code}</span>
      </h1>
      <p class="muted">
        Stage {p.stage_code}, free band a_h {cm(p.effective.radii.a_h)}, restoring band to {cm(p.effective.radii.a_r)}.
      </p>
      <div class="two-col">
        <section class="card">
          <h2>Rig</h2>
          {!online.length && <p class="error">No rig is online. Switch a rig on (or start the simulator) and wait a few seconds.</p>}
          {online.length > 0 && (
          <fieldset class="rigs" data-testid="rig-picker">
            <legend>Online rigs</legend>
            {online.map((r) => {
              const busyRig = r.state === "running" || !!r.session_id;
              return (
                <label key={r.id} class={busyRig ? "busy" : ""}>
                  <input type="radio" name="rig" value={r.id} checked={chosen === r.id} disabled={busyRig} onChange={() => setRigId(r.id)} />
                  {r.id} — {busyRig ? <>busy with session <a href={`/sessions/${r.session_id}/live`}>{r.session_id.slice(0, 8)}</a></> : r.state}
                </label>
              );
            })}
          </fieldset>
          )}
          <h2>Exercise</h2>
          <div class="form-grid">
            <label>
              Path
              <select value={ex.kind} onChange={(e) => set({ kind: e.currentTarget.value as ExerciseForm["kind"] })} data-testid="exercise-kind">
                <option value="circle">circle</option>
                <option value="ellipse">ellipse</option>
                <option value="line">straight line (back and forth)</option>
                <option value="figure8">figure of eight</option>
              </select>
            </label>
            <label>
              {ex.kind === "circle" ? "Radius (cm)" : ex.kind === "line" ? "Half-length (cm)" : ex.kind === "ellipse" ? "Semi-axis x (cm)" : "Width (cm)"}
              <input type="number" min={1} max={60} step={0.5} value={ex.size[0] * 100} onInput={(e) => set({ size: [num(e.currentTarget.value, 10) / 100, ex.size[1]] })} data-testid="exercise-size" />
            </label>
            {(ex.kind === "ellipse" || ex.kind === "figure8") && (
              <label>
                {ex.kind === "ellipse" ? "Semi-axis y (cm)" : "Height (cm)"}
                <input type="number" min={1} max={60} step={0.5} value={ex.size[1] * 100} onInput={(e) => set({ size: [ex.size[0], num(e.currentTarget.value, 10) / 100] })} />
              </label>
            )}
            <label>
              Centre x (cm)
              <input type="number" step={1} value={ex.center[0] * 100} onInput={(e) => set({ center: [num(e.currentTarget.value, 0) / 100, ex.center[1]] })} />
            </label>
            <label>
              Centre y (cm, away from the base)
              <input type="number" step={1} value={ex.center[1] * 100} onInput={(e) => set({ center: [ex.center[0], num(e.currentTarget.value, 45) / 100] })} />
            </label>
            {(ex.kind === "ellipse" || ex.kind === "line") && (
              <label>
                Angle (°)
                <input type="number" min={-180} max={180} step={5} value={Math.round((ex.angle * 180) / Math.PI)} onInput={(e) => set({ angle: (num(e.currentTarget.value, 0) * Math.PI) / 180 })} />
              </label>
            )}
            <label>
              Speed: seconds per repetition
              <input type="number" min={1} max={120} step={0.5} value={ex.period} onInput={(e) => set({ period: num(e.currentTarget.value, 8) })} data-testid="exercise-period" />
            </label>
            <label>
              Ends after
              <select value={limit} onChange={(e) => setLimit(e.currentTarget.value as typeof limit)}>
                <option value="open">I press Stop</option>
                <option value="repetitions">a number of repetitions</option>
                <option value="duration">a duration</option>
              </select>
            </label>
            {limit === "repetitions" && (
              <label>
                Repetitions
                <input type="number" min={1} max={1000} value={ex.repetitions ?? 10} onInput={(e) => set({ repetitions: num(e.currentTarget.value, 10) })} />
              </label>
            )}
            {limit === "duration" && (
              <label>
                Duration (min)
                <input type="number" min={0.5} max={120} step={0.5} value={(ex.duration ?? 300) / 60} onInput={(e) => set({ duration: num(e.currentTarget.value, 5) * 60 })} />
              </label>
            )}
          </div>
        </section>
        <section class="card">
          <h2>Drawn to scale</h2>
          <Workspace
            exercise={{ ...ex, size: ex.kind === "circle" ? [ex.size[0], ex.size[0]] : ex.size }}
            reach={reach}
            inner={inner}
            base={(geometry?.base_m as [number, number] | undefined) ?? [0, 0]}
            clearance={clearance}
            testId="exercise-drawing"
          />
          <p class="muted" data-testid="workspace-legend">
            Grey: what the arm reaches{geometry ? ` (links ${cm(geometry.l1_m, 0)} + ${cm(geometry.l2_m, 0)})` : ""}, up to {cm(reach, 0)} from the base. Green: where
            the path must stay for this patient ({cm(inner + clearance, 0)} to {cm(reach - clearance, 0)}: {cm(geometry?.margin_m ?? 0.02, 0)} from the edges plus the
            safety band a_t {cm(p.effective.radii.a_t)}). Grid lines every 10 cm.
            {(!geometry || geometry.source === "nominal") && " The rig does not report its arm yet: this is the product's nominal arm."}
          </p>
        </section>
      </div>
      <ErrorBox error={error} />
      {created ? (
        <div class="card" data-testid="created-session">
          <p>
            Session {created.id.slice(0, 8)} is prepared on {created.rig_id} but not started.
          </p>
          <div class="row">
            <button onClick={startCreated}>Start it now</button>
            <button class="secondary" onClick={cancel} data-testid="cancel-session">
              Cancel the session
            </button>
          </div>
        </div>
      ) : (
        <div class="row">
          <button disabled={busy || !chosen} onClick={() => create(true)} data-testid="start">
            {busy ? "Starting…" : chosen ? `Start on ${chosen}` : "Pick a rig to start"}
          </button>
          <button class="secondary" disabled={busy || !chosen} onClick={() => create(false)}>
            Prepare without starting
          </button>
        </div>
      )}
    </main>
  );
}
