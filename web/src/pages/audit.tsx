// The audit trail: who changed what, when, old → new, why; readable by the roles
// GET /api/audit lets through (admins and therapists).
import { useMemo, useState } from "preact/hooks";
import { api, data, type Audit, type Patient, type Stage, type User } from "../api";
import { fieldName, valueText } from "../auditwords";
import { ErrorBox, Loading, Note, fmtDate, forbidden, useLoad } from "../ui";
import { NotAllowed } from "./notallowed";
import { USER_ROLES } from "./users";

/** Roles that may read the audit trail: server/audit/router.py's ``Therapist`` dependency
 * (therapists, and admins as for every role check). */
export const AUDIT_ROLES: readonly string[] = ["admin", "therapist"];

/** Rows fetched per "older" step (the API's limit; it has no offset or cursor). */
export const AUDIT_PAGE = 50;
const AUDIT_MAX = 5000;

/** The actions the server records (server/**: ``record(...)``), in words. */
export const ACTIONS: Record<string, string> = {
  parameter_changed: "changed a therapy parameter",
  patient_updated: "updated a patient",
  patient_created: "created a patient",
  patient_archived: "archived a patient",
  patient_unarchived: "brought back a patient",
  recommendation_dismissed: "dismissed the recommended a_h",
  recommendation_approved: "approved the recommended a_h",
  session_created: "created a session",
  session_started: "started a session",
  session_start_failed: "could not start a session",
  session_ended: "session ended",
  session_aborted: "session aborted",
  session_cancelled: "cancelled a session",
  session_resumed: "session resumed",
  session_reopened: "session reopened",
  session_incomplete: "session data incomplete",
  session_note_added: "added a session note",
  session_stopped: "stopped a session",
  emergency_stop: "pressed emergency stop",
  rig_reset: "reset a rig",
  login: "signed in",
  login_failed: "failed sign-in",
  logout: "signed out",
  password_changed: "changed their password",
  token_created: "created an API token",
  token_revoked: "revoked an API token",
  user_created: "created a user",
  user_updated: "changed a user",
};

const ENTITIES: [string, string][] = [
  ["", "anything"],
  ["patient", "patients"],
  ["session", "sessions"],
  ["user", "users"],
  ["rig", "rigs"],
  ["api_token", "API tokens"],
];

export const actionWords = (action: string): string => ACTIONS[action] ?? action.replace(/_/g, " ");

type Lookups = {
  patients: Map<string, Patient>;
  stages: Map<number, Stage>;
  users: Map<string, User>;
  usersById: Map<string, User>;
};

function Changes({ row, stages }: { row: Audit; stages: Map<number, Stage> }) {
  const old = row.old ?? {};
  const neu = row.new ?? {};
  const keys = [...new Set([...Object.keys(old), ...Object.keys(neu)])];
  if (!keys.length) return <span class="muted">—</span>;
  return (
    <ul class="plain changes">
      {keys.map((k) => (
        <li key={k} data-testid={`change-${k}`}>
          <strong>{fieldName(k)}</strong>:{" "}
          {k in old ? (
            <>
              <span class="old">{valueText(k, old[k], stages)}</span> → <span class="new">{valueText(k, neu[k], stages)}</span>
            </>
          ) : (
            <span class="new">{valueText(k, neu[k], stages)}</span>
          )}
        </li>
      ))}
    </ul>
  );
}

function What({ row, look }: { row: Audit; look: Lookups }) {
  if (row.entity === "patient") {
    const p = look.patients.get(row.entity_id);
    return p ? (
      <a href={`/patients/${p.id}`}>
        {p.code} <span class="muted">{p.name}</span>
      </a>
    ) : (
      <span>patient #{row.entity_id}</span>
    );
  }
  if (row.entity === "session")
    return (
      <a href={`/sessions/${row.entity_id}`} title={`session ${row.entity_id}`}>
        session {row.entity_id.slice(0, 8)}
      </a>
    );
  if (row.entity === "user") {
    const u = look.usersById.get(row.entity_id);
    return <span>user {u ? u.username : `#${row.entity_id}`}</span>;
  }
  if (!row.entity) return <span class="muted">—</span>;
  return (
    <span>
      {row.entity.replace(/_/g, " ")} {row.entity_id}
    </span>
  );
}

