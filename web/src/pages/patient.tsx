// One patient: profile, stage, the a_h control (cm) with the radii and k_p(r) drawn as it
// moves, saving with a reason, the audited history of parameter changes, the recommended
// next a_h (approve = one audited change; dismiss), their sessions.
import { useEffect, useMemo, useRef, useState } from "preact/hooks";
import { api, data, getJson, type Patient, type Regions } from "../api";
import { AhSlider } from "../ahslider";
import { Chart } from "../chart";
import { A_H_MAX_CM, REGION_BANDS, REGION_COLOURS, cm, cmAh, parseAhCm, stiffness } from "../regions";
import { navigate } from "../router";
import { Confirm, ErrorBox, Loading, fmtDate, inView, useLoad } from "../ui";
import { ENDED, Exports } from "./insight";
import { PatientForm } from "./patients";
import { GLOSSARY } from "../api/glossary";

type Recommendation = { recommended_a_h: number; change: string; reason: string; based_on: unknown[] };
const BEYOND_A_T = "rgba(143,29,34,0.22)";
type Dismissed = { at: string; username: string; reason: string };
type Approved = { at: string; username: string; a_h_before: number | null; a_h_after: number | null };
type ProgressOut = { recommendation: Recommendation; current_a_h: number; dismissed: Dismissed | null; approved: Approved | null };

function useRegions(params: Record<string, unknown>, a_h: number) {
  const [regions, setRegions] = useState<Regions | null>(null);
  const [error, setError] = useState<unknown>(null);
  const seq = useRef(0);
  useEffect(() => {
    const n = ++seq.current;
    const t = setTimeout(async () => {
      try {
        const query = { a_h, a: Number(params.a), p: Number(params.p), h_t: Number(params.h_t), k1: Number(params.k1), a_r_reading: params.a_r_reading as "paper" | "exact" };
        const r = data(await api.GET("/api/regions", { params: { query } }));
        if (n === seq.current) {
          setRegions(r);
          setError(null);
        }
      } catch (e) {
        if (n === seq.current) setError(e);
      }
    }, 40);
    return () => clearTimeout(t);
  }, [a_h, params]);
  return { regions, error };
}

function StiffnessChart({ regions }: { regions: Regions }) {
  const p = regions.params as Record<string, number>;
  const rMax = Math.max(0.05, regions.a_t * 1.25);
  const plotData = useMemo(() => {
    const n = 300;
    const r: number[] = [];
    const k: number[] = [];
    for (let i = 0; i <= n; i++) {
      const x = (rMax * i) / n;
      r.push(x * 100);
      k.push(stiffness(x, regions.a_h, p.a, p.k1));
    }
    return [r, k] as [number[], number[]];
  }, [regions]);
  const bands = [
    { from: 0, to: regions.a_h * 100, colour: REGION_BANDS.hdr },
    { from: regions.a_h * 100, to: regions.a_r * 100, colour: REGION_BANDS.rdr },
    { from: regions.a_r * 100, to: regions.a_t * 100, colour: REGION_BANDS.ssr },
    { from: regions.a_t * 100, to: rMax * 100, colour: BEYOND_A_T },
  ];
  return (
    <Chart
      title="Restoring stiffness k_p by distance from the path, with the bands"
      testId="stiffness-chart"
      data={plotData}
      series={[{ label: "k_p (N/m)", stroke: "#1f2937", width: 2 }]}
      xLabel="distance from the path (cm)"
      yLabel="k_p (N/m)"
      xBands={bands}
      xRange={[0, rMax * 100]}
      height={220}
    />
  );
}

function Radii({ regions }: { regions: Regions }) {
  const rows: [string, number, string, string][] = [
    ["a_h", regions.a_h, GLOSSARY.radii.a_h, REGION_COLOURS[0]],
    ["a_i", regions.a_i, GLOSSARY.radii.a_i, REGION_COLOURS[1]],
    ["a_r", regions.a_r, GLOSSARY.radii.a_r, REGION_COLOURS[1]],
    ["a_t", regions.a_t, GLOSSARY.radii.a_t, REGION_COLOURS[2]],
  ];
  return (
    <dl class="radii" data-testid="radii">
      {rows.map(([k, v, what, c]) => (
        <div key={k}>
          <dt>
            <span class="swatch" style={{ background: c }} /> {k}
          </dt>
          <dd data-testid={`radius-${k}`}>{cm(v, 2)}</dd>
          <dd class="muted">{what}</dd>
        </div>
      ))}
    </dl>
  );
}

