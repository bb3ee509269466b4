// The patient list: search, sort, create. Last session and the trend of the main metric
// (share of time in the free band, H-DR) come from the sessions list.
import { useMemo, useState } from "preact/hooks";
import { ApiError, api, data, type Patient, type Session, type Stage } from "../api";
import { useRigs } from "../rigs";
import { navigate } from "../router";
import { cm } from "../regions";
import { ErrorBox, Loading, PATIENT_ROLES, fmtDate, inView, roleHint, useLoad } from "../ui";

type Key = "code" | "name" | "stage" | "a_h" | "last" | "trend";
type Row = { p: Patient; last: Session | undefined; trend: number | null; recent: number[] };

/** Share of time in H-DR of a session, 0..1, or null when the session does not count: the
 * server says which count (`counts_in_progress`, the a_h recommendation's own rule). */
export function freeShare(s: Session): number | null {
  if (!s.counts_in_progress) return null;
  const m = s.metrics as Record<string, unknown> | null;
  const tf = m?.time_fraction as Record<string, number> | undefined;
  return tf && typeof tf["H-DR"] === "number" ? tf["H-DR"] : null;
}

export function trendOf(values: number[]): number | null {
  if (values.length < 2) return null;
  const last = values[values.length - 1];
  const before = values.slice(-4, -1);
  return last - before.reduce((a, b) => a + b, 0) / before.length;
}

function Trend({ row }: { row: Row }) {
  if (row.trend === null) return <span class="muted">{row.recent.length ? "one session" : "—"}</span>;
  const t = row.trend * 100;
  const arrow = t > 2 ? "▲" : t < -2 ? "▼" : "▶";
  const word = t > 2 ? "more time free" : t < -2 ? "less time free" : "steady";
  return (
    <span class={t > 2 ? "up" : t < -2 ? "down" : ""} title="time in the free band (H-DR), last session against the three before">
      {arrow} {t > 0 ? "+" : ""}
      {t.toFixed(0)} pts <span class="muted">{word}</span>
    </span>
  );
}

const loadPatients = async (archived: boolean) => data(await api.GET("/api/patients", { params: { query: { archived } } }));
/** Started when the bundle loads on /patients, beside the sign-in check, so the list paints
 * sooner; only when the last user on this browser may read patients (an engineer's browser
 * never asks: the shell shows it a message instead of this page). */
const hint = roleHint();
let early: Promise<Patient[]> | null = location.pathname === "/patients" && hint !== null && PATIENT_ROLES.includes(hint) ? loadPatients(false) : null;
early?.catch(() => {
  early = null;
});

