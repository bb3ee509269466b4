// The live session: current region large and coloured, live charts from the stream, a_h
// adjustment (pending → accepted or refused with the rig's reason), Stop, the 3D view.
import { useEffect, useMemo, useRef, useState } from "preact/hooks";
import uPlotLib from "uplot";
import type uPlot from "uplot";
import { ApiError, api, data, type Regions, type SessionDetail } from "../api";
import { AhSlider } from "../ahslider";
import { Chart } from "../chart";
import { Ring, type LivePayload } from "../live";
import { bindEstopKey, stopCause, useRigs } from "../rigs";
import { A_H_MAX_CM, REGION_BANDS, REGION_COLOURS, REGION_MEANING, REGION_NAMES, cm, parseAhCm, regionColour, regionName } from "../regions";
import { ErrorBox, Loading, inView, useLoad } from "../ui";
import { PatientScreen } from "../display/pairing";

const WINDOW = 1500; // samples kept for the charts (30 s at the stream's 50 Hz)
const FPS = 30;
/** How long (ms) the page holds the state the server answered to Stop against stream
 * batches that still say "running" (sent before the rig stopped). */
const HOLD_MS = 10_000;

type Adjust = { state: "idle" | "pending" | "accepted" | "refused"; text: string };

const VIEWER_PREF = "rehab.viewer";
// Two placeholder x values (no y): uPlot then sizes its axes at once. Empty columns left
// the axes unmeasured and the first scroll threw "object null is not iterable".
const EMPTY2: uPlot.AlignedData = [[0, 20], [null, null]];
const EMPTY3: uPlot.AlignedData = [[0, 20], [0, 0], [null, null]];
const EMPTY_BARS: uPlot.AlignedData = [[0, 1, 2, 3], [0, 0, 0, 0]];

/** The 3D view (VIEWER's page, same origin), with a switch for slow tablets. It starts
 * hidden unless the user last chose to show it; with `startHidden` (the live page, which holds
 * Stop) it always starts hidden: software WebGL on a weak tablet can starve the page. */
export function ViewerFrame({ src, title, startHidden = false }: { src: string; title: string; startHidden?: boolean }) {
  const [available, setAvailable] = useState<boolean | null>(null);
  const [shown, setShown] = useState(() => !startHidden && localStorage.getItem(VIEWER_PREF) === "on");
  // The view's page says when this device draws it in software (server/viewer/router.py
  // SOFTWARE_WEBGL_NOTE takes viser's notification off the scene): said once, here, small.
  const frame = useRef<HTMLIFrameElement>(null);
  const [software, setSoftware] = useState(false);
  useEffect(() => {
    const heard = (e: MessageEvent) => {
      const said = e.data as { rehab?: string } | null;
      if (e.origin === location.origin && e.source === frame.current?.contentWindow && said?.rehab === "viewer-software-webgl") setSoftware(true);
    };
    window.addEventListener("message", heard);
    return () => window.removeEventListener("message", heard);
  }, []);
  useEffect(() => {
    if (!shown) return;
    fetch(src, { method: "GET", credentials: "same-origin" })
      .then((r) => setAvailable(r.ok))
      .catch(() => setAvailable(false));
  }, [src, shown]);
  // Paused while out of sight: the frame is unmounted when its slot leaves the viewport or
  // the tab is hidden (its WebSocket closes, viser's client stops drawing; the page shares
  // this page's main thread, being same-origin), and mounted again when it comes back
  // (viser's client reconnects and gets the whole scene). See docs/viewer.md.
  const slot = useRef<HTMLDivElement>(null);
  const [inSight, setInSight] = useState(false);
  const [tabShown, setTabShown] = useState(() => document.visibilityState === "visible");
  useEffect(() => {
    const seen = () => setTabShown(document.visibilityState === "visible");
    document.addEventListener("visibilitychange", seen);
    return () => document.removeEventListener("visibilitychange", seen);
  }, []);
  useEffect(() => {
    const el = slot.current;
    if (!el) return;
    const watch = new IntersectionObserver((entries) => {
      for (const e of entries) setInSight(e.isIntersecting);
    });
    watch.observe(el);
    return () => watch.disconnect();
  }, [shown, available]);
  const live = inSight && tabShown;
  const toggle = () => {
    localStorage.setItem(VIEWER_PREF, shown ? "off" : "on");
    setShown(!shown);
  };
  const button = (
    <button type="button" class="secondary" onClick={toggle} data-testid="viewer-toggle">
      {shown ? "Hide the 3D view" : "Show the 3D view"}
    </button>
  );
  if (!shown) return <div class="row"><span class="muted" data-testid="viewer-hidden">The 3D view is hidden (it is heavy for a slow tablet).</span>{button}</div>;
  if (available === null) return <p class="muted">Looking for the 3D view…</p>;
  if (!available) return <p class="placeholder" data-testid="viewer-placeholder">The 3D view is not available on this server.</p>;
  return (
    <div>
      <div ref={slot} class="viewer-slot">
        {live ? (
          <iframe
            ref={frame}
            class="viewer"
            src={src}
            title={title}
            data-testid="viewer-frame"
            onLoad={(e) => {
              const win = e.currentTarget.contentWindow; // same origin: the page's Alt+E works in the view too
              if (win) bindEstopKey(win);
            }}
          />
        ) : (
          <div class="viewer viewer-paused muted" data-testid="viewer-paused">
            3D view paused while out of sight
          </div>
        )}
      </div>
      {software && (
        <p class="muted viewer-note" data-testid="viewer-software">
          This device draws the 3D view in software (no graphics acceleration): it may be slow. Hide it if the page lags.
        </p>
      )}
      {button}
    </div>
  );
}