export function BandLegend() {
  const items: [string, string][] = [
    [REGION_BANDS.hdr, "0 to a_h: free band (H-DR), no robot force"],
    [REGION_BANDS.rdr, "a_h to a_r: restoring band (R-DR), the robot pulls back"],
    [REGION_BANDS.ssr, "a_r to a_t: transition to the safety stop (TS-SR)"],
    [BEYOND_A_T, "beyond a_t: safety stop (SS-SR), the robot holds still"],
  ];
  return (
    <p class="legend-regions">
      {items.map(([c, t]) => (
        <span key={t}>
          <span class="swatch" style={{ background: c, border: "1px solid #9ca3af" }} /> {t}
        </span>
      ))}
    </p>
  );
}

function AhControl({ patient, onSaved }: { patient: Patient; onSaved: (p: Patient, note: string) => void }) {
  // The value in force (m): the saved answer until the page has reloaded the patient.
  const [saved, setSaved] = useState<number | null>(null);
  useEffect(() => setSaved(null), [patient]);
  const current = saved ?? patient.effective.radii.a_h;
  const inForce = cmAh(current);
  const fieldOf = (m: number) => (Math.round(m * 1000) / 10).toFixed(1);
  const [text, setText] = useState(fieldOf(current));
  // A new value in force (saved here, approved, another stage) resets the control to it.
  useEffect(() => setText(fieldOf(current)), [current]);
  const parsed = parseAhCm(text);
  const valid = parsed.tenths !== null;
  // What is previewed, shown on the button and sent: the entry rounded to 0.1 cm (m).
  const valueCm = parsed.tenths ?? Math.round(current * 1000) / 10;
  const a_h = Math.round(valueCm * 10) / 1000;
  const rounded = valid && parsed.value !== parsed.tenths;
  const [reason, setReason] = useState("");
  const [error, setError] = useState<unknown>(null);
  const [busy, setBusy] = useState(false);
  const params = patient.effective.params as Record<string, unknown>;
  const { regions, error: regionError } = useRegions(params, a_h);
  const changed = valid && Math.abs(a_h - current) > 5e-6;

  const save = async (e: Event) => {
    e.preventDefault();
    if (!changed) return;
    if (!reason.trim()) return setError(new Error("Say why you change a_h: the reason is kept in the audit trail."));
    setBusy(true);
    setError(null);
    try {
      const r = data(await api.PATCH("/api/patients/{patient_id}", { params: { path: { patient_id: patient.id } }, body: { a_h, reason: reason.trim() } }));
      const live = r.live_config;
      setReason("");
      setSaved(r.effective.radii.a_h);
      onSaved(r, live.sent ? `Saved; the running session's rig ${live.accepted ? "accepted" : "did not accept"} the change (${live.reason}).` : `Saved (${live.reason}).`);
    } catch (err) {
      setError(err);
    } finally {
      setBusy(false);
    }
  };

  return (
    <section class="card" aria-labelledby="ah-title">
      <h2 id="ah-title">Free band a_h</h2>
      <p class="muted">
        In force now: <strong data-testid="ah-in-force">{inForce}</strong> ({patient.effective.source.a_h === "patient" ? "the patient's own value" : `from stage ${patient.stage_code}`}). Move the control to see the bands before saving.
      </p>
      <form onSubmit={save} class="ah-form">
        <div class="ah-inputs">
          <label class="grow">
            a_h (cm)
            <AhSlider valueCm={valueCm} onCm={setText} testId="ah-slider" />
          </label>
          <label>
            value (cm)
            <input
              type="text"
              inputMode="decimal"
              value={text}
              onInput={(e) => setText(e.currentTarget.value)}
              aria-invalid={!valid}
              aria-describedby="ah-error"
              data-testid="ah-number"
            />
          </label>
        </div>
        {!valid && (
          <p class="error" id="ah-error" role="alert" data-testid="ah-error" ref={inView}>
            {parsed.error} Nothing is saved.
          </p>
        )}
        <p class="muted">Allowed: 0 to {A_H_MAX_CM} cm, in steps of 0.1 cm (the slider gives 0 to 5 cm three quarters of its track; type any value).</p>
        {rounded && (
          <p class="muted" data-testid="ah-rounded">
            a_h is set to the nearest 0.1 cm: {text.trim()} cm is previewed and saved as {valueCm.toFixed(1)} cm.
          </p>
        )}
        {valid && valueCm === 0 && <p class="muted">0 cm: no free band, the robot pulls back at the smallest deviation from the path.</p>}
        <ErrorBox error={regionError} />
        {regions && valid && (
          <div class="ah-preview">
            <Radii regions={regions} />
            <StiffnessChart regions={regions} />
            <BandLegend />
          </div>
        )}
        <label>
          Reason for the change (required, kept in the audit trail)
          <input value={reason} onInput={(e) => setReason(e.currentTarget.value)} placeholder="e.g. more control in the last sessions" data-testid="ah-reason" />
        </label>
        <ErrorBox error={error} />
        <div class="row">
          <button type="submit" disabled={busy || !changed} data-testid="ah-save">
            {!valid ? "Save (enter a valid a_h first)" : changed ? `Save a_h = ${valueCm.toFixed(1)} cm` : `Save (a_h is already ${inForce})`}
          </button>
          {(changed || !valid) && (
            <button type="button" class="secondary" onClick={() => setText(fieldOf(current))}>
              Back to {inForce}
            </button>
          )}
        </div>
      </form>
    </section>
  );
}