export function AuditPage({ me }: { me: User }) {
  const allowed = AUDIT_ROLES.includes(me.role);
  const [entity, setEntity] = useState("");
  const [patient, setPatient] = useState("");
  const [action, setAction] = useState("");
  const [who, setWho] = useState("");
  const [limit, setLimit] = useState(AUDIT_PAGE);
  const entityId = entity === "patient" ? patient : "";

  const rows = useLoad(async () => {
    if (!allowed) return [] as Audit[];
    const query = { limit, ...(entity && { entity }), ...(entityId && { entity_id: entityId }), ...(action && { action }) };
    return data(await api.GET("/api/audit", { params: { query } }));
  }, [allowed, entity, entityId, action, limit]);
  const patients = useLoad(async () => {
    if (!allowed) return [] as Patient[];
    const [active, archived] = await Promise.all([
      api.GET("/api/patients", { params: { query: { archived: false } } }).then(data),
      api.GET("/api/patients", { params: { query: { archived: true } } }).then(data),
    ]);
    return [...active, ...archived];
  }, [allowed]);
  const stages = useLoad(async () => (allowed ? data(await api.GET("/api/stages")) : []), [allowed]);
  // Roles come from the users list, which only admins may read (the audit rows hold names only).
  const users = useLoad(async () => (USER_ROLES.includes(me.role) ? data(await api.GET("/api/users")) : null), [me.role]);

  const look: Lookups = useMemo(
    () => ({
      patients: new Map((patients.value ?? []).map((p) => [String(p.id), p])),
      stages: new Map((stages.value ?? []).map((s) => [s.id, s])),
      users: new Map((users.value ?? []).map((u) => [u.username, u])),
      usersById: new Map((users.value ?? []).map((u) => [String(u.id), u])),
    }),
    [patients.value, stages.value, users.value],
  );

  if (!allowed) return <NotAllowed what="The audit trail holds patient data." role={me.role} />;
  if (forbidden(rows.error)) return <NotAllowed what="The server refused to show the audit trail." role={me.role} />;

  const loaded = rows.value ?? [];
  const needle = who.trim().toLowerCase();
  const shown = needle ? loaded.filter((r) => (r.username || "system").toLowerCase().includes(needle)) : loaded;
  const more = loaded.length >= limit && limit < AUDIT_MAX;
  const reset = (f: () => void) => {
    f();
    setLimit(AUDIT_PAGE);
  };
  const sortedPatients = (patients.value ?? []).slice().sort((a, b) => a.code.localeCompare(b.code));

  return (
    <main>
      <h1>Audit trail</h1>
      <p class="lead">Who changed what and when, the old and new values, and the reason given. Newest first; entries are never edited.</p>
      <form class="filters audit-filters" data-testid="audit-filters" onSubmit={(e) => e.preventDefault()}>
        <label>
          Concerning
          <select aria-label="Concerning" value={entity} onChange={(e) => {
              const value = e.currentTarget.value;
              reset(() => {
                setEntity(value);
                setPatient("");
              });
            }}>
            {ENTITIES.map(([v, w]) => (
              <option key={v} value={v}>
                {w}
              </option>
            ))}
          </select>
        </label>
        {entity === "patient" && (
          <label>
            Patient
            <select aria-label="Patient" value={patient} onChange={(e) => reset(() => setPatient(e.currentTarget.value))}>
              <option value="">every patient</option>
              {sortedPatients.map((p) => (
                <option key={p.id} value={String(p.id)}>
                  {p.code} {p.name}
                  {p.archived ? " (archived)" : ""}
                </option>
              ))}
            </select>
          </label>
        )}
        <label>
          Action
          <select aria-label="Action" value={action} onChange={(e) => reset(() => setAction(e.currentTarget.value))}>
            <option value="">every action</option>
            {Object.entries(ACTIONS).map(([v, w]) => (
              <option key={v} value={v}>
                {w}
              </option>
            ))}
          </select>
        </label>
        <label>
          User
          <input type="search" aria-label="User" value={who} placeholder="username" onInput={(e) => setWho(e.currentTarget.value)} />
        </label>
      </form>
      {needle && (
        <Note>
          The server cannot filter by user: this searches the {loaded.length} entries loaded. Use “Show older entries” to search further back.
        </Note>
      )}
      <ErrorBox error={rows.error} />
      {rows.loading && !rows.value ? (
        <Loading what="the audit trail" />
      ) : (
        <div class="table-wrap">
          <table class="list audit" data-testid="audit-table">
            <thead>
              <tr>
                <th>When</th>
                <th>Who</th>
                <th>Action</th>
                <th>What</th>
                <th>Old → new</th>
                <th>Reason</th>
              </tr>
            </thead>
            <tbody>
              {shown.map((r) => {
                const u = look.users.get(r.username);
                return (
                  <tr key={r.id} data-testid="audit-row" data-action={r.action}>
                    <td class="num" title={r.at}>
                      {fmtDate(r.at)}
                    </td>
                    <td data-testid="audit-who">
                      {r.username ? (
                        <>
                          {r.username} <span class="muted">({u ? u.role : users.value === null ? "role not shown" : "former user"})</span>
                        </>
                      ) : (
                        <span class="muted">system</span>
                      )}
                    </td>
                    <td>{actionWords(r.action)}</td>
                    <td>
                      <What row={r} look={look} />
                    </td>
                    <td>
                      <Changes row={r} stages={look.stages} />
                    </td>
                    <td data-testid="audit-reason">{r.reason || <span class="muted">—</span>}</td>
                  </tr>
                );
              })}
              {!shown.length && (
                <tr>
                  <td colSpan={6} class="muted" data-testid="audit-empty">
                    No entries match these filters.
                  </td>
                </tr>
              )}
            </tbody>
          </table>
        </div>
      )}
      <p class="row">
        <span class="muted" data-testid="audit-count">
          {shown.length} {shown.length === 1 ? "entry" : "entries"} shown
          {needle ? ` of ${loaded.length} loaded` : ""}
        </span>
        {more && (
          <button type="button" class="secondary" data-testid="audit-older" disabled={rows.loading} onClick={() => setLimit((n) => Math.min(AUDIT_MAX, n + AUDIT_PAGE))}>
            {rows.loading ? "Loading…" : "Show older entries"}
          </button>
        )}
        {!more && loaded.length > 0 && !rows.loading && <span class="muted">— nothing older matches</span>}
      </p>
    </main>
  );
}
