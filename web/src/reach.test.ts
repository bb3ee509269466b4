import { describe, expect, it } from "vitest";
import { ApiError } from "./api";
import { problemWords, refusalWords } from "./exercise";
import { farthestOutside, gantryParts, keepWords, outsideBy, reachOf, reachWords, type Geometry } from "./reach";

/** The example xy gantry (controller/hardware/examples/xy-gantry.toml) as GET /api/rigs says it. */
const gantry: Geometry = {
  kinematics: "xy",
  l1_m: null,
  l2_m: null,
  reach_min_m: null,
  reach_max_m: null,
  base_m: [0, 0],
  workspace_m: { x_lo_m: -0.25, x_hi_m: 0.25, y_lo_m: 0.25, y_hi_m: 0.65 },
  margin_m: 0.02,
  source: "rig",
};
const arm: Geometry = { kinematics: "two-link", l1_m: 0.4, l2_m: 0.4, reach_min_m: 0, reach_max_m: 0.8, base_m: [0, 0], workspace_m: null, margin_m: 0.02, source: "rig" };

describe("the reach of a rig", () => {
  it("is an xy gantry's rectangle less the margin (a_t does not widen travel limits)", () => {
    const r = reachOf(gantry, 0.04);
    expect(r.kind).toBe("box");
    if (r.kind !== "box") return;
    expect(r.box).toEqual({ x: [-0.25, 0.25], y: [0.25, 0.65] });
    expect(r.usable.x[0]).toBeCloseTo(-0.23, 12);
    expect(r.usable.x[1]).toBeCloseTo(0.23, 12);
    expect(r.usable.y[0]).toBeCloseTo(0.27, 12);
    expect(r.usable.y[1]).toBeCloseTo(0.63, 12);
    expect(reachOf(gantry, 0.09)).toEqual(r);
    expect(reachWords(r)).toBe("the green rectangle (x −23 to 23 cm, y 27 to 63 cm)");
  });
  it("is a two-link arm's ring, unchanged, and the nominal arm without a rig", () => {
    const r = reachOf(arm, 0.06);
    expect(r).toMatchObject({ kind: "ring", base: [0, 0], inner: 0, outer: 0.8 });
    if (r.kind !== "ring") return;
    expect(r.lo).toBeCloseTo(0.08, 12);
    expect(r.hi).toBeCloseTo(0.72, 12);
    expect(reachOf(undefined, 0)).toMatchObject({ kind: "ring", outer: 0.8, lo: 0.02, hi: 0.78 });
  });
  it("is unknown for a gantry that does not report its rectangle: nothing is outside", () => {
    const r = reachOf({ ...gantry, workspace_m: null, source: "nominal" }, 0.04);
    expect(r).toEqual({ kind: "unreported" });
    expect(farthestOutside(r, [[5, 5]])).toBe(-Infinity);
  });
  it("measures how far a point is outside the rectangle, by its worst side", () => {
    const r = reachOf(gantry, 0);
    expect(outsideBy(r, [0, 0.45])).toBeCloseTo(-0.18, 12); // the nearest sides, y = 0.27 and 0.63 m, 18 cm away
    expect(outsideBy(r, [0.3, 0.45])).toBeCloseTo(0.07, 12);
    expect(outsideBy(r, [0.0, 0.2])).toBeCloseTo(0.07, 12);
    // a corner: the ring's distance would be 0.71 m from the base, well inside the arm's reach
    expect(outsideBy(r, [0.25, 0.65])).toBeCloseTo(0.02, 12);
  });
});

describe("a path on an xy gantry", () => {
  it("is said against the green rectangle, from the rig's check (its code and numbers)", () => {
    const r = reachOf(gantry, 0.04);
    // 10 cm circle around x = 15 cm: its right edge at 25 cm, 2 cm past 23 cm
    const far = { code: "path-outside-reach", values: { x_m: 0.25, y_m: 0.45, outside_m: 0.02, shape: "rectangle" } };
    expect(problemWords(far, r, 8)).toBe(
      "Part of the path is 2.0 cm outside the green rectangle (x −23 to 23 cm, y 27 to 63 cm): move the centre or make the path smaller.",
    );
  });
  it("says the server's refusal in cm, with the rectangle to keep in", () => {
    const r = reachOf(gantry, 0.04);
    const values = { x_m: 0.25, y_m: 0.45, outside_m: 0.02, shape: "rectangle" };
    const refused = new ApiError("exercise: … 0.0200 m outside the gantry's reach …", 409, {}, { type: "urn:rehab:problem:path-outside-reach", code: "path-outside-reach", values });
    expect(refusalWords(refused, r, 8, "rig-3")).toBe(
      "rig-3 refused the exercise: the path leaves what the gantry can reach: the point (25.0 cm, 45.0 cm) is 2.0 cm outside the green rectangle. Keep the whole path in the green rectangle, x −23 to 23 cm, y 27 to 63 cm.",
    );
    expect(keepWords(reachOf(arm, 0.06))).toBe("Keep the whole path in the green ring, 8 to 72 cm from the base.");
  });
});

describe("the gantry drawn", () => {
  it("has two rails along x beside the rectangle and the beam across them at the carriage", () => {
    const { rails, beam, carriage } = gantryParts({ x: [-0.25, 0.25], y: [0.25, 0.65] }, [0.1, 0.45]);
    expect(rails).toHaveLength(2);
    for (const [x, , w] of rails) {
      expect(x).toBeCloseTo(-0.29, 12);
      expect(x + w).toBeCloseTo(0.29, 12);
    }
    expect(rails[0][1] + rails[0][3] / 2).toBeCloseTo(0.21, 12); // below y_lo
    expect(rails[1][1] + rails[1][3] / 2).toBeCloseTo(0.69, 12); // above y_hi
    expect(beam[0] + beam[2] / 2).toBeCloseTo(0.1, 12); // at the carriage's x
    expect(beam[1]).toBeCloseTo(0.21, 12);
    expect(beam[1] + beam[3]).toBeCloseTo(0.69, 12); // rail to rail
    expect(carriage[0] + carriage[2] / 2).toBeCloseTo(0.1, 12);
    expect(carriage[1] + carriage[3] / 2).toBeCloseTo(0.45, 12);
  });
});
