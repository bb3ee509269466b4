import { describe, expect, it } from "vitest";
import { bandSteps, type ParamChange, type Radii } from "./changes";

const end: Radii = { a_h: 0.03, a_i: 0.04, a_r: 0.05, a_t: 0.06 };
function change(t: number, before: Record<string, unknown>, after: Record<string, unknown>, radii?: { before: Radii; after: Radii }): ParamChange {
  return { a_h: null, at: "2026-12-22T10:00:00Z", params: { before, after }, seq: 0, t, radii_before: radii?.before ?? null, radii_after: radii?.after ?? null } as unknown as ParamChange;
}

describe("bandSteps", () => {
  it("is one step of the end's radii without a change", () => {
    expect(bandSteps([], end, 100)).toEqual([{ from: 0, radii: end }]);
  });
  it("takes the radii the server computed on each side of a change", () => {
    const before: Radii = { a_h: 0.02, a_i: 0.035, a_r: 0.045, a_t: 0.055 };
    const steps = bandSteps([change(112, { a_h: 0.02 }, { a_h: 0.03 }, { before, after: end })], end, 100);
    expect(steps).toEqual([
      { from: 0, radii: before },
      { from: 12, radii: end },
    ]);
  });
  it("undoes an a_h-only change without radii by keeping a_i² − a_h², a_r² − a_h² and a_t − a_r", () => {
    const [first] = bandSteps([change(105, { a_h: 0.02 }, { a_h: 0.03 })], end, 100);
    const shift = (x: number) => Math.sqrt(x * x - 0.03 * 0.03 + 0.02 * 0.02);
    expect(first.from).toBe(0);
    expect(first.radii?.a_h).toBe(0.02);
    expect(first.radii?.a_i).toBeCloseTo(shift(0.04), 15);
    expect(first.radii?.a_r).toBeCloseTo(shift(0.05), 15);
    expect(first.radii?.a_t).toBeCloseTo(shift(0.05) + 0.01, 15);
  });
  it("cannot tell the bands before a change of a, p or h_t without radii", () => {
    const steps = bandSteps([change(105, { a: 1000 }, { a: 2000 })], end, 100);
    expect(steps[0]).toEqual({ from: 0, radii: null });
    expect(steps[1]).toEqual({ from: 5, radii: end });
  });
});
