// Drawing the patient's screen on a canvas: the free band (H-DR) as a soft corridor around
// the path, the moving desired point as a white ring, the hand as a dot in its region's
// colour. Colours come from ../regions (the dashboard's one palette); the geometry (the
// path once around and the radii in force) from the server, as for the 3D view.
import { REGION_COLOURS, regionColour } from "../regions";
import type { Scene } from "./stream";

/** The screen's background: dark, so white and the palette's colours stand out from 2 m. */
export const BACKGROUND = "#0f1b2d";
/** How much of the free band's colour the corridor takes over the background (soft). */
export const CORRIDOR_MIX = 0.42;
const PATH_COLOUR = "#f3f4f6";
const RING_COLOUR = "#ffffff";

function rgb(hex: string): [number, number, number] {
  return [1, 3, 5].map((i) => parseInt(hex.slice(i, i + 2), 16)) as [number, number, number];
}

/** The corridor's colour: H-DR's palette colour mixed with the background, opaque (so the
 * corridor's pixels are exactly this colour). */
export function corridorColour(): [number, number, number] {
  const [r0, g0, b0] = rgb(BACKGROUND);
  const [r1, g1, b1] = rgb(REGION_COLOURS[0]);
  const m = (a: number, b: number) => Math.round(a + (b - a) * CORRIDOR_MIX);
  return [m(r0, r1), m(g0, g1), m(b0, b1)];
}

/** Metres (rig base frame, y away from the patient) to canvas pixels (y down). */
export type View = { scale: number; ox: number; oy: number };

/** Fit the path and the restoring band around it into `w × h` (px) with margins, the top
 * `top` px left for the counters. */
export function fitView(scene: Scene, w: number, h: number, top: number, bottom: number): View {
  let [x0, y0, x1, y1] = [Infinity, Infinity, -Infinity, -Infinity];
  for (const [x, y] of scene.path) {
    x0 = Math.min(x0, x);
    x1 = Math.max(x1, x);
    y0 = Math.min(y0, y);
    y1 = Math.max(y1, y);
  }
  const pad = Math.max(scene.a_h, 0.02) + 0.02;
  x0 -= pad;
  x1 += pad;
  y0 -= pad;
  y1 += pad;
  const availH = Math.max(50, h - top - bottom);
  const scale = Math.min((w * 0.92) / (x1 - x0), availH / (y1 - y0));
  const ox = w / 2 - ((x0 + x1) / 2) * scale;
  const oy = top + availH / 2 + ((y0 + y1) / 2) * scale;
  return { scale, ox, oy };
}

export function toPx(v: View, x: number, y: number): [number, number] {
  return [v.ox + x * v.scale, v.oy - y * v.scale];
}

function tracePath(ctx: CanvasRenderingContext2D, scene: Scene, v: View): void {
  ctx.beginPath();
  scene.path.forEach(([x, y], i) => {
    const [px, py] = toPx(v, x, y);
    if (i === 0) ctx.moveTo(px, py);
    else ctx.lineTo(px, py);
  });
  if (scene.closed) ctx.closePath();
}

/** The still part (background, corridor, path), drawn once per scene or size into `ctx`. */
export function drawBackdrop(ctx: CanvasRenderingContext2D, w: number, h: number, scene: Scene | null, v: View | null, unit: number): void {
  ctx.fillStyle = BACKGROUND;
  ctx.fillRect(0, 0, w, h);
  if (!scene || !v) return;
  ctx.lineJoin = "round";
  ctx.lineCap = "round";
  if (scene.a_h > 0) {
    const [r, g, b] = corridorColour();
    ctx.strokeStyle = `rgb(${r},${g},${b})`;
    ctx.lineWidth = 2 * scene.a_h * v.scale;
    tracePath(ctx, scene, v);
    ctx.stroke();
  }
  ctx.strokeStyle = PATH_COLOUR;
  ctx.globalAlpha = 0.55;
  ctx.lineWidth = Math.max(2, 0.35 * unit);
  ctx.setLineDash([1.6 * unit, 1.2 * unit]);
  tracePath(ctx, scene, v);
  ctx.stroke();
  ctx.setLineDash([]);
  ctx.globalAlpha = 1;
}

/** The moving parts: the desired point (a white ring) and the hand (a dot in its region's
 * colour, white-edged); `hand` null hides it (stale data: never a frozen hand). */
export function drawMoving(ctx: CanvasRenderingContext2D, v: View, unit: number, target: [number, number] | null, hand: [number, number] | null, region: number): void {
  if (target) {
    const [tx, ty] = toPx(v, target[0], target[1]);
    ctx.beginPath();
    ctx.arc(tx, ty, 2.6 * unit, 0, 2 * Math.PI);
    ctx.strokeStyle = RING_COLOUR;
    ctx.lineWidth = 0.8 * unit;
    ctx.stroke();
  }
  if (hand) {
    const [hx, hy] = toPx(v, hand[0], hand[1]);
    ctx.beginPath();
    ctx.arc(hx, hy, 1.5 * unit, 0, 2 * Math.PI);
    ctx.fillStyle = regionColour(Math.min(region, 1));
    ctx.fill();
    ctx.strokeStyle = RING_COLOUR;
    ctx.lineWidth = 0.45 * unit;
    ctx.stroke();
  }
}
