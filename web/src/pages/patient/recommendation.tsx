// The recommended next a_h: its reason in words, approve (one audited change, after the
// old → new bands are shown and confirmed) or dismiss.
import { useState } from "preact/hooks";
import { useRegions } from "./band";
import { api, data, getJson, type Patient } from "../../api";
import { cm } from "../../regions";
import { Confirm, ErrorBox, fmtDate, useLoad } from "../../ui";

type Recommendation = { recommended_a_h: number; change: string; reason: string; based_on: unknown[] };
type Dismissed = { at: string; username: string; reason: string };
type Approved = { at: string; username: string; a_h_before: number | null; a_h_after: number | null };
type ProgressOut = { recommendation: Recommendation; current_a_h: number; dismissed: Dismissed | null; approved: Approved | null };

export function RecommendationCard({ patient, version, onApplied }: { patient: Patient; version: number; onApplied: (p: Patient, note: string) => void }) {
  const [answered, setAnswered] = useState(0);
  const prog = useLoad(() => getJson<ProgressOut>(`/api/patients/${patient.id}/progress`), [patient.id, version, answered]);
  const [dismissing, setDismissing] = useState(false);
  const [why, setWhy] = useState("");
  const [busy, setBusy] = useState(false);
  const [error, setError] = useState<unknown>(null);
  const [confirming, setConfirming] = useState(false);
  const rec = prog.value?.recommendation;
  const params = patient.effective.params as Record<string, unknown>;
  const before = useRegions(params, prog.value?.current_a_h ?? patient.effective.radii.a_h).regions;
  const after = useRegions(params, rec?.recommended_a_h ?? patient.effective.radii.a_h).regions;
  if (prog.error) return <ErrorBox error={prog.error} />;
  if (!rec) return null;
  const dismissed = prog.value?.dismissed ?? null;
  const answer = { recommended_a_h: rec.recommended_a_h, change: rec.change as "widen" | "narrow", reason: "" };
  const approve = async () => {
    setConfirming(false);
    setBusy(true);
    setError(null);
    try {
      const r = data(await api.POST("/api/patients/{patient_id}/recommendation/approve", { params: { path: { patient_id: patient.id } }, body: answer }));
      setAnswered((n) => n + 1);
      onApplied(r.patient as unknown as Patient, `Recommendation approved: a_h is now ${cm(rec.recommended_a_h)}.`);
    } catch (e) {
      setError(e);
    } finally {
      setBusy(false);
    }
  };
  const dismiss = async (e: Event) => {
    e.preventDefault();
    setBusy(true);
    setError(null);
    try {
      data(await api.POST("/api/patients/{patient_id}/recommendation/dismiss", { params: { path: { patient_id: patient.id } }, body: { ...answer, reason: why.trim() } }));
      setDismissing(false);
      setWhy("");
      setAnswered((n) => n + 1);
      onApplied(patient, `Recommendation dismissed: a_h stays ${cm(prog.value?.current_a_h)}.`);
    } catch (err) {
      setError(err);
    } finally {
      setBusy(false);
    }
  };
  return (
    <section class="card" aria-labelledby="rec-title" data-testid="recommendation">
      <h2 id="rec-title">Recommended next a_h</h2>
      <p>
        <strong>{cm(rec.recommended_a_h)}</strong> ({rec.change}). <span class="muted" data-testid="recommendation-reason">{rec.reason}</span>
      </p>
      {dismissed ? (
        <p class="muted" data-testid="recommendation-dismissed">
          Dismissed by {dismissed.username} on {fmtDate(dismissed.at)}
          {dismissed.reason ? ` (${dismissed.reason})` : ""}. It comes back when a new session changes the recommendation.
        </p>
      ) : rec.change !== "keep" ? (
        dismissing ? (
          <form class="row" onSubmit={dismiss}>
            <label class="grow">
              Why not (optional, kept in the audit trail)
              <input value={why} maxLength={500} onInput={(e) => setWhy(e.currentTarget.value)} data-testid="dismiss-reason" />
            </label>
            <button type="submit" disabled={busy} data-testid="dismiss-confirm">
              Dismiss the recommendation
            </button>
            <button type="button" class="secondary" onClick={() => setDismissing(false)}>
              Keep it
            </button>
          </form>
        ) : (
          <div class="row">
            <button type="button" onClick={() => setConfirming(true)} disabled={busy} data-testid="approve">
              Approve: set a_h to {cm(rec.recommended_a_h)}
            </button>
            <button type="button" class="secondary" onClick={() => setDismissing(true)} data-testid="dismiss">
              Dismiss
            </button>
          </div>
        )
      ) : null}
      {rec.change === "keep" && prog.value?.approved && (
        <p class="muted" data-testid="recommendation-approved">
          Last approved by {prog.value.approved.username} on {fmtDate(prog.value.approved.at)}: a_h {cm(prog.value.approved.a_h_before)} → {cm(prog.value.approved.a_h_after)}.
        </p>
      )}
      {confirming && (
        <Confirm
          title={`${rec.change === "widen" ? "Widen" : "Narrow"} the free band for ${patient.name}?`}
          testId="approve-confirm"
          cancel="Not now"
          onCancel={() => setConfirming(false)}
          actions={
            <button type="button" onClick={approve} disabled={busy} data-testid="approve-confirm-yes">
              Set a_h to {cm(rec.recommended_a_h)}
            </button>
          }
        >
          <table class="bands-change" data-testid="approve-bands">
            <thead>
              <tr><th>band</th><th>now</th><th>after</th></tr>
            </thead>
            <tbody>
              <tr><td>free band H-DR (a_h)</td><td>0 – {cm(before?.a_h)}</td><td>0 – {cm(after?.a_h)}</td></tr>
              <tr><td>restoring band R-DR</td><td>{cm(before?.a_h)} – {cm(before?.a_r)}</td><td>{cm(after?.a_h)} – {cm(after?.a_r)}</td></tr>
              <tr><td>safety stop S-SR from</td><td>{cm(before?.a_r)}</td><td>{cm(after?.a_r)}</td></tr>
            </tbody>
          </table>
          <p>
            This is saved as {patient.name}'s a_h (audited), and sent to a running session's rig. The next recommendation needs new sessions at {cm(rec.recommended_a_h)}.
          </p>
        </Confirm>
      )}
      <ErrorBox error={error} />
    </section>
  );
}
