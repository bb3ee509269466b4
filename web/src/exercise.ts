// An exercise as the new-session form describes it: the path's points and peak speed (for
// the drawing), the fields' checks as typed (numbers, and the limits the wire schema states,
// from api/constants.ts), and an exercise's problem in the page's words by its code. Whether
// the path fits the rig and is slow enough is the rig's own check, asked of the server
// (POST /api/exercise-check), not worked out again here. Pure functions (no Preact),
// unit-tested in exercise.test.ts.
import { ApiError } from "./api";
import { EXERCISE_LIMITS, EXERCISE_PROBLEMS } from "./api/constants";
import { keepWords, reachWords, type Reach } from "./reach";

export type ExerciseForm = {
  kind: "circle" | "ellipse" | "line" | "figure8";
  center: [number, number];
  size: [number, number];
  angle: number;
  period: number;
  repetitions: number | null;
  duration: number | null;
};

/** Points (m) of one repetition of the exercise path. */
export function pathPoints(ex: ExerciseForm, n = 200): [number, number][] {
  const [cx, cy] = ex.center;
  const [a, b] = ex.size;
  const out: [number, number][] = [];
  const ca = Math.cos(ex.angle);
  const sa = Math.sin(ex.angle);
  for (let i = 0; i <= n; i++) {
    const phi = (2 * Math.PI * i) / n;
    let x: number;
    let y: number;
    if (ex.kind === "circle") [x, y] = [a * Math.cos(phi), a * Math.sin(phi)];
    else if (ex.kind === "ellipse") [x, y] = [a * Math.cos(phi), b * Math.sin(phi)];
    else if (ex.kind === "line") [x, y] = [a * Math.cos(phi), 0];
    else [x, y] = [(a / 2) * Math.sin(phi), (b / 2) * Math.sin(2 * phi)];
    if (ex.kind !== "circle" && ex.kind !== "figure8") [x, y] = [x * ca - y * sa, x * sa + y * ca];
    out.push([cx + x, cy + y]);
  }
  return out;
}

// The limits the server and the rig apply (controller/protocol/messages.py, Exercise and
// exercise_problem, generated into api/constants.ts; the rig checks the path against its
// arm with the patient's a_t).
export const PERIOD_S = EXERCISE_LIMITS.period_s;
export const REPETITIONS = EXERCISE_LIMITS.repetitions;
export const DURATION_S = EXERCISE_LIMITS.duration_s;
export const LONGEST_S = EXERCISE_LIMITS.longest_session_s;
export const MAX_SPEED_CM_S = Math.round(EXERCISE_LIMITS.max_path_speed_m_s * 100);
export const SIZE_MAX_CM = Math.round(EXERCISE_LIMITS.max_coordinate_m * 100);

/** The exercise fields as typed (cm, °, s, min): checked before anything is sent. */
export type Fields = { size0: string; size1: string; cx: string; cy: string; angle: string; period: string; repetitions: string; minutes: string };
export type Limit = "open" | "repetitions" | "duration";
export type Problem = { field: keyof Fields | "path"; text: string };

