import { describe, expect, it } from "vitest";
import { ApiError } from "./api";
import { checkExercise, pathPoints, peakSpeedCmS, problemWords, refusalWords, type ExerciseForm, type Fields } from "./exercise";
import type { Reach } from "./reach";

const circle: ExerciseForm = { kind: "circle", center: [0, 0.45], size: [0.1, 0.1], angle: 0, period: 8, repetitions: null, duration: null };
const fields: Fields = { size0: "10", size1: "10", cx: "0", cy: "45", angle: "0", period: "8", repetitions: "10", minutes: "5" };
/** The product's rig: two 0.40 m links, reachable from 0.08 to 0.78 m (what the page draws). */
const ring: Reach = { kind: "ring", base: [0, 0], inner: 0, outer: 0.8, lo: 0.08, hi: 0.78 };

describe("the path", () => {
  it("closes a circle of the given radius around its centre", () => {
    const pts = pathPoints(circle, 4);
    expect(pts).toHaveLength(5);
    expect(pts[0][0]).toBeCloseTo(0.1, 12);
    expect(pts[1][1]).toBeCloseTo(0.55, 12);
    expect(pts[4][0]).toBeCloseTo(pts[0][0], 12);
  });
  it("peaks at ω·r on a circle: 2π/8 s · 10 cm = 7.85 cm/s", () => {
    expect(peakSpeedCmS(circle)).toBeCloseTo((2 * Math.PI * 10) / 8, 9);
  });
  it("peaks at ω·a on a line of half-length a", () => {
    expect(peakSpeedCmS({ ...circle, kind: "line", size: [0.2, 0] })).toBeCloseTo((2 * Math.PI * 20) / 8, 3);
  });
});

describe("checkExercise", () => {
  it("turns valid fields into the exercise in SI units", () => {
    const { exercise, problems } = checkExercise("circle", fields, "repetitions");
    expect(problems).toEqual([]);
    expect(exercise).toEqual({ ...circle, repetitions: 10 });
  });
  it("says each wrong field by its name, in the page's units", () => {
    const { exercise, problems } = checkExercise("circle", { ...fields, size0: "0", period: "0.5" }, "open");
    expect(exercise).toBeNull();
    expect(problems).toEqual([
      { field: "size0", text: "Radius must be a number of centimetres above 0." },
      { field: "period", text: "Seconds per repetition must be from 1 to 120." },
    ]);
  });
  it("refuses a session longer than two hours", () => {
    const { problems } = checkExercise("circle", { ...fields, repetitions: "1000", period: "8" }, "repetitions");
    expect(problems).toEqual([{ field: "repetitions", text: "1000 repetitions of 8 s last 133 min: a session lasts at most 120 min." }]);
  });
});

describe("an exercise's problem, by its code", () => {
  it("says how far a path leaves the reachable ring, and a path too fast", () => {
    const far = { code: "path-outside-reach", values: { x_m: 0, y_m: 0.85, outside_m: 0.07, from_base_m: 0.85, shape: "annulus" } };
    expect(problemWords(far, ring, 8)).toBe("Part of the path is 7.0 cm beyond what the arm can reach. Keep the whole path in the green ring, 8 to 78 cm from the base. Move the centre or make the path smaller.");
    const fast = { code: "path-too-fast", values: { speed_m_s: 1.2566, max_m_s: 1 } };
    expect(problemWords(fast, ring, 1)).toBe("Too fast: the hand would move at up to 126 cm/s; the rig allows 100 cm/s. Make the path smaller or the seconds per repetition at least 1.3.");
  });
  it("reads a code it has no words of its own for as its title, and a detail without a code as is", () => {
    expect(problemWords({ code: "session-too-long", values: {} }, ring, 8)).toBe("The repetitions take longer than the longest session.");
    expect(refusalWords(new ApiError("rig rig-1 is busy", 409), ring, 8, "rig-1")).toBe("rig rig-1 is busy");
  });
});

describe("refusalWords", () => {
  it("says a rig's refusal in cm/s and names the rig, from the problem's code and numbers", () => {
    const cause = { type: "urn:rehab:problem:path-too-fast", code: "path-too-fast", values: { speed_m_s: 1.2, max_m_s: 1 } };
    const error = new ApiError("rig rig-1 refused the configuration: the path's peak speed 1.2 m/s exceeds 1 m/s", 409, {}, cause);
    expect(refusalWords(error, ring, null, "rig-1")).toBe(
      "rig-1 refused the exercise: too fast: the hand would move at up to 120 cm/s; the rig allows 100 cm/s. Make the path smaller or the seconds per repetition longer.",
    );
  });
});
