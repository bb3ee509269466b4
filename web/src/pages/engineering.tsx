// Engineers' pages: rigs with health, loop statistics, recent faults; one rig's raw live
// stream. No patient names or notes appear here (the API strips them for engineers too).
import { useEffect, useRef, useState } from "preact/hooks";
import { api, data, type Rig } from "../api";
import { emergencyStop, useRigs } from "../rigs";
import { ErrorBox, busyWords, fmtDate, useLoad } from "../ui";
import type { LivePayload } from "../live";

/** An event kind of a rig's stop in words. */
const STOP_WORDS: Record<string, string> = { safety_stop: "safety stop", emergency_stop: "emergency stop", fault: "fault" };

/** Whether the rig's loop statistics hold a measurement: a status sent before the loop has
 * timed two ticks carries zeros, which are no jitter of 0 µs. */
export function measured(r: Rig): boolean {
  const h = r.health as Record<string, unknown>;
  return Number(h.period_mean_us ?? 0) > 0;
}

/** Timing keys that are no figure until the loop has measured. */
const TIMING = /^(period_mean|jitter_|work_)/;

function health(r: Rig): [string, string][] {
  const h = r.health as Record<string, unknown>;
  const known = measured(r);
  return Object.entries(h)
    .filter(([, v]) => typeof v !== "object" || v === null)
    .map(([k, v]) => [label(k), !known && TIMING.test(k) ? "not measured yet" : typeof v === "number" ? (Number.isInteger(v) ? String(v) : v.toFixed(1)) : String(v || "—")]);
}

/** The rigs table's loop cell: overruns and the p99 jitter, or that it is not measured. */
function loopWords(r: Rig): string {
  const h = r.health as Record<string, number | string>;
  const jitter = "jitter_p99_us" in h ? (measured(r) ? `p99 jitter ${Math.round(Number(h.jitter_p99_us))} µs` : "jitter not measured yet") : "";
  return ["overruns" in h ? `${h.overruns} overruns` : "", jitter].filter(Boolean).join(", ");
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
              return (
                <tr key={r.id}>
                  <td style={{ whiteSpace: "nowrap" }}>
                    <a href={`/engineering/rigs/${encodeURIComponent(r.id)}`}>{r.id}</a>
                  </td>
                  <td>{r.online ? "online" : "offline"}</td>
                  <td>{r.state}</td>
                  <td>{fmtDate(r.last_seen)}</td>
                  <td data-testid={`rig-loop-${r.id}`}>{loopWords(r)}</td>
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

  // What the rig reported (its stops and every fault, its watchdogs' too, with a session or
  // not: what /metrics counts), and the sessions the server ended (aborted) with no such
  // report of theirs; newest first. A normal completion or a cancelled start is not a stop.
  const stops = useLoad(async () => data(await api.GET("/api/rigs/{rig_id}/stops", { params: { path: { rig_id: rigId }, query: { limit: 20 } } })), [rigId, r?.state]);
  const reported = new Set((stops.value ?? []).map((e) => e.session_id).filter(Boolean));
  const faults: { at: string; text: string; key: string }[] = [
    ...(stops.value ?? []).map((e, i) => ({ at: e.at, key: `e${i}`, text: `${STOP_WORDS[e.kind] ?? e.kind}: ${e.detail || "no detail"}${e.session_id ? ` (session ${e.session_id.slice(0, 8)})` : " (no session running)"}` })),
    ...(sessions.value ?? [])
      .filter((s) => s.rig_id === rigId && s.state === "aborted" && !reported.has(s.id))
      .map((s) => ({ at: s.ended_at ?? s.created_at, key: s.id, text: `session ${s.id.slice(0, 8)} aborted${s.reason && s.reason !== "aborted" ? `: ${s.reason}` : ""}` })),
  ].sort((a, b) => b.at.localeCompare(a.at));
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
            <button type="button" class="estop" onClick={async () => setMsg((await emergencyStop(rigId)).text)}>
              Emergency stop {rigId}
            </button>
            <button type="button"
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
        <ErrorBox error={stops.error} />
        <ul class="plain" data-testid="rig-stops">
          {faults.slice(0, 20).map((f) => (
            <li key={f.key}>
              {fmtDate(f.at)} — {f.text}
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