function History({ patientId, version, stages }: { patientId: number; version: number; stages: { id: number; code: string; name: string }[] }) {
  const stage = (id: unknown) => {
    const st = stages.find((x) => x.id === id);
    return st ? `stage ${st.code} ${st.name}` : `stage #${String(id)}`;
  };
  const audit = useLoad(async () => data(await api.GET("/api/audit", { params: { query: { entity: "patient", entity_id: String(patientId), limit: 200 } } })), [patientId, version]);
  const changes = (audit.value ?? []).filter((a) => a.action === "parameter_changed" || a.action === "recommendation_dismissed" || a.action === "patient_created" || a.action.includes("archiv"));
  const show = (v: Record<string, unknown> | null | undefined) =>
    v
      ? Object.entries(v)
          .filter(([k]) => ["a_h", "stage_id", "overrides", "archived"].includes(k))
          .map(([k, x]) => (k === "a_h" ? (typeof x === "number" ? `a_h ${cm(x)} (patient's own)` : "a_h from the stage") : k === "stage_id" ? stage(x) : `${k} ${JSON.stringify(x)}`))
          .join(", ")
      : "";
  return (
    <section class="card" aria-labelledby="hist-title">
      <h2 id="hist-title">History of parameter changes</h2>
      <ErrorBox error={audit.error} />
      {audit.loading && !audit.value ? (
        <Loading what="the history" />
      ) : (
        <div class="table-wrap">
          <table class="list" data-testid="history">
            <thead>
              <tr>
                <th>When</th>
                <th>Who</th>
                <th>Change</th>
                <th>Reason</th>
              </tr>
            </thead>
            <tbody>
              {changes.map((a) => (
                <tr key={a.id}>
                  <td>{fmtDate(a.at)}</td>
                  <td>{a.username || "system"}</td>
                  <td>
                    {a.action === "parameter_changed"
                      ? `${show(a.old)} → ${show(a.new)}`
                      : a.action === "recommendation_dismissed"
                        ? `recommendation dismissed (${String(a.new?.change ?? "")} a_h to ${cm(Number(a.new?.recommended_a_h))}); a_h unchanged`
                        : a.action.replace("_", " ")}
                  </td>
                  <td>{a.reason || <span class="muted">—</span>}</td>
                </tr>
              ))}
            </tbody>
          </table>
          {!changes.length && <p class="muted">No change yet.</p>}
        </div>
      )}
    </section>
  );
}

