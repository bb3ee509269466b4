// The patient's screen (/display/{rig_id}): full screen on a monitor, TV or tablet facing the
// patient. Display-only: it holds a capability for one rig's display stream (from the link's
// "#cap=…" or a pairing code), no sign-in, and can do nothing else. It draws on a canvas on
// every animation frame: the free band as a corridor, the moving ring to follow, the hand.
import { useEffect, useRef, useState } from "preact/hooks";
import { messageOf } from "../api";
import { REGION_COLOURS } from "../regions";
import { BACKGROUND, corridorColour, drawBackdrop, drawMoving, fitView, type View } from "../display/draw";
import { openStream, type Frame, type Scene, type Summary } from "../display/stream";
import "../display/display.css";

/** The hand is drawn this long (s) behind the newest sample, interpolated: the stream comes
 * in 20 Hz batches of 50 Hz samples, so every screen frame gets a new position. */
const DELAY_S = 0.06;
/** No new sample for this long (s): the hand is hidden, never left frozen. */
const STALE_S = 0.4;
/** Nothing from the server for this long (s): "Reconnecting". */
const SILENT_S = 2.0;
const KEEP = 256; // samples kept for interpolation (5 s at 50 Hz)
const COUNTDOWN_S = 3;

const storeKey = (rig: string) => `rehab.display.${rig}`;

type Mode = "connecting" | "waiting" | "countdown" | "running" | "paused" | "summary" | "reconnecting";

export function Display() {
  const rig = decodeURIComponent(location.pathname.replace(/^\/display\/?/, "").split("/")[0] ?? "");
  const [token, setToken] = useState<string | null>(() => {
    const m = location.hash.match(/cap=([^&]+)/);
    if (m && rig) {
      localStorage.setItem(storeKey(rig), m[1]);
      history.replaceState(null, "", location.pathname); // the capability leaves the address bar
      return m[1];
    }
    return rig ? localStorage.getItem(storeKey(rig)) : null;
  });
  const [why, setWhy] = useState("");
  document.title = "Patient's screen";
  if (!rig || !token)
    return (
      <PairForm
        why={why}
        onPaired={(r, t) => {
          localStorage.setItem(storeKey(r), t);
          if (r !== rig) history.replaceState(null, "", `/display/${encodeURIComponent(r)}`);
          setWhy("");
          setToken(t);
          if (r !== rig) location.reload();
        }}
      />
    );
  return (
    <Screen
      key={token}
      rig={rig}
      token={token}
      onRefused={(w) => {
        localStorage.removeItem(storeKey(rig));
        setWhy(w);
        setToken(null);
      }}
    />
  );
}

