// A session's live parameter changes: what each changed, and the bands (radii) in force
// over the session as steps. Pure functions (no Preact), unit-tested in changes.test.ts.
import type { Schemas } from "./api";

export type ParamChange = Schemas["ParamChangeOut"];
export type Radii = { a_h: number; a_i: number; a_r: number; a_t: number };
/** The radii (m) in force from ``from`` (s from the session's first sample) on; ``null`` where
 * the page cannot tell them. */
export type BandStep = { from: number; radii: Radii | null };

export const before = (c: ParamChange) => (c.params.before ?? {}) as Record<string, unknown>;
export const after = (c: ParamChange) => (c.params.after ?? {}) as Record<string, unknown>;

/** Parameters the radii depend on (controller/law/constants.py ``derive``). */
const RADII_INPUTS = ["a_h", "a", "p", "h_t", "a_r_reading"];

/** The bands over the session as steps, from the radii at its end (``end``, m) and its live
 * ``changes`` (rig time, s; ``t0`` the first sample's), each undone newest first. Each change
 * carries the radii before and after it (the server's, from the full parameters); for one
 * that does not, a change of a_h alone keeps ``a_i² − a_h²``, ``a_r² − a_h²`` (ln 3 / a,
 * ln(1/p) / a) and ``a_t − a_r`` (h_t), and before a change of a, p or h_t the radii are
 * unknown here (``null``). */
export function bandSteps(changes: ParamChange[], end: Radii, t0: number): BandStep[] {
  const steps: BandStep[] = [];
  let cur: Radii | null = end;
  for (const c of [...changes].reverse()) {
    steps.unshift({ from: Math.max(0, c.t - t0), radii: (c.radii_after as Radii | null | undefined) ?? cur });
    if (c.radii_before) {
      cur = c.radii_before as Radii;
      continue;
    }
    const moved = Object.keys(after(c)).filter((k) => RADII_INPUTS.includes(k));
    if (!cur || !moved.length) continue;
    const b = before(c).a_h;
    if (moved.some((k) => k !== "a_h") || typeof b !== "number") {
      cur = null;
      continue;
    }
    const r: Radii = cur;
    const shift = (x: number) => Math.sqrt(Math.max(0, x * x - r.a_h * r.a_h + b * b));
    cur = { a_h: b, a_i: shift(r.a_i), a_r: shift(r.a_r), a_t: shift(r.a_r) + (r.a_t - r.a_r) };
  }
  steps.unshift({ from: 0, radii: cur });
  return steps;
}

