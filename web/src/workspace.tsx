// The exercise drawn to scale inside the rig's reachable workspace (SVG, metres → px): a
// two-link arm's annulus around its base, or an xy gantry's rectangle with its rails, beam
// and carriage (no arm links).
import { pathPoints, type ExerciseForm } from "./exercise";
import { farthestOutside, gantryParts, reachOf, reachWords, type Reach } from "./reach";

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
  area = reachOf(undefined, 0),
  trace,
  regionRadii,
  testId,
  fit = false,
  desired,
}: {
  exercise: ExerciseForm;
  /** Where the rig reaches and the path must stay (reach.ts): the nominal arm by default. */
  area?: Reach;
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
  // The whole reach in view (not when zoomed): the annulus and its base, or the gantry's rails.
  const extentX: number[] = [];
  const extentY: number[] = [];
  if (!fit && area.kind === "ring") {
    extentX.push(area.base[0] - area.outer, area.base[0] + area.outer);
    extentY.push(area.base[1] - 0.1, area.base[1] + area.outer);
  } else if (!fit && area.kind === "box") {
    extentX.push(area.box.x[0] - 0.06, area.box.x[1] + 0.06);
    extentY.push(area.box.y[0] - 0.11, area.box.y[1] + 0.1); // the scale bar under the lower rail, a name over the upper
  }
  let minX = Math.min(...extentX, ...xs) - margin;
  let maxX = Math.max(...extentX, ...xs) + margin;
  let minY = Math.min(...extentY, ...ys) - margin;
  let maxY = Math.max(...extentY, ...ys) + margin;
  if (fit && maxX - minX < 0.3) [minX, maxX] = [(minX + maxX) / 2 - 0.15, (minX + maxX) / 2 + 0.15];
  if (fit && maxY - minY < 0.3) [minY, maxY] = [(minY + maxY) / 2 - 0.15, (minY + maxY) / 2 + 0.15];
  const w = maxX - minX;
  const h = maxY - minY;
  const tx = (x: number) => x - minX;
  const ty = (y: number) => maxY - y;
  /** A rectangle [x, y, width, height] (m, y its lower edge) as SVG attributes. */
  const rectAt = ([x, y, rw, rh]: [number, number, number, number]) => ({ x: tx(x), y: ty(y + rh), width: rw, height: rh });
  const d = pts.map((p, i) => `${i ? "L" : "M"}${tx(p[0]).toFixed(4)},${ty(p[1]).toFixed(4)}`).join("");
  const outOfReach = !fit && farthestOutside(area, pts) > 0;
  const grid: number[] = [];
  for (let v = Math.ceil(minX * 10) / 10; v <= maxX; v += 0.1) grid.push(v);
  const gridY: number[] = [];
  for (let v = Math.ceil(minY * 10) / 10; v <= maxY; v += 0.1) gridY.push(v);
  return (
    <figure class="workspace" data-testid={testId}>
      <svg viewBox={`0 0 ${w} ${h}`} role="img" aria-label={`the exercise path inside ${reachWords(area)}`} data-reach={area.kind} data-reach-cm={area.kind === "ring" ? (area.outer * 100).toFixed(1) : undefined}>
        {(fit ? [] : grid).map((v) => (
          <line key={`x${v}`} x1={tx(v)} x2={tx(v)} y1={0} y2={h} stroke="#eef0f3" stroke-width={0.002} />
        ))}
        {(fit ? [] : gridY).map((v) => (
          <line key={`y${v}`} y1={ty(v)} y2={ty(v)} x1={0} x2={w} stroke="#eef0f3" stroke-width={0.002} />
        ))}
        {!fit && area.kind === "ring" && (
          // The whole workspace (not when zoomed to a session's path: an arc of it only confuses).
          <g data-testid="reach-ring">
            <circle cx={tx(area.base[0])} cy={ty(area.base[1])} r={area.outer} fill="#eef2f7" stroke="#9aa5b1" stroke-width={0.003} data-testid="reach-outer" />
            {area.hi > area.lo && <circle cx={tx(area.base[0])} cy={ty(area.base[1])} r={(area.hi + area.lo) / 2} fill="none" stroke="#dcefe3" stroke-width={area.hi - area.lo} data-testid="reach-usable" />}
            {area.inner > 0 && <circle cx={tx(area.base[0])} cy={ty(area.base[1])} r={area.inner} fill="#fff" stroke="#9aa5b1" stroke-width={0.003} />}
            <rect x={tx(area.base[0] - 0.03)} y={ty(area.base[1]) - 0.015} width={0.06} height={0.03} fill="#4b5563" />
            <text x={tx(area.base[0]) + 0.04} y={ty(area.base[1]) + 0.015} font-size={0.045} fill="#4b5563">
              rig base
            </text>
          </g>
        )}
        {!fit && area.kind === "box" && <Gantry area={area} rectAt={rectAt} tx={tx} ty={ty} />}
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
          Part of this path is outside {reachWords(area)}, where the path must stay: the rig will refuse it.
        </p>
      )}
    </figure>
  );
}

type Rect = [number, number, number, number];

/** An xy gantry (m → SVG): its rectangle, the usable part in green, the two rails along x
 * beside it, the beam across them and the carriage at the rectangle's centre. */
function Gantry({ area, rectAt, tx, ty }: { area: Extract<Reach, { kind: "box" }>; rectAt: (r: Rect) => Record<string, number>; tx: (x: number) => number; ty: (y: number) => number }) {
  const { box, usable } = area;
  const centre: [number, number] = [(box.x[0] + box.x[1]) / 2, (box.y[0] + box.y[1]) / 2];
  const parts = gantryParts(box, centre);
  const whole: Rect = [box.x[0], box.y[0], box.x[1] - box.x[0], box.y[1] - box.y[0]];
  const green: Rect = [usable.x[0], usable.y[0], usable.x[1] - usable.x[0], usable.y[1] - usable.y[0]];
  return (
    <g data-testid="reach-box">
      {parts.rails.map((r, i) => (
        <rect key={i} {...rectAt(r)} fill="#9aa5b1" data-testid="gantry-rail" />
      ))}
      <rect {...rectAt(whole)} fill="#eef2f7" stroke="#9aa5b1" stroke-width={0.003} data-testid="reach-outer" />
      {usable.x[1] > usable.x[0] && usable.y[1] > usable.y[0] && <rect {...rectAt(green)} fill="#dcefe3" data-testid="reach-usable" />}
      <rect {...rectAt(parts.beam)} fill="#b8c0cc" opacity={0.7} data-testid="gantry-beam" />
      <rect {...rectAt(parts.carriage)} fill="none" stroke="#4b5563" stroke-width={0.004} data-testid="gantry-carriage" />
      <text x={tx(box.x[0] - 0.04)} y={ty(box.y[1] + 0.07)} font-size={0.035} fill="#4b5563">
        xy gantry
      </text>
    </g>
  );
}
