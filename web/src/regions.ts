// The region palette and names: the ONE place the dashboard (and, by docs/architecture.md,
// the 3D view) takes its region colours from.
import { GLOSSARY } from "./api/glossary";

export const REGION_NAMES = ["H-DR", "R-DR", "TS-SR", "SS-SR"] as const;
export type RegionName = (typeof REGION_NAMES)[number];

/** Colours by region code (0 H-DR … 3 SS-SR). TS-SR and SS-SR are both the safety stop. */
export const REGION_COLOURS: readonly string[] = ["#2e9d5b", "#e0a100", "#d1343b", "#8f1d22"];
export const REGION_BANDS = { hdr: "rgba(46,157,91,0.16)", rdr: "rgba(224,161,0,0.18)", ssr: "rgba(209,52,59,0.14)" };

/** What each region means, for a therapist. */
export const REGION_MEANING: readonly string[] = REGION_NAMES.map((n) => GLOSSARY.regions[n]);

export function regionName(code: number | null | undefined): string {
  return code == null || code < 0 || code > 3 ? "idle" : REGION_NAMES[code];
}

export function regionColour(code: number | null | undefined): string {
  return code == null || code < 0 || code > 3 ? "#6b7280" : REGION_COLOURS[code];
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

/** Largest a_h the server accepts (BOUNDS["a_h"] = 0…0.3 m), in cm. */
export const A_H_MAX_CM = 30;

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