function PairForm({ why, onPaired }: { why: string; onPaired: (rig: string, token: string) => void }) {
  const [code, setCode] = useState("");
  const [error, setError] = useState("");
  const submit = async (e: Event) => {
    e.preventDefault();
    setError("");
    try {
      const r = await fetch("/api/display/claim", { method: "POST", credentials: "omit", headers: { "Content-Type": "application/json" }, body: JSON.stringify({ code }) });
      const body = (await r.json().catch(() => null)) as { rig_id: string; token: string } | null;
      if (!r.ok || !body) return setError(messageOf(body, r.status));
      onPaired(body.rig_id, body.token);
    } catch (err) {
      setError(`the server cannot be reached (${String(err)})`);
    }
  };
  return (
    <main class="display display-pair" data-testid="display-pair">
      <h1>Patient's screen</h1>
      {why && (
        <p class="display-why" data-testid="display-refused">
          This screen is not paired any more ({why}).
        </p>
      )}
      <form onSubmit={submit}>
        <label>
          Pairing code (on the therapist's live page)
          <input value={code} onInput={(e) => setCode(e.currentTarget.value)} autoComplete="off" autoCapitalize="characters" data-testid="display-code" />
        </label>
        <button type="submit" data-testid="display-code-send">
          Pair this screen
        </button>
      </form>
      {error && (
        <p class="display-why" role="alert" data-testid="display-code-error">
          {error}
        </p>
      )}
    </main>
  );
}

type Probe = { cursor: [number, number] | null; target: [number, number] | null; frames: number; work: number[]; corridor: string; mode: Mode };

function Screen({ rig, token, onRefused }: { rig: string; token: string; onRefused: (why: string) => void }) {
  const canvas = useRef<HTMLCanvasElement>(null);
  const [mode, setMode] = useState<Mode>("connecting");
  const [name, setName] = useState("");
  const [band, setBand] = useState(true); // a free band to show (a_h > 0)
  const [counts, setCounts] = useState<{ reps: number; of: number | null; left: number | null; elapsed: number } | null>(null);
  const [summary, setSummary] = useState<Summary | null>(null);
  const [countdown, setCountdown] = useState(0);
  const [cue, setCue] = useState(-1);
  const [fullscreen, setFullscreen] = useState(!!document.fullscreenElement);

  useEffect(() => {
    const c = canvas.current;
    const ctx = c?.getContext("2d", { alpha: false });
    const backdrop = document.createElement("canvas");
    const bctx = backdrop.getContext("2d", { alpha: false });
    if (!c || !ctx || !bctx) throw new Error("the patient's screen needs a 2D canvas to draw on");
    let scene: Scene | null = null;
    let view: View | null = null;
    let unit = 10;
    let backdropDirty = true;
    // Samples (rig clock t, hand, desired point, region) in a ring.
    const T = new Float64Array(KEEP), HX = new Float64Array(KEEP), HY = new Float64Array(KEEP);
    const DX = new Float64Array(KEEP), DY = new Float64Array(KEEP), R = new Uint8Array(KEEP);
    let head = 0;
    let size = 0;
    let offset = Infinity; // s, page clock − rig clock (smallest seen: the least-delayed batch)
    let lastSampleAt = -Infinity; // s, page clock
    let lastMessageAt = performance.now() / 1000;
    let rigState = "unknown";
    let session = false;
    let summaryUntil = 0;
    let countdownUntil = 0;
    let linkLost = false;
    let shownMode: Mode = "connecting";
    let shownCue = -1;
    let countsKey = "";
    const probe: Probe = { cursor: null, target: null, frames: 0, work: [], corridor: corridorColour().join(","), mode: "connecting" };
    (window as unknown as { __display: Probe }).__display = probe;

    const clearSamples = () => {
      head = 0;
      size = 0;
      offset = Infinity;
      lastSampleAt = -Infinity;
    };

    const onFrame = (f: Frame) => {
      const now = performance.now() / 1000;
      if (f.session && !session) {
        clearSamples();
        setSummary(null);
        summaryUntil = 0;
        // A session seen from its start begins with 3-2-1 (the rig's approach to the path).
        if ((f.elapsed ?? 0) < 0.5) countdownUntil = now + COUNTDOWN_S;
      }
      if (!f.session && session) {
        scene = null;
        backdropDirty = true;
        setName("");
        setCounts(null);
        clearSamples();
      }
      session = f.session;
      rigState = f.state;
      if (f.t && f.x && f.x_des && f.region) {
        for (let i = 0; i < f.t.length; i++) {
          T[head] = f.t[i];
          HX[head] = f.x[i][0];
          HY[head] = f.x[i][1];
          DX[head] = f.x_des[i][0];
          DY[head] = f.x_des[i][1];
          R[head] = f.region[i];
          head = (head + 1) % KEEP;
          size = Math.min(KEEP, size + 1);
        }
        const newest = f.t[f.t.length - 1];
        offset = Math.min(offset + 0.0005, now - newest);
        lastSampleAt = now;
      }
      if (f.session) {
        const c = { reps: f.repetitions ?? 0, of: f.of ?? null, left: f.time_left ?? null, elapsed: f.elapsed ?? 0 };
        const key = `${c.reps} ${c.of} ${c.left == null ? "-" : Math.floor(c.left)} ${Math.floor(c.elapsed)}`;
        if (key !== countsKey) {
          countsKey = key; // re-render the counters once a second, not on every batch
          setCounts(c);
        }
      }
    };

    const stop = openStream(rig, token, {
      message: (m) => {
        lastMessageAt = performance.now() / 1000;
        linkLost = false;
        if (m.type === "scene") {
          scene = m;
          backdropDirty = true;
          setName(m.first_name);
          setBand(m.a_h > 0);
        } else if (m.type === "frame") onFrame(m);
        else if (m.type === "summary") {
          summaryUntil = performance.now() / 1000 + m.show_s;
          setSummary(m);
        } else onRefused(m.type === "unpaired" ? "the therapist unpaired it" : "its pairing expired");
      },
      link: (s) => {
        if (s === "open") lastMessageAt = performance.now() / 1000;
        linkLost = s === "lost";
      },
      refused: onRefused,
    });

    /** The newest sample index (ring) at or before rig time `t`, interpolated. */
    const at = (t: number): { h: [number, number]; d: [number, number]; r: number } | null => {
      if (!size) return null;
      const newest = (head - 1 + KEEP) % KEEP;
      if (t >= T[newest]) return { h: [HX[newest], HY[newest]], d: [DX[newest], DY[newest]], r: R[newest] };
      for (let k = 1; k < size; k++) {
        const i = (head - 1 - k + 2 * KEEP) % KEEP;
        const j = (i + 1) % KEEP;
        if (T[i] <= t) {
          const u = T[j] > T[i] ? (t - T[i]) / (T[j] - T[i]) : 1;
          const lerp = (a: Float64Array) => a[i] + (a[j] - a[i]) * u;
          return { h: [lerp(HX), lerp(HY)], d: [lerp(DX), lerp(DY)], r: R[j] };
        }
      }
      const oldest = (head - size + KEEP) % KEEP;
      return { h: [HX[oldest], HY[oldest]], d: [DX[oldest], DY[oldest]], r: R[oldest] };
    };

    let raf = 0;
    const draw = () => {
      raf = requestAnimationFrame(draw);
      const started = performance.now();
      const now = started / 1000;
      const dpr = window.devicePixelRatio || 1;
      const w = Math.round(c.clientWidth * dpr);
      const h = Math.round(c.clientHeight * dpr);
      if (c.width !== w || c.height !== h) {
        c.width = backdrop.width = w;
        c.height = backdrop.height = h;
        backdropDirty = true;
      }
      unit = Math.max(6, Math.min(w, h) / 70); // the size of things drawn, px
      if (backdropDirty) {
        backdropDirty = false;
        view = scene ? fitView(scene, w, h, 0.16 * h, 0.13 * h) : null;
        drawBackdrop(bctx, w, h, scene, view, unit);
      }
      ctx.drawImage(backdrop, 0, 0);
      const silent = linkLost || now - lastMessageAt > SILENT_S;
      const fresh = !silent && now - lastSampleAt < STALE_S;
      const s = session && fresh && view ? at(now - offset - DELAY_S) : null;
      let m: Mode;
      if (silent) m = "reconnecting";
      else if (rigState === "estop" || rigState === "stopped") m = "paused";
      else if (session && s && s.r >= 2) m = "paused";
      else if (session && now < countdownUntil) m = "countdown";
      else if (session) m = "running";
      else if (now < summaryUntil) m = "summary";
      else m = "waiting";
      if (s && view && m !== "paused") drawMoving(ctx, view, unit, s.d, s.h, s.r);
      // Where the hand and the ring are, in the page's CSS pixels (for tests and benchmarks).
      const box = c.getBoundingClientRect();
      const page = (v: View, [x, y]: [number, number]): [number, number] => [box.left + (v.ox + x * v.scale) / dpr, box.top + (v.oy - y * v.scale) / dpr];
      probe.cursor = s && view && m !== "paused" ? page(view, s.h) : null;
      probe.target = s && view && m !== "paused" ? page(view, s.d) : null;
      probe.mode = m;
      if (m !== shownMode) {
        shownMode = m;
        setMode(m);
      }
      const region = m === "running" && s ? s.r : -1;
      if (region !== shownCue) {
        shownCue = region;
        setCue(region);
      }
      if (m === "countdown") setCountdown(Math.ceil(countdownUntil - now));
      probe.frames++;
      probe.work.push(performance.now() - started);
      if (probe.work.length > 600) probe.work.splice(0, 300);
    };
    raf = requestAnimationFrame(draw);
    const onFs = () => setFullscreen(!!document.fullscreenElement);
    document.addEventListener("fullscreenchange", onFs);
    return () => {
      stop();
      cancelAnimationFrame(raf);
      document.removeEventListener("fullscreenchange", onFs);
    };
  }, [rig, token]);

  const clock = (s: number) => `${Math.floor(s / 60)}:${String(Math.floor(s % 60)).padStart(2, "0")}`;
  const showCounts = counts && (mode === "running" || mode === "countdown" || mode === "paused");
  return (
    <main class="display" data-testid="display" data-mode={mode} style={{ background: BACKGROUND }}>
      <canvas ref={canvas} class="display-canvas" data-testid="display-canvas" aria-label="Your path, the ring to follow and your hand" />
      <header class="display-top">
        <span class="display-hello" data-testid="display-name">
          {name && mode !== "waiting" && mode !== "summary" ? `Hello, ${name}` : ""}
        </span>
        {showCounts && (
          <span class="display-counts">
            <span data-testid="display-reps">
              <small>Repetitions</small>
              {counts.of != null ? `${counts.reps} of ${counts.of}` : counts.reps}
            </span>
            <span data-testid="display-time">
              <small>{counts.left != null ? "Time left" : "Time"}</small>
              {clock(counts.left ?? counts.elapsed)}
            </span>
          </span>
        )}
      </header>
      {mode === "running" && cue >= 0 && (
        <p class={`display-cue cue-${cue === 0 ? "free" : "back"}`} data-testid="display-cue" style={{ borderColor: band ? REGION_COLOURS[Math.min(cue, 1)] : "transparent" }}>
          {cue === 1 && band ? "Gently back towards the green band" : "Follow the white ring"}
        </p>
      )}
      {mode === "countdown" && (
        <div class="display-overlay" data-testid="display-countdown">
          <span class="display-big">{countdown > 0 ? countdown : "Go"}</span>
          <span>Get ready to follow the white ring</span>
        </div>
      )}
      {mode === "paused" && (
        <div class="display-overlay" role="status" data-testid="display-paused">
          <span class="display-big-text">Paused — relax your arm</span>
          <span>Your therapist is with you.</span>
        </div>
      )}
      {mode === "reconnecting" && (
        <div class="display-overlay" role="status" data-testid="display-reconnecting">
          <span class="display-big-text">Reconnecting…</span>
        </div>
      )}
      {mode === "summary" && summary && (
        <div class="display-overlay" role="status" data-testid="display-summary">
          <span class="display-big-text">Well done</span>
          {band && (
            <span>
              Time in the green band: <strong>{clock(summary.in_free_s)}</strong>
              {summary.total_s > 0 ? ` (${Math.round((100 * summary.in_free_s) / summary.total_s)} %)` : ""}
            </span>
          )}
          <span>
            Repetitions: <strong>{summary.of != null ? `${summary.repetitions} of ${summary.of}` : summary.repetitions}</strong>
          </span>
        </div>
      )}
      {(mode === "waiting" || mode === "connecting") && (
        <p class="display-idle" data-testid="display-waiting">
          {mode === "connecting" ? "Connecting…" : ""}
        </p>
      )}
      {!fullscreen && (mode === "waiting" || mode === "connecting") && (
        <button type="button" class="display-fs" onClick={() => void document.documentElement.requestFullscreen?.().catch(() => undefined)} data-testid="display-fullscreen">
          Full screen
        </button>
      )}
    </main>
  );
}
