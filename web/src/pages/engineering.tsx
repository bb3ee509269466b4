// Engineers' pages: rigs with health, loop statistics, recent faults; one rig's raw live
// stream. No patient names or notes appear here (the API strips them for engineers too).
import { useEffect, useRef, useState } from "preact/hooks";
import { api, data, type Rig } from "../api";
import { emergencyStop, useRigs } from "../main";
import { ErrorBox, busyWords, fmtDate, useLoad } from "../ui";
import type { LivePayload } from "../live";

function health(r: Rig): [string, string][] {
  const h = r.health as Record<string, unknown>;
  return Object.entries(h)
    .filter(([, v]) => typeof v !== "object" || v === null)
    .map(([k, v]) => [label(k), typeof v === "number" ? (Number.isInteger(v) ? String(v) : v.toFixed(1)) : String(v || "—")]);
}

/** "period_mean_us" → "period mean (µs)". */
function label(key: string): string {
  const unit = key.endsWith("_us") ? " (µs)" : key.endsWith("_hz") ? " (Hz)" : "";
  return key.replace(/_(us|hz)$/, "").replace(/_/g, " ") + unit;
}

export function Engineering() {
  const rigs = useRigs();
  return (
    <main>
      <h1>Rigs</h1>
      <div class="table-wrap">
        <table class="list" data-testid="rig-table">
          <thead>
            <tr>
              <th>Rig</th>
              <th>Online</th>
              <th>State</th>
              <th>Last seen</th>
              <th>Loop</th>
              <th>Session</th>
            </tr>
          </thead>
          <tbody>
            {rigs.map((r) => {
              const h = r.health as Record<string, number | string>;
              return (
                <tr key={r.id}>
                  <td>
                    <a href={`/engineering/rigs/${encodeURIComponent(r.id)}`}>{r.id}</a>
                  </td>
                  <td>{r.online ? "online" : "offline"}</td>
                  <td>{r.state}</td>
                  <td>{fmtDate(r.last_seen)}</td>
                  <td>
                    {["overruns" in h ? `${h.overruns} overruns` : "", "jitter_p99_us" in h ? `p99 jitter ${Math.round(Number(h.jitter_p99_us))} µs` : ""].filter(Boolean).join(", ")}
                  </td>
                  <td data-testid={`rig-session-${r.id}`}>{r.session_id ? <span title={`session ${r.session_id}`}>{busyWords(r)}</span> : "—"}</td>
                </tr>
              );
            })}
          </tbody>
        </table>
        {!rigs.length && <p class="muted">No rig has been seen yet.</p>}
      </div>
    </main>
  );
}

export function RigPage({ rigId }: { rigId: string }) {
  const rig = useLoad(async () => data(await api.GET("/api/rigs/{rig_id}", { params: { path: { rig_id: rigId } } })), [rigId]);
  const rigs = useRigs();
  const r = rigs.find((x) => x.id === rigId) ?? rig.value;
  const sessions = useLoad(async () => data(await api.GET("/api/sessions", { params: { query: { limit: 50 } } })), [rigId]);
  const [lines, setLines] = useState<string[]>([]);
  const [msg, setMsg] = useState("");
  const sessionId = r?.session_id ?? "";
  const buf = useRef<string[]>([]);

  useEffect(() => {
    if (!sessionId) return;
    const es = new EventSource(`/api/sessions/${sessionId}/live`);
    es.onmessage = (ev) => {
      const p = JSON.parse(ev.data) as LivePayload;
      for (let i = 0; i < p.seq.length; i += 10) {
        buf.current.push(`${p.seq[i]}  t=${p.t[i].toFixed(3)} s  x=(${p.x[i][0].toFixed(4)}, ${p.x[i][1].toFixed(4)}) m  f_h=(${p.f_h[i][0].toFixed(2)}, ${p.f_h[i][1].toFixed(2)}) N  region=${p.region[i]} sector=${p.sector[i]}  k_p=${p.k_p[i].toFixed(1)} N/m  ${p.state}`);
      }
      if (buf.current.length > 200) buf.current.splice(0, buf.current.length - 200);
      setLines(buf.current.slice(-40));
    };
    return () => es.close();
  }, [sessionId]);

  // Stops and faults only: a normal completion is not one.
  // (A cancelled session never ran: a start the rig refused is not a stop.)
  const faults = (sessions.value ?? []).filter(
    (s) => s.rig_id === rigId && s.state !== "completed" && s.state !== "cancelled" && (s.reason || s.state === "aborted"),
  );
  if (rig.error && !r)
    return (
      <main>
        <h1>Rig {rigId}</h1>
        <ErrorBox error={rig.error} />
        <p>
          <a href="/engineering">All rigs</a>
        </p>
      </main>
    );
  return (
    <main>
      <h1>Rig {rigId}</h1>
      <ErrorBox error={rig.error} />
      {r && (
        <section class="card">
          <h2>Health and loop statistics</h2>
          <p>
            {r.online ? "online" : "offline"}, state <strong data-testid="rig-page-state">{r.state}</strong>, last seen {fmtDate(r.last_seen)}
          </p>
          <dl class="facts">
            {health(r).map(([k, v]) => (
              <div key={k}>
                <dt>{k}</dt>
                <dd>{v}</dd>
              </div>
            ))}
          </dl>
          <div class="row">
            <button class="estop" onClick={async () => setMsg((await emergencyStop(rigId)).text)}>
              Emergency stop {rigId}
            </button>
            <button
              class="secondary"
              disabled={!(r.state === "estop" || r.state === "stopped")}
              title="Only a rig latched in an emergency or safety stop can be reset"
              onClick={async () => {
                try {
                  const x = data(await api.POST("/api/rigs/{rig_id}/reset", { params: { path: { rig_id: rigId } } }));
                  setMsg(`reset: ${x.accepted ? "accepted" : "refused"}, state ${x.state} ${x.reason}`);
                } catch (e) {
                  setMsg((e as Error).message);
                }
              }}
            >
              Reset a latched stop
            </button>
          </div>
          {msg && <p role="status">{msg}</p>}
        </section>
      )}
      <section class="card">
        <h2>Recent stops and faults</h2>
        <ul class="plain">
          {faults.slice(0, 20).map((s) => (
            <li key={s.id}>
              {fmtDate(s.ended_at ?? s.created_at)} — session {s.id.slice(0, 8)}: {s.reason ? (s.reason.toLowerCase().startsWith(s.state) ? s.reason : `${s.state}: ${s.reason}`) : s.state}
            </li>
          ))}
        </ul>
        {!faults.length && <p class="muted">None recorded.</p>}
      </section>
      <section class="card">
        <h2>Live raw stream</h2>
        {sessionId ? <pre class="raw" data-testid="raw-stream">{lines.join("\n")}</pre> : <p class="muted">The rig is not running a session: no stream.</p>}
      </section>
    </main>
  );
}