export function PatientList() {
  const [q, setQ] = useState("");
  const [archived, setArchived] = useState(false);
  const [sort, setSort] = useState<{ key: Key; dir: 1 | -1 }>({ key: "code", dir: 1 });
  const [creating, setCreating] = useState(false);
  const patients = useLoad(() => {
    const first = !archived && early;
    early = null;
    return first || loadPatients(archived);
  }, [archived]);
  // A rig's state changing (start, stop, emergency stop) reloads the sessions: "(running now)"
  // never outlives the session.
  const rigKey = useRigs().map((r) => `${r.id}:${r.state}`).join(",");
  const sessions = useLoad(async () => data(await api.GET("/api/sessions", { params: { query: { limit: 1000 } } })), [rigKey]);
  const stages = useLoad(async () => data(await api.GET("/api/stages")), []);

  const rows: Row[] = useMemo(() => {
    const bySession = new Map<number, Session[]>();
    for (const s of sessions.value ?? []) {
      const list = bySession.get(s.patient_id) ?? [];
      list.push(s);
      bySession.set(s.patient_id, list);
    }
    const needle = q.trim().toLowerCase();
    return (patients.value ?? [])
      .filter((p) => !needle || p.code.toLowerCase().includes(needle) || p.name.toLowerCase().includes(needle))
      .map((p) => {
        // Not the cancelled ones: prepared and cancelled, or refused by the rig, they never ran.
        const list = (bySession.get(p.id) ?? []).filter((s) => s.state !== "cancelled").sort((a, b) => a.created_at.localeCompare(b.created_at));
        const recent = list.map(freeShare).filter((v): v is number => v !== null);
        return { p, last: list[list.length - 1], trend: trendOf(recent), recent };
      });
  }, [patients.value, sessions.value, q]);

  const sorted = useMemo(() => {
    const val = (r: Row): string | number => {
      switch (sort.key) {
        case "code":
          return r.p.code;
        case "name":
          return r.p.name.toLowerCase();
        case "stage":
          return r.p.stage_code;
        case "a_h":
          return r.p.effective.radii.a_h;
        case "last":
          return r.last?.created_at ?? "";
        case "trend":
          return r.trend ?? -9;
      }
    };
    return rows.slice().sort((a, b) => {
      const x = val(a);
      const y = val(b);
      return (x < y ? -1 : x > y ? 1 : 0) * sort.dir;
    });
  }, [rows, sort]);

  const header = (key: Key, label: string) => (
    <th aria-sort={sort.key === key ? (sort.dir === 1 ? "ascending" : "descending") : "none"}>
      <button type="button" class="sort" onClick={() => setSort({ key, dir: sort.key === key ? (-sort.dir as 1 | -1) : 1 })}>
        {label} {sort.key === key ? (sort.dir === 1 ? "↑" : "↓") : ""}
      </button>
    </th>
  );

  return (
    <main>
      <div class="title-row">
        <h1>Patients</h1>
        <button type="button" onClick={() => setCreating(!creating)} aria-expanded={creating} data-testid="new-patient">
          {creating ? "Close the form" : "New patient"}
        </button>
      </div>
      {creating && stages.value && <PatientForm stages={stages.value} onSaved={(p) => navigate(`/patients/${p.id}`)} />}
      <div class="filters">
        <label>
          Search
          <input type="search" placeholder="code or name" value={q} onInput={(e) => setQ(e.currentTarget.value)} data-testid="patient-search" />
        </label>
        <label class="inline">
          <input type="checkbox" checked={archived} onChange={(e) => setArchived(e.currentTarget.checked)} /> show archived patients
        </label>
      </div>
      <ErrorBox error={patients.error} />
      <ErrorBox error={sessions.error} />
      {patients.loading && !patients.value ? (
        <Loading what="patients" />
      ) : (
        <div class="table-wrap">
          <table class="list" data-testid="patient-table">
            <thead>
              <tr>
                {header("code", "Code")}
                {header("name", "Name")}
                {header("stage", "Stage")}
                {header("a_h", "Free band a_h")}
                {header("last", "Last session")}
                {header("trend", "Trend (time free)")}
              </tr>
            </thead>
            <tbody>
              {sorted.map((r) => (
                <tr key={r.p.id}>
                  <td>
                    <a href={`/patients/${r.p.id}`}>{r.p.code}</a>
                  </td>
                  <td>
                    <a href={`/patients/${r.p.id}`}>{r.p.name}</a>
                  </td>
                  <td>
                    {r.p.stage_code} <span class="muted">{r.p.stage_name}</span>
                  </td>
                  <td class="num">{cm(r.p.effective.radii.a_h)}</td>
                  <td>{r.last ? <a href={r.last.state === "running" || r.last.state === "created" ? `/sessions/${r.last.id}/live` : `/sessions/${r.last.id}`}>
                        {fmtDate(r.last.created_at)}
                        {r.last.state === "running" ? " (running now)" : ""}
                      </a> : <span class="muted">none yet</span>}</td>
                  <td>
                    <Trend row={r} />
                  </td>
                </tr>
              ))}
            </tbody>
          </table>
          {!sorted.length && <p class="muted">No patient matches.</p>}
        </div>
      )}
    </main>
  );
}

/** What a patient code may hold (server/patients/schemas.py ``CODE_PATTERN``). */
const CODE_RE = /^[A-Za-z0-9_-]+$/;
/** The fields the patient form shows a problem under. */
const FORM_FIELDS = ["code", "name", "date_of_birth", "diagnosis", "notes"];

