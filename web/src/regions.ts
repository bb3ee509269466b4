// The regions' names and colours as the dashboard uses them. Both come from Python
// (controller.law.REGION_NAMES / REGION_COLOURS, generated into api/constants.ts), as do the
// 3D view's and the simulator's plots: one palette.
import { GLOSSARY } from "./api/glossary";
import { LAW_BOUNDS, REGIONS } from "./api/constants";

export const REGION_NAMES = REGIONS.names;
export type RegionName = (typeof REGION_NAMES)[number];

/** Colours by region code (0 H-DR … 3 SS-SR). TS-SR and SS-SR are both the safety stop. */
export const REGION_COLOURS: readonly string[] = REGIONS.colours;

/** `#rrggbb` at opacity `alpha` (0…1), as CSS `rgba(…)`. */
export function translucent(hex: string, alpha: number): string {
  const v = parseInt(hex.slice(1), 16);
  return `rgba(${(v >> 16) & 255},${(v >> 8) & 255},${v & 255},${alpha})`;
}

/** The bands' fills on charts: H-DR, R-DR and the safety stop (TS-SR's red), translucent. */
export const REGION_BANDS = {
  hdr: translucent(REGION_COLOURS[0], 0.16),
  rdr: translucent(REGION_COLOURS[1], 0.18),
  ssr: translucent(REGION_COLOURS[2], 0.14),
};

/** What each region means, for a therapist. */
export const REGION_MEANING: readonly string[] = REGION_NAMES.map((n) => GLOSSARY.regions[n]);

export function regionName(code: number | null | undefined): string {
  return code == null || code < 0 || code > 3 ? "idle" : REGION_NAMES[code];
}

export function regionColour(code: number | null | undefined): string {
  return code == null || code < 0 || code > 3 ? REGIONS.idle_colour : REGION_COLOURS[code];
}

/** The paper's stiffness profile k_p(r) in N/m at r (m): k1 (1 − v)² v with
 * v = exp(−a (r² − a_h²)) outside H-DR, 0 inside. */
export function stiffness(r: number, a_h: number, a: number, k1: number): number {
  if (r <= a_h) return 0;
  const v = Math.exp(-a * (r * r - a_h * a_h));
  return k1 * (1 - v) * (1 - v) * v;
}

export const cm = (m: number | null | undefined, digits = 1): string =>
  m == null || !Number.isFinite(m) ? "—" : `${(m * 100).toFixed(digits)} cm`;

/** Largest a_h the server accepts (the law's bound, LAW_BOUNDS.a_h), in cm. */
export const A_H_MAX_CM = Math.round(LAW_BOUNDS.a_h.high * 100);

/** The a_h field's text read as centimetres: the value typed, the value that is set (`tenths`:
 * rounded half up to 0.1 cm = 1 mm, the step a therapist sets; `null` when invalid), or an
 * error in words (never 0 for letters or an empty field, as `Number("")` would give). */
export function parseAhCm(text: string): { value: number | null; tenths: number | null; error: string } {
  const t = text.trim().replace(",", ".");
  if (!t) return { value: null, tenths: null, error: "Enter a_h in centimetres (a number from 0 to 30)." };
  if (!/^[-+]?(\d+\.?\d*|\.\d+)$/.test(t)) return { value: null, tenths: null, error: `"${text.trim()}" is not a number: enter a_h in centimetres, from 0 to ${A_H_MAX_CM}.` };
  const v = Number(t);
  // Shift the decimal text, not the binary value: 2.55 * 10 is 25.499… but "2.55e1" is 25.5.
  const tenths = Math.round(Number(`${t}e1`)) / 10;
  // The range holds for the value that is set: 30.04 is set as 30.0 and allowed.
  if (v < 0 || tenths > A_H_MAX_CM) return { value: null, tenths: null, error: `a_h must be from 0 to ${A_H_MAX_CM} cm; ${v} cm is out of range.` };
  return { value: v, tenths, error: "" };
}

/** a_h (m) in cm as a therapist reads it: one decimal, two when it is not a whole mm. */
export function cmAh(m: number): string {
  return cm(m, Math.abs(m * 1000 - Math.round(m * 1000)) < 1e-6 ? 1 : 2);
}
