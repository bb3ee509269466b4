// The a_h slider (patient page, live page): a scale that gives the common 0–5 cm three
// quarters of the track and 5–30 cm the last quarter; the typed value beside it still takes
// the whole range. Arrow keys move it by 0.1 cm, Page Up/Down by 1 cm, wherever it is.
import { A_H_MAX_CM } from "./regions";

/** Positions of the track (the range input's max). */
export const AH_TRACK = 1000;
/** Up to this a_h (cm) the track is fine-grained … */
export const AH_KNEE_CM = 5;
/** … over this share of the track. */
export const AH_KNEE_SHARE = 0.75;
const KNEE = AH_TRACK * AH_KNEE_SHARE;
/** The scale's labels (cm). */
const TICKS = [0, 1, 2, 3, 4, 5, 15, 30];

/** The track position of ``cm`` (clipped to 0…A_H_MAX_CM). */
export function ahToTrack(cm: number): number {
  const c = Math.min(A_H_MAX_CM, Math.max(0, cm));
  return c <= AH_KNEE_CM ? (c / AH_KNEE_CM) * KNEE : KNEE + ((c - AH_KNEE_CM) / (A_H_MAX_CM - AH_KNEE_CM)) * (AH_TRACK - KNEE);
}

/** The a_h (cm, to 0.1 cm) at track position ``pos``. */
export function trackToAh(pos: number): number {
  const p = Math.min(AH_TRACK, Math.max(0, pos));
  const c = p <= KNEE ? (p / KNEE) * AH_KNEE_CM : AH_KNEE_CM + ((p - KNEE) / (AH_TRACK - KNEE)) * (A_H_MAX_CM - AH_KNEE_CM);
  return Math.round(c * 10) / 10;
}

/** The slider for ``valueCm`` (cm); ``onCm`` gets the a_h chosen on it, as text (cm). */
export function AhSlider({ valueCm, onCm, testId }: { valueCm: number; onCm: (text: string) => void; testId: string }) {
  const key = (e: KeyboardEvent) => {
    const by = { ArrowRight: 0.1, ArrowUp: 0.1, ArrowLeft: -0.1, ArrowDown: -0.1, PageUp: 1, PageDown: -1 }[e.key];
    const to = by !== undefined ? valueCm + by : e.key === "Home" ? 0 : e.key === "End" ? A_H_MAX_CM : null;
    if (to === null) return;
    e.preventDefault();
    onCm((Math.round(Math.min(A_H_MAX_CM, Math.max(0, to)) * 10) / 10).toFixed(1));
  };
  return (
    <span class="ah-slider">
      <input
        type="range"
        min={0}
        max={AH_TRACK}
        step={1}
        value={Math.round(ahToTrack(valueCm))}
        onInput={(e) => onCm(trackToAh(Number(e.currentTarget.value)).toFixed(1))}
        onKeyDown={key}
        aria-valuetext={`${valueCm.toFixed(1)} centimetres`}
        data-testid={testId}
      />
      <span class="ah-scale" aria-hidden="true" data-testid={`${testId}-scale`}>
        {TICKS.map((t) => (
          <span key={t} style={{ left: `${(ahToTrack(t) / AH_TRACK) * 100}%` }}>
            {t}
          </span>
        ))}
      </span>
    </span>
  );
}
