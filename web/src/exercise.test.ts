import { describe, expect, it } from "vitest";
import { checkExercise, inPageWords, pathPoints, peakSpeedCmS, type ExerciseForm, type Fields } from "./exercise";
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
    const { exercise, problems } = checkExercise("circle", fields, "repetitions", ring);
    expect(problems).toEqual([]);
    expect(exercise).toEqual({ ...circle, repetitions: 10 });
  });
  it("says each wrong field by its name, in the page's units", () => {
    const { exercise, problems } = checkExercise("circle", { ...fields, size0: "0", period: "0.5" }, "open", ring);
    expect(exercise).toBeNull();
    expect(problems).toEqual([
      { field: "size0", text: "Radius must be a number of centimetres above 0." },
      { field: "period", text: "Seconds per repetition must be from 1 to 120." },
    ]);
  });
  it("refuses a session longer than two hours", () => {
    const { problems } = checkExercise("circle", { ...fields, repetitions: "1000", period: "8" }, "repetitions", ring);
    expect(problems).toEqual([{ field: "repetitions", text: "1000 repetitions of 8 s last 133 min: a session lasts at most 120 min." }]);
  });
  it("measures how far a path leaves the reachable ring, and a path too fast", () => {
    const far = checkExercise("circle", { ...fields, cy: "75" }, "open", ring);
    expect(far.problems.map((p) => p.text)).toEqual([
      "Part of the path is 7.0 cm outside the green ring (8 to 78 cm from the base): move the centre or make the path smaller.",
    ]);
    const fast = checkExercise("circle", { ...fields, size0: "20", period: "1" }, "open", ring);
    expect(fast.problems.map((p) => p.field)).toEqual(["path"]);
    expect(fast.problems[0].text).toMatch(/^Too fast: the hand would move at up to 126 cm\/s; the rig allows 100 cm\/s\. .* at least 1\.3\.$/);
  });
});

describe("inPageWords", () => {
  it("says a rig's refusal in cm/s and names the rig", () => {
    expect(inPageWords("rig rig-1 refused the configuration: exercise: peak speed 1.2 m/s exceeds 1 m/s", ring)).toBe(
      "rig-1 refused the exercise: too fast: the hand would move at up to 120 cm/s; the rig allows 100 cm/s. Make the path smaller or the seconds per repetition longer.",
    );
  });
});