/** `text` as a number, or null (empty, letters); a decimal comma is accepted. */
export function numberOf(text: string): number | null {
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

const within = (v: number | null, [lo, hi]: readonly [number, number]) => v !== null && v >= lo && v <= hi;

/** The exercise the fields describe (m, rad, s) and what is wrong with them, in the page's units. */
export function checkExercise(kind: ExerciseForm["kind"], f: Fields, limit: Limit): { exercise: ExerciseForm | null; problems: Problem[] } {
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
  // (a missing centre or period is among the problems already: the checks only tell TypeScript)
  if (problems.some((p) => p.field !== "repetitions" && p.field !== "minutes") || cx === null || cy === null || period === null) return { exercise: null, problems };
  const exercise: ExerciseForm = {
    kind,
    center: [cx / 100, cy / 100],
    size: [s0 / 100, s1 / 100],
    angle: ((angle ?? 0) * Math.PI) / 180,
    period,
    repetitions: limit === "repetitions" ? reps : null,
    duration: limit === "duration" && minutes !== null ? minutes * 60 : null,
  };
  return { exercise, problems };
}

const cmOf = (m: number | string | undefined) => `${(Number(m) * 100).toFixed(1)} cm`;
const num = (v: number | string | undefined) => (typeof v === "number" ? v : Number(v));

/** An exercise's problem (its `code` and `values`, SI: the server's check or the rig's
 * refusal, controller/protocol/messages.py) in the page's words — cm, cm/s, the green ring
 * or rectangle — by its code, never by reading the English of its `detail`; a code the page
 * does not know reads as its title (EXERCISE_PROBLEMS) or, failing that, the detail.
 * `refused`: said as the rig's refusal of a configured exercise rather than the form's check. */
export function problemWords(problem: { code: string; values: Record<string, number | string>; detail?: string }, reach: Reach, period: number | null, refused = false): string {
  const v = problem.values;
  switch (problem.code) {
    case "path-outside-reach":
      if (refused) {
        const where = v.shape === "rectangle" ? `${cmOf(v.outside_m)} outside the green rectangle` : `${cmOf(v.from_base_m)} from the base`;
        return `the path leaves what the ${v.shape === "rectangle" ? "gantry" : "arm"} can reach: the point (${cmOf(v.x_m)}, ${cmOf(v.y_m)}) is ${where}. ${keepWords(reach)}`;
      }
      // A gantry's green rectangle is what the rig checks; an arm's green ring keeps a_t
      // more from its edges than the reach the rig measures the point against.
      if (v.shape === "rectangle") return `Part of the path is ${cmOf(v.outside_m)} outside ${reachWords(reach)}: move the centre or make the path smaller.`;
      return `Part of the path is ${cmOf(v.outside_m)} beyond what the arm can reach. ${keepWords(reach)} Move the centre or make the path smaller.`;
    case "path-near-singularity": {
      const how = v.edge === "outer" ? "fully stretched" : "folded";
      return `${refused ? "the path" : "The path"} comes within ${cmOf(v.distance_m)} of where the arm is ${how}. ${keepWords(reach)}`;
    }
    case "path-too-fast": {
      const speed = num(v.speed_m_s) * 100;
      const most = num(v.max_m_s) * 100;
      const slower = period !== null && most > 0 ? ` at least ${Math.ceil(((period * speed) / most) * 10) / 10}` : " longer";
      return `${refused ? "too fast" : "Too fast"}: the hand would move at up to ${speed.toFixed(0)} cm/s; the rig allows ${most.toFixed(0)} cm/s. Make the path smaller or the seconds per repetition${slower}.`;
    }
    case "period-out-of-range":
      return `${refused ? "seconds" : "Seconds"} per repetition must be from ${num(v.min_s)} to ${num(v.max_s)}.`;
    case "size-not-positive":
      return `${refused ? "the" : "The"} size of the path must be above 0 cm.`;
    default: {
      const title = (EXERCISE_PROBLEMS as Record<string, string>)[problem.code] ?? problem.detail ?? problem.code;
      return refused ? `${title}.` : `${title.charAt(0).toUpperCase()}${title.slice(1)}.`;
    }
  }
}

/** A refused request in the page's words: a refused exercise by its problem's code (the
 * rig's refusal, 409, names `rig`), anything else as the server said it. */
export function refusalWords(error: unknown, reach: Reach, period: number | null, rig: string): string {
  if (!(error instanceof Error)) return String(error);
  const problem = error instanceof ApiError ? error.problem : undefined;
  if (!problem?.code || !(problem.code in EXERCISE_PROBLEMS)) return error.message;
  const cause = { code: problem.code, values: problem.values ?? {}, detail: error.message };
  if (error instanceof ApiError && error.status === 409) return `${rig} refused the exercise: ${problemWords(cause, reach, period, true)}`;
  return problemWords(cause, reach, period);
}