export function LiveSession({ sessionId }: { sessionId: string }) {
  const session = useLoad(async () => data(await api.GET("/api/sessions/{session_id}", { params: { path: { session_id: sessionId } } })) as SessionDetail, [sessionId]);
  const s = session.value;
  if (session.error) return <main><ErrorBox error={session.error} /></main>;
  if (!s) return <main><Loading what="the session" /></main>;
  return <Live session={s} />;
}

function Live({ session }: { session: SessionDetail }) {
  const ring = useMemo(() => new Ring(WINDOW), []);
  const [rigState, setRigState] = useState(session.state === "running" ? "waiting for the rig…" : session.state);
  const [connection, setConnection] = useState<"connecting" | "live" | "lost" | "ended">("connecting");
  const [, setFrame] = useState(0);
  const [regions, setRegions] = useState<Regions | null>(null);
  const params = session.params as Record<string, number | string>;
  const [aH, setAH] = useState(Number(params.a_h));
  const [targetText, setTargetText] = useState((Math.round(Number(params.a_h) * 1000) / 10).toFixed(1));
  const target = parseAhCm(targetText);
  // What is shown on the button, sent and reported: the entry rounded to 0.1 cm, as on the
  // patient's page (cm; the value sent is this in m).
  const targetCm = target.tenths ?? 0;
  const targetM = Math.round(targetCm * 10) / 1000;
  const rounded = target.tenths !== null && target.value !== target.tenths;
  const [reason, setReason] = useState("");
  const [adjust, setAdjust] = useState<Adjust>({ state: "idle", text: "" });
  const [stopResult, setStopResult] = useState("");
  const [error, setError] = useState<unknown>(null);
  const plots = useRef<uPlot[]>([]);
  const bufs = useMemo(() => ({ t: new Float64Array(WINDOW), e: new Float64Array(WINDOW), fh: new Float64Array(WINDOW), fa: new Float64Array(WINDOW) }), []);
  const dirty = useRef(false);
  const t0 = useRef<number | null>(null);
  // The state the server answered to Stop, held until the rig's own stream confirms a state
  // other than "running": batches already on their way still say "running" for a moment.
  // At most HOLD_MS: a rig that still says "running" after that is believed.
  const held = useRef<{ state: string; until: number } | null>(null);
  const rig = useRigs().find((r) => r.id === session.rig_id);

  useEffect(() => {
    (async () => {
      try {
        const q = { a_h: aH, a: Number(params.a), p: Number(params.p), h_t: Number(params.h_t), k1: Number(params.k1), a_r_reading: params.a_r_reading as "paper" };
        setRegions(data(await api.GET("/api/regions", { params: { query: q } })));
      } catch (e) {
        setError(e);
      }
    })();
  }, [aH]);

  useEffect(() => {
    const es = new EventSource(`/api/sessions/${session.id}/live`);
    es.onopen = () => setConnection("live");
    es.onmessage = (ev) => {
      const p = JSON.parse(ev.data) as LivePayload;
      if (!Array.isArray(p.seq) || !Array.isArray(p.t)) return;
      if (t0.current === null && p.t.length) {
        // Session time: the rig's clock less its value at the session's start (the first
        // sample, or, when the page opens late, the newest sample of the back-filled
        // history less the time since the start's wall time).
        const late = session.started_at ? Math.max(0, (Date.now() - Date.parse(session.started_at)) / 1000) : 0;
        t0.current = Number.isFinite(late) && late > 2 ? p.t[p.t.length - 1] - late : p.t[0];
      }
      ring.push(p, t0.current ?? 0);
      if (held.current !== null && p.state === "running" && performance.now() < held.current.until) setRigState(held.current.state);
      else {
        held.current = null;
        setRigState(p.state);
      }
      dirty.current = true;
      setConnection("live");
    };
    es.addEventListener("end", (ev) => {
      const d = JSON.parse((ev as MessageEvent).data) as { state: string };
      setRigState(d.state);
      setConnection("ended");
      es.close();
    });
    es.onerror = () => {
      if (es.readyState === EventSource.CLOSED) return;
      setConnection((c) => (c === "ended" ? c : "lost"));
    };
    let raf = 0;
    let last = 0;
    let arrivedAt = 0;
    let arrivedT = 0;
    const span = 20; // s of history on screen
    const draw = (now: number) => {
      raf = requestAnimationFrame(draw);
      if (!ring.size || now - last < 1000 / FPS - 2) return;
      last = now;
      const [p0, p1, p2] = plots.current;
      if (dirty.current) {
        dirty.current = false;
        const n = ring.size;
        const t = ring.ordered(ring.t, bufs.t).subarray(0, n);
        const e = ring.ordered(ring.err, bufs.e).subarray(0, n);
        const fh = ring.ordered(ring.fh, bufs.fh).subarray(0, n);
        const fa = ring.ordered(ring.fa, bufs.fa).subarray(0, n);
        p0?.setData([t as unknown as number[], e as unknown as number[]], false);
        p1?.setData([t as unknown as number[], fh as unknown as number[], fa as unknown as number[]], false);
        const total = ring.counts.reduce((a, b) => a + b, 0) || 1;
        p2?.setData([[0, 1, 2, 3], ring.counts.map((c) => (100 * c) / total)]);
        const redraws = window as unknown as { __rehabRedraws?: number };
        redraws.__rehabRedraws = (redraws.__rehabRedraws ?? 0) + 1;
        arrivedAt = now;
        arrivedT = t[n - 1];
        const probe = window as unknown as { __rehabLiveT?: number[]; __rehabLiveCounts?: number[] };
        probe.__rehabLiveT = [t[0], t[n - 1]];
        probe.__rehabLiveCounts = ring.counts.slice();
        setFrame((f) => (f + 1) % 1_000_000);
      }
      // Scroll smoothly between the stream's 20 Hz batches: the window follows the rig's
      // clock extrapolated by at most 0.2 s, so every frame moves.
      const head = arrivedT + Math.min(0.2, (now - arrivedAt) / 1000);
      for (const u of [p0, p1]) {
        if (!u) continue;
        u.batch(() => {
          // Session time never shows negative: the first 20 s fill 0…20 s.
          u.setScale("x", { min: Math.max(0, head - span), max: Math.max(span, head) });
          if (u === p1) {
            let peak = 1;
            for (let i = 0; i < ring.size; i++) peak = Math.max(peak, bufs.fh[i], Number.isFinite(bufs.fa[i]) ? bufs.fa[i] : 0);
            u.setScale("y", { min: 0, max: peak * 1.1 });
          }
        });
      }
      const w = window as unknown as { __rehabFrames?: number };
      w.__rehabFrames = (w.__rehabFrames ?? 0) + 1;
    };
    raf = requestAnimationFrame(draw);
    return () => {
      es.close();
      cancelAnimationFrame(raf);
    };
  }, [session.id]);

  const editTarget = (text: string) => {
    setTargetText(text);
    // A new value makes the last answer stale: never leave "accepted" beside another number.
    setAdjust((a) => (a.state === "pending" ? a : { state: "idle", text: "" }));
  };

  const sendAh = async (e: Event) => {
    e.preventDefault();
    if (target.value === null) return setAdjust({ state: "refused", text: target.error });
    if (!reason.trim()) return setAdjust({ state: "refused", text: "Say why you change a_h (kept in the audit trail)." });
    setAdjust({ state: "pending", text: `Asking ${session.rig_id} to take a_h = ${targetCm.toFixed(1)} cm…` });
    try {
      const r = data(await api.PATCH("/api/patients/{patient_id}", { params: { path: { patient_id: session.patient_id } }, body: { a_h: targetM, reason: reason.trim() } }));
      const live = r.live_config;
      if (live.sent && live.accepted) {
        setAdjust({ state: "accepted", text: `${session.rig_id} took a_h = ${targetCm.toFixed(1)} cm${live.reason ? ` (${live.reason})` : ""}.` });
        setAH(targetM);
      } else setAdjust({ state: "refused", text: `Saved, but not applied live: ${live.reason}` });
    } catch (err) {
      setAdjust({ state: "refused", text: err instanceof ApiError ? err.message : String(err) });
    }
  };

  const stop = async () => {
    try {
      const r = data(await api.POST("/api/sessions/{session_id}/stop", { params: { path: { session_id: session.id } }, body: { reason: "stopped from the dashboard" } }));
      setStopResult(`${r.accepted ? "Stop confirmed" : "Stop refused"} by ${session.rig_id}: rig state ${r.state}. ${r.reason}`);
      if (r.accepted && r.state !== "running") held.current = { state: r.state, until: performance.now() + HOLD_MS };
      setRigState(r.state);
    } catch (err) {
      setError(err);
    }
  };

  const region = ring.lastRegion;
  const yBands = regions
    ? [
        { from: 0, to: regions.a_h * 100, colour: REGION_BANDS.hdr },
        { from: regions.a_h * 100, to: regions.a_r * 100, colour: REGION_BANDS.rdr },
        { from: regions.a_r * 100, to: regions.a_t * 100 * 1.5, colour: REGION_BANDS.ssr },
      ]
    : [];
  const yMax = regions ? regions.a_t * 100 * 1.2 : 10;
  const running = rigState === "running";

  return (
    <main class="live">
      <div class="title-row">
        <h1>
          Live: {session.patient_name ?? "session"} <span class="muted">{session.patient_code} on {session.rig_id}</span>
        </h1>
        <div class="row">
          <span class={`conn conn-${connection}`} role="status" data-testid="connection">
            {connection === "live" ? (running || rigState === "idle" || rigState === "unknown" ? "● live" : `● live — rig ${rigState}`) : connection === "lost" ? "connection lost — retrying…" : connection === "ended" ? "stream ended" : "connecting…"}
          </span>
          <button type="button" class="stop" onClick={stop} disabled={!running} data-testid="stop">
            Stop the session
          </button>
        </div>
      </div>
      <ErrorBox error={error} />
      <PatientScreen rigId={session.rig_id} />
      <div class="live-top">
        <div class="region-big" style={{ background: regionColour(running ? region : -1) }} data-testid="current-region" aria-live="polite">
          <span class="region-name">{running ? regionName(region) : rigState}</span>
          <span class="region-meaning">{running && region >= 0 ? REGION_MEANING[region] : "rig state (confirmed by the rig)"}</span>
        </div>
        <dl class="facts live-facts">
          <div><dt>Rig state</dt><dd data-testid="rig-state">{rigState}</dd></div>
          <div><dt>Distance to the path</dt><dd data-testid="live-distance">{Number.isFinite(ring.lastErr) ? `${ring.lastErr.toFixed(1)} cm` : "—"}</dd></div>
          <div><dt>Patient's force</dt><dd data-testid="live-force">{Number.isFinite(ring.lastFh) ? `${ring.lastFh.toFixed(1)} N` : "—"}</dd></div>
          <div><dt title="the stream shows every 20th sample of the rig's 1 kHz (50 per second)">Samples shown (50 Hz)</dt><dd data-testid="live-samples">{ring.total}</dd></div>
          <div><dt>a_h in force</dt><dd data-testid="live-ah">{cm(aH)}</dd></div>
        </dl>
      </div>
      {stopResult && <p class="notice" role="status" data-testid="stop-result">{stopResult}{" "}<a href={`/sessions/${session.id}`}>Review the session</a></p>}
      {(rigState === "estop" || rigState === "stopped") && !stopResult && (
        <p class="notice alert-stop" role="alert" data-testid="stopped-notice">
          The session was ended by {rigState === "estop" ? "an emergency stop" : "a safety stop"}
          <span data-testid="stopped-cause">{stopCause(rig) ? ` (cause: ${stopCause(rig)})` : ""}</span>: the rig holds the arm and stays stopped.
          Check the patient, then Reset the rig (the bar at the top of the page). <a href={`/sessions/${session.id}`}>Review the session</a>.
        </p>
      )}
      {connection === "ended" && !stopResult && rigState !== "estop" && rigState !== "stopped" && <p class="notice" role="status">The session has ended. <a href={`/sessions/${session.id}`}>Review it</a>.</p>}
      <div class="charts">
        <Chart title="Distance to the path (cm), with the bands" testId="chart-distance" data={EMPTY2} series={[{ label: "distance (cm)", stroke: "#1f2937", width: 2 }]} xLabel="session time (s)" yLabel="cm" yBands={yBands} yRange={[0, yMax]} onReady={(u) => (plots.current[0] = u)} />
        <Chart
          title="Patient's force and the force allowed (N)"
          testId="chart-force"
          data={EMPTY3}
          series={[
            { label: "patient's force (N)", stroke: "#1f3a93", width: 2 },
            { label: "allowed force (N)", stroke: REGION_COLOURS[1], width: 2, dash: [6, 4] },
          ]}
          xLabel="session time (s)"
          yLabel="N"
          onReady={(u) => (plots.current[1] = u)}
        />
        <Chart
          title="Time in each region so far (%)"
          testId="chart-regions"
          data={EMPTY_BARS}
          series={[{ label: "% of the session", stroke: REGION_COLOURS[0], fill: REGION_COLOURS[0], paths: barPaths() }]}
          xLabel="region"
          xTicks={{ splits: [0, 1, 2, 3], labels: [...REGION_NAMES] }}
          yLabel="%"
          xRange={[-0.5, 3.5]}
          yRange={[0, 100]}
          height={180}
          onReady={(u) => (plots.current[2] = u)}
        />
      </div>
      <div class="legend-regions">
        {REGION_NAMES.map((n, i) => (
          <span key={n}>
            <span class="swatch" style={{ background: REGION_COLOURS[i] }} /> {n}: {REGION_MEANING[i]}
          </span>
        ))}
      </div>
      <section class="card">
        <h2>Adjust the free band during the session</h2>
        <p class="muted" data-testid="live-ah-permanent">
          A change here is saved with {session.patient_name ?? "the patient"}: it stays their a_h for the next sessions too (the patient's page shows it, with its history).
        </p>
        <form class="ah-form" onSubmit={sendAh}>
          <div class="ah-inputs">
            <label class="grow">
              a_h (cm)
              <AhSlider valueCm={target.tenths ?? Math.round(aH * 1000) / 10} onCm={editTarget} testId="live-ah-slider" />
            </label>
            <label>
              value (cm)
              <input type="text" inputMode="decimal" value={targetText} onInput={(e) => editTarget(e.currentTarget.value)} aria-invalid={target.value === null} data-testid="live-ah-number" />
            </label>
            <label class="grow">
              Reason
              <input value={reason} onInput={(e) => setReason(e.currentTarget.value)} data-testid="live-ah-reason" />
            </label>
          </div>
          <p class="muted">Allowed: 0 to {A_H_MAX_CM} cm, in steps of 0.1 cm (the slider gives 0 to 5 cm three quarters of its track; type any value).</p>
          {rounded && (
            <p class="muted" data-testid="live-ah-rounded">
              a_h is set to the nearest 0.1 cm: {targetText.trim()} cm is sent as {targetCm.toFixed(1)} cm.
            </p>
          )}
          {target.value === null && (
            <p class="error" role="alert" data-testid="live-ah-error" ref={inView}>
              {target.error} Nothing is sent.
            </p>
          )}
          <div class="row">
            <button type="submit" disabled={!running || adjust.state === "pending" || target.value === null} data-testid="live-ah-send">
              {target.value === null ? "Send (enter a valid a_h first)" : `Send a_h = ${targetCm.toFixed(1)} cm to the rig`}
            </button>
            {adjust.state !== "idle" && (
              <span class={`adjust adjust-${adjust.state}`} role="status" data-testid="live-ah-status">
                {adjust.state === "pending" ? "pending: " : adjust.state === "accepted" ? "accepted: " : "not applied: "}
                {adjust.text}
              </span>
            )}
          </div>
        </form>
      </section>
      <section class="card">
        <h2>3D view</h2>
        <ViewerFrame src={`/viewer/${encodeURIComponent(session.rig_id)}/`} title={`3D view of ${session.rig_id}`} startHidden />
      </section>
    </main>
  );
}

/** uPlot bar paths, built lazily so the module loads without a plot: one bar per region,
 * each in its region's colour (the palette of ../regions). */
function barPaths(): uPlot.Series.PathBuilder {
  // 3 = BarsPathBuilderFacetUnit.Color (a const enum: not importable under isolatedModules)
  const colour = { unit: 3 as uPlot.Series.BarsPathBuilderFacetUnit, values: () => [...REGION_COLOURS] };
  const bars = uPlotLib.paths.bars;
  if (!bars) throw new Error("this uPlot build has no bar paths");
  return bars({ size: [0.6, 90], align: 0, disp: { fill: colour, stroke: colour } });
}