/** The recommended next a_h; its reason is the server's text for a therapist (cm, sessions by number and day). */
function RecommendationCard({ patient, version, onApplied }: { patient: Patient; version: number; onApplied: (p: Patient, note: string) => void }) {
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

function Sessions({ patientId }: { patientId: number }) {
  const sessions = useLoad(async () => data(await api.GET("/api/sessions", { params: { query: { patient_id: patientId, limit: 50 } } })), [patientId]);
  const latest = (sessions.value ?? []).find((s) => ENDED.includes(s.state));
  return (
    <section class="card" aria-labelledby="sess-title">
      <h2 id="sess-title">Sessions</h2>
      <ErrorBox error={sessions.error} />
      {sessions.value && <Exports patientId={patientId} session={latest} label={latest ? `Download (latest session, ${fmtDate(latest.started_at ?? latest.created_at)}):` : "Download:"} />}
      <ul class="plain" data-testid="session-list">
        {(sessions.value ?? []).map((s) => (
          <li key={s.id}>
            <a href={s.state === "running" || s.state === "created" ? `/sessions/${s.id}/live` : `/sessions/${s.id}`}>
              {fmtDate(s.started_at ?? s.created_at)}
            </a>{" "}
            — {s.state} on {s.rig_id}, a_h {cm((s.params as Record<string, number>).a_h)}
          </li>
        ))}
      </ul>
      {sessions.value && !sessions.value.length && <p class="muted">No session yet.</p>}
    </section>
  );
}

export function PatientPage({ patientId }: { patientId: number }) {
  const [version, setVersion] = useState(0);
  const [note, setNote] = useState("");
  const [editing, setEditing] = useState(false);
  const [error, setError] = useState<unknown>(null);
  const patient = useLoad(async () => data(await api.GET("/api/patients/{patient_id}", { params: { path: { patient_id: patientId } } })), [patientId, version]);
  const stages = useLoad(async () => data(await api.GET("/api/stages")), []);
  const p = patient.value;
  const saved = (_: Patient, text: string) => {
    setNote(text);
    setEditing(false);
    setVersion((v) => v + 1);
  };
  const archive = async () => {
    if (!p) return;
    try {
      const path = p.archived ? "/api/patients/{patient_id}/unarchive" : "/api/patients/{patient_id}/archive";
      data(await api.POST(path, { params: { path: { patient_id: p.id } } }));
      saved(p, p.archived ? "The patient is back in the list." : "Archived: the patient leaves the list, the history stays.");
    } catch (e) {
      setError(e);
    }
  };
  if (patient.error) return <main><ErrorBox error={patient.error} /></main>;
  if (!p) return <main><Loading what="the patient" /></main>;
  return (
    <main>
      <div class="title-row">
        <h1>
          {p.name} <span class="muted">{p.code}</span>
        </h1>
        <div class="row">
          <button type="button" onClick={() => navigate(`/sessions/new?patient=${p.id}`)} disabled={p.archived} data-testid="start-session">
            Start a session
          </button>
          <a class="button secondary" href={`/patients/${p.id}/progress`}>
            Progress
          </a>
        </div>
      </div>
      {note && (
        <p class="notice" role="status" data-testid="patient-notice">
          {note}
        </p>
      )}
      <ErrorBox error={error} />
      <section class="card profile" aria-labelledby="profile-title">
        <h2 id="profile-title">Profile</h2>
        <dl class="facts">
          <div class="wide">
            <dt>Recovery stage</dt>
            <dd data-testid="stage">
              {p.stage_code} — {p.stage_name}
              {p.stage_description && (
                <span class="stage-meaning" data-testid="stage-meaning">
                  : {p.stage_description}
                  {p.a_h != null && <span class="muted"> (this patient's own a_h, {cm(p.a_h)}, replaces the stage's)</span>}
                </span>
              )}
            </dd>
          </div>
          <div><dt>Affected side</dt><dd>{p.affected_side}</dd></div>
          <div><dt>Date of birth</dt><dd>{p.date_of_birth ?? "—"}</dd></div>
          <div><dt>Diagnosis</dt><dd>{p.diagnosis || "—"}</dd></div>
          <div><dt>Notes</dt><dd>{p.notes || "—"}</dd></div>
          {p.archived && <div><dt>Status</dt><dd>archived</dd></div>}
        </dl>
        <div class="row">
          <button type="button" class="secondary" onClick={() => setEditing(!editing)} aria-expanded={editing}>
            {editing ? "Close the form" : "Edit the profile"}
          </button>
          <button type="button" class="secondary" onClick={archive}>
            {p.archived ? "Unarchive" : "Archive"}
          </button>
        </div>
        {editing && stages.value && <PatientForm stages={stages.value} patient={p} onSaved={(x) => saved(x, "Profile saved.")} />}
      </section>
      <AhControl key={p.id} patient={p} onSaved={saved} />
      <RecommendationCard patient={p} version={version} onApplied={saved} />
      <History patientId={p.id} version={version} stages={stages.value ?? []} />
      <Sessions patientId={p.id} />
    </main>
  );
}
