// Where a rig's hand reaches and where a path must stay, from the rig's geometry (GET
// /api/rigs), as the rig checks it: a two-link arm's ring around its base less the rig's
// margin and the patient's a_t (its edges are singularities), or an xy gantry's rectangle
// less the margin (its edges are travel limits). Pure functions (no Preact), unit-tested in
// reach.test.ts; the page and the drawing (workspace.tsx) share them.
import type { Schemas } from "./api";

export type Geometry = Schemas["RigGeometry"];
/** x and y ranges (m, base frame). */
export type Box = { x: [number, number]; y: [number, number] };
/** What a path must stay in (m): `lo`/`hi` and `usable` already less the clearance. */
export type Reach =
  /** A two-link arm: the annulus inner…outer around base; a path stays lo…hi from it. */
  | { kind: "ring"; base: [number, number]; inner: number; outer: number; lo: number; hi: number }
  /** An xy gantry: its rectangle; a path stays in `usable` (the rig's margin inside). */
  | { kind: "box"; box: Box; usable: Box }
  /** An xy gantry that does not report its rectangle: the rig alone checks a path. */
  | { kind: "unreported" };

/** The product's nominal arm while no rig's geometry is known (two 0.40 m links). */
const NOMINAL_REACH = 0.8;
const DEFAULT_MARGIN = 0.02;

/** The reach of `g` for a patient whose TS-SR radius is `a_t` (m; for an arm only). */
export function reachOf(g: Geometry | undefined, a_t: number): Reach {
  const margin = g?.margin_m ?? DEFAULT_MARGIN;
  if (g?.kinematics === "xy") {
    const w = g.workspace_m;
    if (!w) return { kind: "unreported" };
    return {
      kind: "box",
      box: { x: [w.x_lo_m, w.x_hi_m], y: [w.y_lo_m, w.y_hi_m] },
      usable: { x: [w.x_lo_m + margin, w.x_hi_m - margin], y: [w.y_lo_m + margin, w.y_hi_m - margin] },
    };
  }
  const clearance = margin + a_t;
  const outer = g?.reach_max_m ?? NOMINAL_REACH;
  const inner = g?.reach_min_m ?? 0;
  const base = (g?.base_m as [number, number] | undefined) ?? [0, 0];
  return { kind: "ring", base, inner, outer, lo: inner + clearance, hi: outer - clearance };
}

/** How far the point (m) lies outside where a path must stay (m; ≤ 0 inside; −∞ when unknown). */
export function outsideBy(reach: Reach, [x, y]: [number, number]): number {
  if (reach.kind === "ring") {
    const r = Math.hypot(x - reach.base[0], y - reach.base[1]);
    return Math.max(r - reach.hi, reach.lo - r);
  }
  if (reach.kind === "box") {
    const { x: [x0, x1], y: [y0, y1] } = reach.usable;
    return Math.max(x0 - x, x - x1, y0 - y, y - y1);
  }
  return -Infinity;
}

/** The farthest any of `points` (m) lies outside where a path must stay (m; ≤ 0 inside). */
export function farthestOutside(reach: Reach, points: [number, number][]): number {
  let worst = -Infinity;
  for (const p of points) worst = Math.max(worst, outsideBy(reach, p));
  return worst;
}

const cm = (m: number) => (m * 100).toFixed(0).replace("-", "−");

/** Where the path must stay, as the drawing shows it: "the green ring (8 to 78 cm from the
 * base)", "the green rectangle (x −21 to 21 cm, y 29 to 61 cm)". */
export function reachWords(reach: Reach): string {
  if (reach.kind === "ring") return `the green ring (${cm(reach.lo)} to ${cm(reach.hi)} cm from the base)`;
  if (reach.kind === "box") {
    const { x, y } = reach.usable;
    return `the green rectangle (x ${cm(x[0])} to ${cm(x[1])} cm, y ${cm(y[0])} to ${cm(y[1])} cm)`;
  }
  return "the rig's workspace (it does not report it: the rig checks the path)";
}

/** The sentence a refusal ends with: "Keep the whole path in the green ring, 8 to 78 cm
 * from the base." or "… in the green rectangle, x −21 to 21 cm, y 29 to 61 cm." */
export function keepWords(reach: Reach): string {
  if (reach.kind === "ring") return `Keep the whole path in the green ring, ${cm(reach.lo)} to ${cm(reach.hi)} cm from the base.`;
  if (reach.kind === "box") {
    const { x, y } = reach.usable;
    return `Keep the whole path in the green rectangle, x ${cm(x[0])} to ${cm(x[1])} cm, y ${cm(y[0])} to ${cm(y[1])} cm.`;
  }
  return "Keep the whole path inside the rig's workspace.";
}

/** An xy gantry's parts as the drawing shows them (m): two rails along x beside the
 * rectangle, the beam across them at the carriage's x and the carriage at `at`. */
export function gantryParts(box: Box, at: [number, number]): { rails: [number, number, number, number][]; beam: [number, number, number, number]; carriage: [number, number, number, number] } {
  const gap = 0.04; // m from an edge to a rail's axis (as the 3D view, server/viewer/scene.py)
  const w = 0.02; // m, a rail's and the beam's width
  const [x0, x1] = box.x;
  const [y0, y1] = box.y;
  const rail = (y: number): [number, number, number, number] => [x0 - gap, y - w / 2, x1 - x0 + 2 * gap, w];
  return {
    rails: [rail(y0 - gap), rail(y1 + gap)],
    beam: [at[0] - w / 2, y0 - gap, w, y1 - y0 + 2 * gap],
    carriage: [at[0] - 0.03, at[1] - 0.025, 0.06, 0.05],
  };
}
