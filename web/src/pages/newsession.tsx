// Start a session: pick an online rig (busy rigs show the session that holds them), set the
// exercise (drawn to scale in the workspace), start; a created session can be cancelled.
import { useEffect, useState } from "preact/hooks";
import { api, data, type Schemas, type Session } from "../api";
import { useRigs } from "../rigs";
import { navigate } from "../router";
import { ErrorBox, Loading, busyWords, inView, useLoad } from "../ui";
import { Workspace, type ExerciseForm } from "../workspace";
import { DURATION_S, MAX_SPEED_CM_S, PERIOD_S, REPETITIONS, checkExercise, peakSpeedCmS, problemWords, refusalWords, type Fields, type Limit } from "../exercise";
import { reachOf } from "../reach";
import { cm } from "../regions";


export function NewSession({ patientId }: { patientId: number }) {
  const rigs = useRigs();
  const patient = useLoad(async () => (patientId ? data(await api.GET("/api/patients/{patient_id}", { params: { path: { patient_id: patientId } } })) : undefined), [patientId]);
  const [rigId, setRigId] = useState("");
  const [kind, setKind] = useState<ExerciseForm["kind"]>("circle");
  const [fields, setFields] = useState<Fields>({ size0: "10", size1: "10", cx: "0", cy: "45", angle: "0", period: "8", repetitions: "10", minutes: "5" });
  const [limit, setLimit] = useState<Limit>("open");
  const [error, setError] = useState<unknown>(null);
  const [created, setCreated] = useState<Session | null>(null);
  const [busy, setBusy] = useState(false);

  const online = rigs.filter((r) => r.online);
  const free = online.filter((r) => r.state !== "running" && !r.session_id);
  const chosen = rigId || free[0]?.id || "";
  const set = (patch: Partial<Fields>) => setFields({ ...fields, ...patch });
  // The chosen rig's reach from /api/rigs (the nominal arm when the rig does not report its
  // own): the ring (the rig's margin plus the patient's a_t from its edges) or the rectangle
  // (the margin from its edges) a path must stay in.
  const geometry = online.find((r) => r.id === chosen)?.geometry ?? rigs[0]?.geometry;
  const p = patient.value;
  const area = reachOf(geometry, p?.effective.radii.a_t ?? 0);
  const { exercise: ex, problems: typed } = checkExercise(kind, fields, limit);
  // The rig's own check of the exercise as typed (its reach with this patient's a_t, the
  // path's speed), asked of the server a moment after the fields last changed: the answer
  // for the exercise and rig now on the form is what Start waits for.
  const exercise = ex && { ...ex, size: kind === "circle" ? ([ex.size[0], ex.size[0]] as [number, number]) : ex.size };
  const asking = exercise ? JSON.stringify([chosen, exercise]) : "";
  const [checked, setChecked] = useState<{ key: string; problem: Schemas["ExerciseProblemOut"] | null; error: string }>({ key: "", problem: null, error: "" });
  useEffect(() => {
    if (!exercise || !patientId) return;
    const key = asking;
    const timer = setTimeout(async () => {
      try {
        const out = data(await api.POST("/api/exercise-check", { body: { patient_id: patientId, rig_id: chosen || "nominal", exercise } }));
        setChecked({ key, problem: out.problem ?? null, error: "" });
      } catch (e) {
        setChecked({ key, problem: null, error: e instanceof Error ? e.message : String(e) });
      }
    }, 150);
    return () => clearTimeout(timer);
  }, [asking, patientId]);
  const pending = !!exercise && checked.key !== asking;
  const rigSays = !pending && exercise ? checked : null;
  const problems = [
    ...typed,
    ...(pending ? [{ field: "path" as const, text: "Checking the exercise against the rig…" }] : []),
    ...(rigSays?.problem ? [{ field: "path" as const, text: problemWords(rigSays.problem, area, exercise?.period ?? null) }] : []),
    ...(rigSays?.error ? [{ field: "path" as const, text: `The exercise could not be checked: ${rigSays.error}` }] : []),
  ];
  const problem = (field: keyof Fields) => problems.find((q) => q.field === field)?.text;

  const create = async (start: boolean) => {
    if (!exercise || problems.length) return;
    setBusy(true);
    setError(null);
    try {
      const s = data(await api.POST("/api/sessions", { body: { patient_id: patientId, rig_id: chosen, exercise, start } }));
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
  if (!p) return <main><Loading what="the patient" /></main>;
  /** One exercise field (text as typed) with its problem under it. */
  const field = (name: keyof Fields, label: string, attrs: Record<string, number>, testId?: string) => {
    const wrong = problem(name);
    return (
      <label>
        {label}
        <input
          type="number"
          {...attrs}
          value={fields[name]}
          onInput={(e) => set({ [name]: e.currentTarget.value })}
          aria-invalid={!!wrong}
          aria-describedby={wrong ? `problem-${name}` : undefined}
          data-testid={testId}
        />
        {wrong && (
          <span class="error field-error" id={`problem-${name}`} data-testid={`problem-${name}`}>
            {wrong}
          </span>
        )}
      </label>
    );
  };
  // Why Start is off, in words: no free rig, then each problem of the exercise.
  const reasons = [...(chosen ? [] : [online.length ? "Every online rig is busy: wait for it or pick another." : "No rig is online."]), ...problems.map((q) => q.text)];
  const blocked = reasons.length > 0;
  const refusal = error ? refusalWords(error, area, exercise?.period ?? null, chosen) : "";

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
                  <span>
                    {r.id} — {busyRig ? <>busy with <a href={`/sessions/${r.session_id}/live`} data-testid={`busy-${r.id}`}>{busyWords(r)}</a></> : r.state}
                  </span>
                </label>
              );
            })}
          </fieldset>
          )}
          <h2>Exercise</h2>
          <div class="form-grid">
            <label>
              Path
              <select value={kind} onChange={(e) => setKind(e.currentTarget.value as ExerciseForm["kind"])} data-testid="exercise-kind">
                <option value="circle">circle</option>
                <option value="ellipse">ellipse</option>
                <option value="line">straight line (back and forth)</option>
                <option value="figure8">figure of eight</option>
              </select>
            </label>
            {field("size0", kind === "circle" ? "Radius (cm)" : kind === "line" ? "Half-length (cm)" : kind === "ellipse" ? "Semi-axis x (cm)" : "Width (cm)", { min: 0.5, max: 60, step: 0.5 }, "exercise-size")}
            {(kind === "ellipse" || kind === "figure8") && field("size1", kind === "ellipse" ? "Semi-axis y (cm)" : "Height (cm)", { min: 0.5, max: 60, step: 0.5 }, "exercise-size-y")}
            {field("cx", "Centre x (cm)", { step: 1 })}
            {field("cy", "Centre y (cm, away from the base)", { step: 1 })}
            {(kind === "ellipse" || kind === "line") && field("angle", "Angle (°)", { min: -180, max: 180, step: 5 })}
            {field("period", "Speed: seconds per repetition", { min: PERIOD_S[0], max: PERIOD_S[1], step: 0.5 }, "exercise-period")}
            <label>
              Ends after
              <select value={limit} onChange={(e) => setLimit(e.currentTarget.value as Limit)}>
                <option value="open">I press Stop</option>
                <option value="repetitions">a number of repetitions</option>
                <option value="duration">a duration</option>
              </select>
            </label>
            {limit === "repetitions" && field("repetitions", "Repetitions", { min: REPETITIONS[0], max: REPETITIONS[1], step: 1 })}
            {limit === "duration" && field("minutes", "Duration (min)", { min: 0.5, max: DURATION_S[1] / 60, step: 0.5 })}
          </div>
          <p class="muted">
            The rig accepts {PERIOD_S[0]} to {PERIOD_S[1]} s per repetition and a hand speed up to {MAX_SPEED_CM_S} cm/s{ex ? `; this path peaks at ${peakSpeedCmS(ex).toFixed(0)} cm/s` : ""}.
          </p>
        </section>
        <section class="card">
          <h2>Drawn to scale</h2>
          {ex ? (
            <Workspace
              exercise={{ ...ex, size: kind === "circle" ? [ex.size[0], ex.size[0]] : ex.size }}
              area={area}
              testId="exercise-drawing"
            />
          ) : (
            <p class="muted" data-testid="no-drawing">
              Nothing is drawn until the size, centre, angle and speed are valid (see the fields in red).
            </p>
          )}
          <p class="muted" data-testid="workspace-legend">
            {area.kind === "ring" && (
              <>
                Grey: what the arm reaches{geometry?.l1_m && geometry.l2_m ? ` (links ${cm(geometry.l1_m, 0)} + ${cm(geometry.l2_m, 0)})` : ""}, up to {cm(area.outer, 0)} from the base. Green: where
                the path must stay for this patient ({cm(area.lo, 0)} to {cm(area.hi, 0)}: {cm(geometry?.margin_m ?? 0.02, 0)} from the edges plus the
                safety band a_t {cm(p.effective.radii.a_t)}). Grid lines every 10 cm.
                {(!geometry || geometry.source === "nominal") && " The rig does not report its arm yet: this is the product's nominal arm."}
              </>
            )}
            {area.kind === "box" && (
              <>
                Grey: what the gantry's handle reaches (x {cm(area.box.x[0], 0)} to {cm(area.box.x[1], 0)}, y {cm(area.box.y[0], 0)} to {cm(area.box.y[1], 0)}), with its two rails and
                the beam and carriage that carry the handle. Green: where the path must stay for this patient (x {cm(area.usable.x[0], 0)} to {cm(area.usable.x[1], 0)}, y{" "}
                {cm(area.usable.y[0], 0)} to {cm(area.usable.y[1], 0)}: {cm(geometry?.margin_m ?? 0.02, 0)} inside its edges). Grid lines every 10 cm.
              </>
            )}
            {area.kind === "unreported" && "This xy gantry does not report its workspace yet: the path cannot be checked here, the rig checks it when the session starts. Grid lines every 10 cm."}
          </p>
        </section>
      </div>
      {/* The actions stay at the bottom of the window while the form scrolls (Start is in
          reach at 1280x800 without scrolling), with why Start is off and the rig's refusal. */}
      <div class="start-bar" data-testid="start-bar">
        {refusal && (
          <p class="error" role="alert" data-testid="start-error" ref={inView}>
            {refusal}
          </p>
        )}
        {created ? (
          <div class="card" data-testid="created-session">
            <p>
              The session is prepared on {created.rig_id} but not started.
            </p>
            <div class="row">
              <button type="button" onClick={startCreated}>Start it now</button>
              <button type="button" class="secondary" onClick={cancel} data-testid="cancel-session">
                Cancel the session
              </button>
            </div>
          </div>
        ) : (
          <>
            {blocked && (
              <div class="note" id="start-blocked" data-testid="start-blocked" aria-busy={pending} data-checking={pending ? "yes" : "no"}>
                <p>Start is off until:</p>
                <ul>
                  {reasons.map((text) => (
                    <li key={text}>{text}</li>
                  ))}
                </ul>
              </div>
            )}
            <div class="row">
              <button type="button" disabled={busy || blocked} onClick={() => create(true)} aria-describedby={blocked ? "start-blocked" : undefined} data-testid="start">
                {busy ? "Starting…" : chosen ? `Start on ${chosen}` : "Pick a rig to start"}
              </button>
              <button type="button" class="secondary" disabled={busy || blocked} onClick={() => create(false)} aria-describedby={blocked ? "start-blocked" : undefined} data-testid="prepare">
                Prepare without starting
              </button>
            </div>
          </>
        )}
      </div>
    </main>
  );
}
