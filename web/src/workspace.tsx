// The exercise drawn to scale inside the rig's reachable workspace (SVG, metres → px).
import { pathPoints, type ExerciseForm } from "./exercise";

export type { ExerciseForm };

/** Runs of equal colour: [first index, end index (exclusive), colour]. */
function runs(colours: string[]): [number, number, string][] {
  const out: [number, number, string][] = [];
  let start = 0;
  for (let i = 1; i <= colours.length; i++) {
    if (i === colours.length || colours[i] !== colours[start]) {
      out.push([start, i, colours[start]]);
      start = i;
    }
  }
  return out;
}

/** One SVG path per colour (a few elements, not one per run: a long session's trace has
 * hundreds of runs). Each run starts at the previous run's last point, so the trace has no
 * gap where the band changes. */
function byColour(
  spans: [number, number, string][],
  points: [number, number][],
  tx: (x: number) => number,
  ty: (y: number) => number,
): [string, string][] {
  const parts = new Map<string, string[]>();
  for (const [from, to, colour] of spans) {
    const out = parts.get(colour) ?? [];
    for (let i = Math.max(0, from - 1); i < to; i++) {
      const p = points[i];
      out.push(`${i === Math.max(0, from - 1) ? "M" : "L"}${tx(p[0]).toFixed(4)},${ty(p[1]).toFixed(4)}`);
    }
    parts.set(colour, out);
  }
  return [...parts].map(([colour, d]) => [colour, d.join("")]);
}


