// Start a session: pick an online rig (busy rigs show the session that holds them), set the
// exercise (drawn to scale in the workspace), start; a created session can be cancelled.
import { useState } from "preact/hooks";
import { api, data, type Session } from "../api";
import { useRigs } from "../rigs";
import { navigate } from "../router";
import { ErrorBox, Loading, busyWords, inView, useLoad } from "../ui";
import { Workspace, pathPoints, type ExerciseForm } from "../workspace";
import { cm } from "../regions";
import { EXERCISE_LIMITS } from "../api/constants";

// The limits the server and the rig apply (controller/protocol/messages.py, Exercise and
// exercise_problem, generated into api/constants.ts; the rig checks the path against its
// arm with the patient's a_t).
const PERIOD_S = EXERCISE_LIMITS.period_s;
const REPETITIONS = EXERCISE_LIMITS.repetitions;
const DURATION_S = EXERCISE_LIMITS.duration_s;
const LONGEST_S = EXERCISE_LIMITS.longest_session_s;
const MAX_SPEED_CM_S = Math.round(EXERCISE_LIMITS.max_path_speed_m_s * 100);
const SIZE_MAX_CM = Math.round(EXERCISE_LIMITS.max_coordinate_m * 100);

/** The exercise fields as typed (cm, °, s, min): checked before anything is sent. */
type Fields = { size0: string; size1: string; cx: string; cy: string; angle: string; period: string; repetitions: string; minutes: string };
type Limit = "open" | "repetitions" | "duration";
type Problem = { field: keyof Fields | "path"; text: string };

/** `text` as a number, or null (empty, letters); a decimal comma is accepted. */
function numberOf(text: string): number | null {
  const t = text.trim().replace(",", ".");
  return t !== "" && Number.isFinite(Number(t)) ? Number(t) : null;
}

/** The hand's peak speed on the path (cm/s): ω · max‖p'(φ)‖, as the rig computes it. */
export function peakSpeedCmS(ex: ExerciseForm): number {
  const [a, b] = ex.size;
  let most = 0;
  for (let i = 0; i < 720; i++) {
    const phi = (2 * Math.PI * i) / 720;
    const [dx, dy] =
      ex.kind === "circle" ? [a, 0] : ex.kind === "ellipse" ? [a * Math.sin(phi), b * Math.cos(phi)] : ex.kind === "line" ? [a * Math.sin(phi), 0] : [(a / 2) * Math.cos(phi), b * Math.cos(2 * phi)];
    most = Math.max(most, Math.hypot(dx, dy));
  }
  return ((2 * Math.PI) / ex.period) * most * 100;
}

/** The farthest any point of the path lies outside the ring [lo, hi] m around `base` (m; ≤ 0 inside). */
function outsideRing(ex: ExerciseForm, base: [number, number], lo: number, hi: number): number {
  let worst = -Infinity;
  for (const [x, y] of pathPoints(ex, 720)) {
    const r = Math.hypot(x - base[0], y - base[1]);
    worst = Math.max(worst, r - hi, lo - r);
  }
  return worst;
}

const within = (v: number | null, [lo, hi]: readonly [number, number]) => v !== null && v >= lo && v <= hi;

