import { describe, expect, it } from "vitest";
import { Ring, type LivePayload } from "./live";

function batch(seq: number[], region: number[]): LivePayload {
  return {
    rig: "rig-1", session: "s", state: "running", seq, t: seq.map((s) => s / 50),
    x: seq.map(() => [0.03, 0.45]), x_des: seq.map(() => [0, 0.45]), region, sector: seq.map(() => 0),
    f_h: seq.map(() => [3, 4]), f_allowed: seq.map(() => null), k_p: seq.map(() => 0),
  };
}

describe("Ring", () => {
  it("keeps the newest samples oldest first, in cm and N, within its capacity", () => {
    const ring = new Ring(3);
    ring.push(batch([1, 2, 3, 4, 5], [0, 0, 1, 1, 2]));
    expect([ring.size, ring.total, ring.lastRegion]).toEqual([3, 5, 2]);
    const out = new Float64Array(3);
    expect(Array.from(ring.ordered(ring.t, out))).toEqual([0.06, 0.08, 0.1]);
    expect(ring.lastErr).toBeCloseTo(3, 12); // 3 cm from the desired point
    expect(ring.lastFh).toBe(5);
    expect(Number.isNaN(ring.fa[0])).toBe(true); // no allowed force sent
  });
  it("counts regions from the stored counts on, never a stored sample twice", () => {
    const ring = new Ring(10);
    ring.push({ ...batch([9, 10, 11], [1, 1, 3]), so_far: { counts: [5, 2, 0, 0], through_seq: 10 } });
    expect(ring.counts).toEqual([5, 2, 0, 1]);
  });
});
