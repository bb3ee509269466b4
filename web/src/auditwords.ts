// The audit trail's values in words: named fields, lengths in cm, angles in degrees, times in
// s, an exercise as a therapist would say it ("circle, radius 10.0 cm, centre (0.0, 45.0) cm,
// 8 s per repetition"), never a flattened "center = 0 = 0, 1 = 0.45".
import type { Stage } from "./api";
import { cm, cmAh } from "./regions";

type Unit = "cm" | "s" | "deg" | "N" | "N/m" | "1/m²" | "m/s" | "stage" | "date" | "";

/** Each field the server records: its name in words and how its value reads. The law's
 * symbols (a_h, a, k1, p, h_t …) keep their names: the patient page shows them so. */
const FIELDS: Record<string, [string, Unit]> = {
  a_h: ["a_h", "cm"],
  a_i: ["a_i", "cm"],
  a_r: ["a_r", "cm"],
  a_t: ["a_t", "cm"],
  h_t: ["h_t", "cm"],
  a: ["a", "1/m²"],
  k1: ["k1", "N/m"],
  force_limit: ["force limit", "N"],
  speed_limit: ["speed limit", "m/s"],
  stage_id: ["stage", "stage"],
  patient_id: ["patient", ""],
  rig_id: ["rig", ""],
  exercise: ["exercise", ""],
  kind: ["path", ""],
  center: ["centre", "cm"],
  size: ["size", "cm"],
  period: ["time per repetition", "s"],
  angle: ["angle", "deg"],
  duration: ["duration", "s"],
  repetitions: ["repetitions", ""],
  first_seq: ["first sample", ""],
  overrides: ["own parameters", ""],
  date_of_birth: ["date of birth", ""],
  affected_side: ["affected side", ""],
  expires_at: ["expires", "date"],
  sessions_ended: ["sign-ins ended", ""],
  address: ["from address", ""],
  a_h_before: ["a_h before", "cm"],
};

/** A field's name in words. */
export function fieldName(key: string): string {
  return FIELDS[key]?.[0] ?? key.replace(/_/g, " ");
}

const num = (v: number, digits: number) => String(Number(v.toFixed(digits)));

function withUnit(unit: Unit, v: number, stages: Map<number, Stage>): string {
  switch (unit) {
    case "cm":
      return cmAh(v);
    case "deg":
      return `${num((v * 180) / Math.PI, 1)}°`;
    case "stage": {
      const s = stages.get(v);
      return s ? `${s.code} ${s.name}` : `stage #${v}`;
    }
    case "":
    case "date":
      return String(v);
    default:
      return `${num(v, 4)} ${unit}`;
  }
}

/** An exercise in words, e.g. "circle, radius 10.0 cm, centre (0.0, 45.0) cm, 8 s per
 * repetition, ends after 10 repetitions". */
function exerciseText(e: Record<string, unknown>, stages: Map<number, Stage>): string {
  const parts: string[] = [String(e.kind ?? "path")];
  const size = e.size as number[] | undefined;
  if (Array.isArray(size) && size.length === 2) {
    parts.push(e.kind === "circle" || size[0] === size[1] ? `radius ${cm(size[0])}` : `size ${(size[0] * 100).toFixed(1)} × ${cm(size[1])}`);
  }
  const center = e.center as number[] | undefined;
  if (Array.isArray(center)) parts.push(`centre ${valueText("center", center, stages)}`);
  if (typeof e.angle === "number" && e.angle !== 0) parts.push(`angle ${withUnit("deg", e.angle, stages)}`);
  if (typeof e.period === "number") parts.push(`${num(e.period, 2)} s per repetition`);
  if (typeof e.repetitions === "number") parts.push(`ends after ${e.repetitions} repetitions`);
  else if (typeof e.duration === "number") parts.push(`ends after ${num(e.duration, 1)} s`);
  const known = new Set(["kind", "size", "center", "angle", "period", "repetitions", "duration"]);
  for (const [k, v] of Object.entries(e)) if (!known.has(k) && v !== null && v !== undefined) parts.push(`${fieldName(k)} ${valueText(k, v, stages)}`);
  return parts.join(", ");
}

/** One value of an audit row in words, with units (lengths are stored in m, shown in cm). */
export function valueText(key: string, v: unknown, stages: Map<number, Stage>): string {
  if (v === null || v === undefined || v === "") return "—";
  const unit = FIELDS[key]?.[1] ?? "";
  if (typeof v === "boolean") return v ? "yes" : "no";
  if (typeof v === "number") return withUnit(unit, v, stages);
  if (typeof v === "string" && unit === "date" && !Number.isNaN(Date.parse(v))) return new Date(v).toLocaleString("en-GB", { dateStyle: "medium", timeStyle: "short" });
  if (Array.isArray(v)) {
    if (unit === "cm" && v.every((x) => typeof x === "number")) return `(${v.map((x) => (x * 100).toFixed(1)).join(", ")}) cm`;
    return v.length ? v.map((x) => valueText(key, x, stages)).join(", ") : "none";
  }
  if (typeof v === "object") {
    const o = v as Record<string, unknown>;
    if (key === "exercise") return exerciseText(o, stages);
    const entries = Object.entries(o);
    if (!entries.length) return "none";
    return entries.map(([k, x]) => `${fieldName(k)} ${valueText(k, x, stages)}`).join("; ");
  }
  return String(v);
}