/** The exercise the fields describe (m, rad, s) and what is wrong with them, in the page's units. */
export function checkExercise(kind: ExerciseForm["kind"], f: Fields, limit: Limit, ring: { base: [number, number]; lo: number; hi: number }): { exercise: ExerciseForm | null; problems: Problem[] } {
  const problems: Problem[] = [];
  const sizeName = kind === "circle" ? "Radius" : kind === "line" ? "Half-length" : kind === "ellipse" ? "Semi-axis x" : "Width";
  const twoSizes = kind === "ellipse" || kind === "figure8";
  const size = (field: "size0" | "size1", name: string) => {
    const v = numberOf(f[field]);
    if (v === null || v <= 0) problems.push({ field, text: `${name} must be a number of centimetres above 0.` });
    else if (v > SIZE_MAX_CM) problems.push({ field, text: `${name} must be at most ${SIZE_MAX_CM} cm.` });
    return v ?? 0;
  };
  const s0 = size("size0", sizeName);
  const s1 = twoSizes ? size("size1", kind === "ellipse" ? "Semi-axis y" : "Height") : s0;
  const cx = numberOf(f.cx);
  const cy = numberOf(f.cy);
  if (cx === null || Math.abs(cx) > SIZE_MAX_CM) problems.push({ field: "cx", text: `Centre x must be a number of centimetres from −${SIZE_MAX_CM} to ${SIZE_MAX_CM}.` });
  if (cy === null || Math.abs(cy) > SIZE_MAX_CM) problems.push({ field: "cy", text: `Centre y must be a number of centimetres from −${SIZE_MAX_CM} to ${SIZE_MAX_CM}.` });
  const angle = kind === "ellipse" || kind === "line" ? numberOf(f.angle) : 0;
  if (!within(angle, [-180, 180])) problems.push({ field: "angle", text: "Angle must be from −180° to 180°." });
  const period = numberOf(f.period);
  if (!within(period, PERIOD_S)) problems.push({ field: "period", text: `Seconds per repetition must be from ${PERIOD_S[0]} to ${PERIOD_S[1]}.` });
  const reps = numberOf(f.repetitions);
  const minutes = numberOf(f.minutes);
  if (limit === "repetitions") {
    if (reps === null || !Number.isInteger(reps) || !within(reps, REPETITIONS)) problems.push({ field: "repetitions", text: `Repetitions must be a whole number from ${REPETITIONS[0]} to ${REPETITIONS[1]}.` });
    else if (period !== null && within(period, PERIOD_S) && reps * period > LONGEST_S)
      problems.push({ field: "repetitions", text: `${reps} repetitions of ${period} s last ${Math.round((reps * period) / 60)} min: a session lasts at most ${LONGEST_S / 60} min.` });
  }
  if (limit === "duration" && (minutes === null || !within(minutes * 60, DURATION_S)))
    problems.push({ field: "minutes", text: `Duration must be from ${DURATION_S[0]} s (${(DURATION_S[0] / 60).toFixed(2)} min) to ${DURATION_S[1] / 60} min.` });
  if (problems.some((p) => p.field !== "repetitions" && p.field !== "minutes")) return { exercise: null, problems };
  const exercise: ExerciseForm = {
    kind,
    center: [cx! / 100, cy! / 100],
    size: [s0 / 100, s1 / 100],
    angle: ((angle ?? 0) * Math.PI) / 180,
    period: period!,
    repetitions: limit === "repetitions" ? reps : null,
    duration: limit === "duration" && minutes !== null ? minutes * 60 : null,
  };
  const out = outsideRing(exercise, ring.base, ring.lo, ring.hi);
  if (out > 0)
    problems.push({ field: "path", text: `Part of the path is ${(out * 100).toFixed(1)} cm outside the green ring (${(ring.lo * 100).toFixed(0)} to ${(ring.hi * 100).toFixed(0)} cm from the base): move the centre or make the path smaller.` });
  const speed = peakSpeedCmS(exercise);
  if (speed > MAX_SPEED_CM_S)
    problems.push({ field: "path", text: `Too fast: the hand would move at up to ${speed.toFixed(0)} cm/s; the rig allows ${MAX_SPEED_CM_S} cm/s. Make the path smaller or the seconds per repetition at least ${Math.ceil((exercise.period * speed) / MAX_SPEED_CM_S * 10) / 10}.` });
  return { exercise, problems };
}

const cmOf = (m: string) => `${(Number(m) * 100).toFixed(1)} cm`;

