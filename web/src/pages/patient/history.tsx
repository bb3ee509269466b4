// A patient's audited history of parameter changes and their sessions.
import { api, data } from "../../api";
import { cm } from "../../regions";
import { ErrorBox, Loading, fmtDate, useLoad } from "../../ui";
import { ENDED, Exports } from "../insight";

export function History({ patientId, version, stages }: { patientId: number; version: number; stages: { id: number; code: string; name: string }[] }) {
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

export function Sessions({ patientId }: { patientId: number }) {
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