export function Workspace({
  exercise,
  reach = 0.8,
  inner = 0,
  trace,
  regionRadii,
  testId,
  fit = false,
  desired,
  base = [0, 0],
  clearance = 0,
}: {
  exercise: ExerciseForm;
  /** Outer radius of the arm's reachable annulus, l1 + l2 (m). */
  reach?: number;
  /** Inner radius of the reachable annulus, |l1 − l2| (m). */
  inner?: number;
  /** The arm's shoulder joint in the base frame (m). */
  base?: [number, number];
  /** Distance a path keeps from both edges of the annulus (m): the rig's margin plus a_t. */
  clearance?: number;
  /** Coloured hand trace: points (m) and a colour per segment. */
  trace?: { points: [number, number][]; colours: string[] };
  /** Circles around a desired point: [x, y, radius, colour]. */
  regionRadii?: [number, number, number, string][];
  testId?: string;
  /** The desired path as recorded (m), drawn instead of the exercise's formula. */
  desired?: [number, number][];
  /** Zoom to the path, the trace and the circles instead of the whole reach. */
  fit?: boolean;
}) {
  const pts = desired && desired.length > 1 ? desired : pathPoints(exercise);
  const xs = pts.map((p) => p[0]);
  const sw = fit ? 0.5 : 1; // thinner strokes when zoomed in
  const ys = pts.map((p) => p[1]);
  const margin = fit ? 0.02 : 0.05;
  if (fit) {
    for (const p of trace?.points ?? []) {
      xs.push(p[0]);
      ys.push(p[1]);
    }
    for (const [x, y, r] of regionRadii ?? []) {
      xs.push(x - r, x + r);
      ys.push(y - r, y + r);
    }
  }
  const [bx, by] = base;
  let minX = Math.min(...(fit ? xs : [bx - reach, ...xs])) - margin;
  let maxX = Math.max(...(fit ? xs : [bx + reach, ...xs])) + margin;
  let minY = Math.min(...(fit ? ys : [by - 0.1, ...ys])) - margin;
  let maxY = Math.max(...(fit ? ys : [by + reach, ...ys])) + margin;
  if (fit && maxX - minX < 0.3) [minX, maxX] = [(minX + maxX) / 2 - 0.15, (minX + maxX) / 2 + 0.15];
  if (fit && maxY - minY < 0.3) [minY, maxY] = [(minY + maxY) / 2 - 0.15, (minY + maxY) / 2 + 0.15];
  const w = maxX - minX;
  const h = maxY - minY;
  const tx = (x: number) => x - minX;
  const ty = (y: number) => maxY - y;
  const d = pts.map((p, i) => `${i ? "L" : "M"}${tx(p[0]).toFixed(4)},${ty(p[1]).toFixed(4)}`).join("");
  const lo = inner + clearance;
  const hi = reach - clearance;
  const outOfReach = !fit && pts.some((p) => Math.hypot(p[0] - bx, p[1] - by) > hi || Math.hypot(p[0] - bx, p[1] - by) < lo);
  const grid: number[] = [];
  for (let v = Math.ceil(minX * 10) / 10; v <= maxX; v += 0.1) grid.push(v);
  const gridY: number[] = [];
  for (let v = Math.ceil(minY * 10) / 10; v <= maxY; v += 0.1) gridY.push(v);
  return (
    <figure class="workspace" data-testid={testId}>
      <svg viewBox={`0 0 ${w} ${h}`} role="img" aria-label={`the exercise path inside the rig's reach of ${(reach * 100).toFixed(0)} cm`} data-reach-cm={(reach * 100).toFixed(1)}>
        {(fit ? [] : grid).map((v) => (
          <line key={`x${v}`} x1={tx(v)} x2={tx(v)} y1={0} y2={h} stroke="#eef0f3" stroke-width={0.002} />
        ))}
        {(fit ? [] : gridY).map((v) => (
          <line key={`y${v}`} y1={ty(v)} y2={ty(v)} x1={0} x2={w} stroke="#eef0f3" stroke-width={0.002} />
        ))}
        {!fit && (
          // The whole workspace (not when zoomed to a session's path: an arc of it only confuses).
          <g>
            <circle cx={tx(bx)} cy={ty(by)} r={reach} fill="#eef2f7" stroke="#9aa5b1" stroke-width={0.003} data-testid="reach-outer" />
            {clearance > 0 && hi > lo && <circle cx={tx(bx)} cy={ty(by)} r={(hi + lo) / 2} fill="none" stroke="#dcefe3" stroke-width={hi - lo} data-testid="reach-usable" />}
            {inner > 0 && <circle cx={tx(bx)} cy={ty(by)} r={inner} fill="#fff" stroke="#9aa5b1" stroke-width={0.003} />}
            <rect x={tx(bx - 0.03)} y={ty(by) - 0.015} width={0.06} height={0.03} fill="#4b5563" />
            <text x={tx(bx) + 0.04} y={ty(by) + 0.015} font-size={0.045} fill="#4b5563">
              rig base
            </text>
          </g>
        )}
        {regionRadii?.map(([x, y, r, c], i) => (
          <circle key={i} cx={tx(x)} cy={ty(y)} r={r} fill="none" stroke={c} stroke-width={0.003 * sw} />
        ))}
        <path d={d} fill="none" stroke={outOfReach ? "#d1343b" : "#1f3a93"} stroke-width={(trace ? 0.004 : 0.006) * sw} stroke-dasharray={trace ? "0.006 0.004" : undefined} />
        {trace &&
          byColour(runs(trace.colours), trace.points, tx, ty).map(([colour, d]) => (
            <path key={colour} class="trace" d={d} fill="none" stroke={colour} stroke-width={0.004 * sw} stroke-linejoin="round" stroke-linecap="round" />
          ))}
        <line x1={tx(minX + 0.02)} x2={tx(minX + (fit ? 0.07 : 0.12))} y1={ty(minY + 0.02)} y2={ty(minY + 0.02)} stroke="#111" stroke-width={0.004 * sw} />
        <text x={tx(minX + 0.02)} y={ty(minY + 0.02) - 0.01 * sw} font-size={fit ? 0.02 : 0.045} fill="#111">
          {fit ? "5 cm" : "10 cm"}
        </text>
      </svg>
      {outOfReach && (
        <p class="error" role="alert">
          Part of this path is outside the green ring the path must stay in ({(lo * 100).toFixed(0)} to {(hi * 100).toFixed(0)} cm from the base): the rig will refuse it.
        </p>
      )}
    </figure>
  );
}