/** A refusal from the server or the rig in the page's words: cm, cm/s, the green ring. */
export function inPageWords(message: string, ring: { lo: number; hi: number }): string {
  const green = `Keep the whole path in the green ring, ${(ring.lo * 100).toFixed(0)} to ${(ring.hi * 100).toFixed(0)} cm from the base.`;
  const rig = message.match(/^rig (\S+) refused the configuration: (.*)$/s);
  const who = rig ? `${rig[1]} refused the exercise: ` : "";
  let m = (rig ? rig[2] : message).replace(/^exercise: /, "").replace(/Value error, /g, "");
  const out = m.match(/leaves the workspace .*?point \((-?[\d.]+), (-?[\d.]+)\) m is ([\d.]+) m from the base/);
  const near = m.match(/comes within ([\d.]+) m of the (outer|inner|base)/);
  const fast = m.match(/peak speed ([\d.e+-]+) m\/s exceeds ([\d.e+-]+) m\/s/);
  if (out) m = `the path leaves what the arm can reach: the point (${cmOf(out[1])}, ${cmOf(out[2])}) is ${cmOf(out[3])} from the base. ${green}`;
  else if (near) m = `the path comes within ${cmOf(near[1])} of where the arm is ${near[2] === "outer" ? "fully stretched" : "folded"}. ${green}`;
  else if (fast) m = `too fast: the hand would move at up to ${(Number(fast[1]) * 100).toFixed(0)} cm/s; the rig allows ${(Number(fast[2]) * 100).toFixed(0)} cm/s. Make the path smaller or the seconds per repetition longer.`;
  else if (/^period = /.test(m)) m = `seconds per repetition must be from ${PERIOD_S[0]} to ${PERIOD_S[1]}.`;
  else if (/size must be positive/.test(m)) m = "the size of the path must be above 0 cm.";
  else m = m.replace(/(-?\d+\.\d+) m\b/g, (_, v: string) => cmOf(v));
  return who ? who + m : m.charAt(0).toUpperCase() + m.slice(1);
}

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
  // The chosen rig's arm from /api/rigs (the nominal arm when the rig does not report its own).
  const geometry = online.find((r) => r.id === chosen)?.geometry ?? rigs[0]?.geometry;
  const p = patient.value;
  const reach = geometry?.reach_max_m ?? 0.8;
  const inner = geometry?.reach_min_m ?? 0;
  const base = (geometry?.base_m as [number, number] | undefined) ?? [0, 0];
  const clearance = (geometry?.margin_m ?? 0.02) + (p?.effective.radii.a_t ?? 0);
  // The ring a path must stay in: the rig's margin from both edges plus the patient's a_t.
  const ring = { base, lo: inner + clearance, hi: reach - clearance };
  const { exercise: ex, problems } = checkExercise(kind, fields, limit, ring);
  const problem = (field: keyof Fields) => problems.find((q) => q.field === field)?.text;

  const create = async (start: boolean) => {
    if (!ex || problems.length) return;
    setBusy(true);
    setError(null);
    try {
      const exercise = { ...ex, size: kind === "circle" ? ([ex.size[0], ex.size[0]] as [number, number]) : ex.size };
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
  const refusal = error ? (error instanceof Error ? inPageWords(error.message, ring) : String(error)) : "";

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
              reach={reach}
              inner={inner}
              base={base}
              clearance={clearance}
              testId="exercise-drawing"
            />
          ) : (
            <p class="muted" data-testid="no-drawing">
              Nothing is drawn until the size, centre, angle and speed are valid (see the fields in red).
            </p>
          )}
          <p class="muted" data-testid="workspace-legend">
            Grey: what the arm reaches{geometry ? ` (links ${cm(geometry.l1_m, 0)} + ${cm(geometry.l2_m, 0)})` : ""}, up to {cm(reach, 0)} from the base. Green: where
            the path must stay for this patient ({cm(inner + clearance, 0)} to {cm(reach - clearance, 0)}: {cm(geometry?.margin_m ?? 0.02, 0)} from the edges plus the
            safety band a_t {cm(p.effective.radii.a_t)}). Grid lines every 10 cm.
            {(!geometry || geometry.source === "nominal") && " The rig does not report its arm yet: this is the product's nominal arm."}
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
              <button onClick={startCreated}>Start it now</button>
              <button class="secondary" onClick={cancel} data-testid="cancel-session">
                Cancel the session
              </button>
            </div>
          </div>
        ) : (
          <>
            {blocked && (
              <div class="note" id="start-blocked" data-testid="start-blocked">
                <p>Start is off until:</p>
                <ul>
                  {reasons.map((text) => (
                    <li key={text}>{text}</li>
                  ))}
                </ul>
              </div>
            )}
            <div class="row">
              <button disabled={busy || blocked} onClick={() => create(true)} aria-describedby={blocked ? "start-blocked" : undefined} data-testid="start">
                {busy ? "Starting…" : chosen ? `Start on ${chosen}` : "Pick a rig to start"}
              </button>
              <button class="secondary" disabled={busy || blocked} onClick={() => create(false)} aria-describedby={blocked ? "start-blocked" : undefined} data-testid="prepare">
                Prepare without starting
              </button>
            </div>
          </>
        )}
      </div>
    </main>
  );
}