/** Create (no `patient`) or edit a patient's profile. The name must not be blank. */
export function PatientForm({ stages, patient, onSaved }: { stages: Stage[]; patient?: Patient; onSaved: (p: Patient) => void }) {
  const [code, setCode] = useState(patient?.code ?? "");
  const [name, setName] = useState(patient?.name ?? "");
  const [stageId, setStageId] = useState(patient?.stage_id ?? stages[0]?.id ?? 1);
  const [side, setSide] = useState<"left" | "right" | "both">((patient?.affected_side as "left") ?? "left");
  const [dob, setDob] = useState(patient?.date_of_birth ?? "");
  const [diagnosis, setDiagnosis] = useState(patient?.diagnosis ?? "");
  const [notes, setNotes] = useState(patient?.notes ?? "");
  const [reason, setReason] = useState("");
  const [error, setError] = useState<unknown>(null);
  const [busy, setBusy] = useState(false);

  // Each field's problem, under the field: the page's own checks first, then the server's
  // words for what it refused (the browser's own messages are off: noValidate).
  const [problems, setProblems] = useState<Record<string, string>>({});
  const submit = async (e: Event) => {
    e.preventDefault();
    const own: Record<string, string> = {};
    if (!code.trim()) own.code = "The code is required.";
    else if (!CODE_RE.test(code.trim())) own.code = "The code may hold only letters, digits, '-' and '_' (no spaces).";
    if (!name.trim()) own.name = "The name is required and cannot be blank.";
    setProblems(own);
    if (Object.keys(own).length) return setError(null);
    setBusy(true);
    setError(null);
    try {
      const body = { code: code.trim(), name: name.trim(), stage_id: stageId, affected_side: side, date_of_birth: dob || null, diagnosis, notes };
      const saved = patient
        ? data(await api.PATCH("/api/patients/{patient_id}", { params: { path: { patient_id: patient.id } }, body: { ...body, reason: reason || "profile edited" } }))
        : data(await api.POST("/api/patients", { body }));
      onSaved(saved);
    } catch (err) {
      const fields = err instanceof ApiError ? err.fields : {};
      setProblems(fields);
      // A refusal that names a field shown here is said under it; anything else up here.
      setError(Object.keys(fields).some((f) => FORM_FIELDS.includes(f)) ? null : err);
    } finally {
      setBusy(false);
    }
  };

  const invalid = (field: string) => (problems[field] ? { "aria-invalid": true, "aria-describedby": `patient-problem-${field}` } : {});
  const problem = (field: string) =>
    problems[field] ? (
      <span class="error field-error" role="alert" id={`patient-problem-${field}`} data-testid={`patient-problem-${field}`} ref={inView}>
        {problems[field]}
      </span>
    ) : null;

  return (
    <form class="card form-grid" onSubmit={submit} noValidate aria-label={patient ? "Edit the profile" : "New patient"} data-testid="patient-form">
      <label>
        Code
        <input name="code" required maxLength={32} value={code} onInput={(e) => setCode(e.currentTarget.value)} {...invalid("code")} />
        {problem("code")}
      </label>
      <label>
        Name
        <input name="name" required maxLength={200} value={name} onInput={(e) => setName(e.currentTarget.value)} {...invalid("name")} />
        {problem("name")}
      </label>
      <label class="wide">
        Recovery stage
        <select name="stage" value={stageId} onChange={(e) => setStageId(Number(e.currentTarget.value))}>
          {stages.map((s) => (
            <option key={s.id} value={s.id}>
              {s.code} — {s.name} (free band {cm(s.radii.a_h)})
            </option>
          ))}
        </select>
      </label>
      <label>
        Affected side
        <select name="side" value={side} onChange={(e) => setSide(e.currentTarget.value as "left")}>
          <option value="left">left</option>
          <option value="right">right</option>
          <option value="both">both</option>
        </select>
      </label>
      <label>
        Date of birth
        <input name="dob" type="date" value={dob ?? ""} onInput={(e) => setDob(e.currentTarget.value)} {...invalid("date_of_birth")} />
        {problem("date_of_birth")}
      </label>
      <label>
        Diagnosis
        <input name="diagnosis" maxLength={500} value={diagnosis} onInput={(e) => setDiagnosis(e.currentTarget.value)} {...invalid("diagnosis")} />
        {problem("diagnosis")}
      </label>
      <label class="wide">
        Notes
        <textarea name="notes" rows={3} value={notes} onInput={(e) => setNotes(e.currentTarget.value)} {...invalid("notes")} />
        {problem("notes")}
      </label>
      {patient && (
        <label class="wide">
          Reason for the change (kept in the audit trail)
          <input name="reason" value={reason} onInput={(e) => setReason(e.currentTarget.value)} />
        </label>
      )}
      <ErrorBox error={error} />
      <div class="wide">
        <button type="submit" disabled={busy}>
          {patient ? "Save the profile" : "Create the patient"}
        </button>
      </div>
    </form>
  );
}
