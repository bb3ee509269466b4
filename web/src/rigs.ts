// The rigs as the dashboard sees them (polled while signed in) and the emergency stop: what
// the entry module's bar and the pages share, in a module of its own so that no page
// imports the entry module (main.tsx).
import { signal } from "@preact/signals";
import { useEffect } from "preact/hooks";
import { ApiError, api, data, messageOf, postJson, type Rig } from "./api";
import { POLL_TIMEOUT_MS, failureWords, nextPollIn, pollFailed, pollStarted, pollSucceeded, type PollStatus } from "./rigstatus";

/** The rigs, polled while signed in (the emergency-stop bar and rig pickers use it), and
 * how fresh they are: when a poll last succeeded and the last failure's reason. Signals
 * (@preact/signals): a component that reads one re-renders when it changes. */
export const rigsStore = {
  rigs: signal<Rig[]>([]),
  status: signal<PollStatus>(pollStarted(Date.now())),
};

/** The rigs as last polled (the component re-renders on every new poll's answer). */
export function useRigs(): Rig[] {
  return rigsStore.rigs.value;
}

/** The page's clock (ms), read every second, so that a status turns stale on screen even
 * while no poll answers at all. */
const clock = signal(Date.now());
let ticking = false;

/** The poll's status, and the page's clock read every second. */
export function useRigStatus(): { status: PollStatus; now: number } {
  useEffect(() => {
    if (ticking) return;
    ticking = true; // one clock for the page, for as long as it is open
    setInterval(() => {
      clock.value = Date.now();
    }, 1000);
  }, []);
  const status = rigsStore.status.value;
  return { status, now: Math.max(clock.value, status.lastOk ?? status.since) };
}

/** One poll of the rigs: the store keeps the rigs and the outcome (a failure's reason in
 * words; the rigs it last had stay shown). */
export async function pollRigs(): Promise<void> {
  const signal = AbortSignal.timeout(POLL_TIMEOUT_MS);
  try {
    const rigs = data(await api.GET("/api/rigs", { signal }));
    rigsStore.rigs.value = rigs;
    rigsStore.status.value = pollSucceeded(rigsStore.status.value, Date.now());
  } catch (e) {
    const reason = signal.aborted
      ? `the server did not answer within ${POLL_TIMEOUT_MS / 1000} s`
      : failureWords((e as Error).message, e instanceof ApiError ? e.status : 0);
    rigsStore.status.value = pollFailed(rigsStore.status.value, reason);
    return;
  }
  void keepStopCapability(runningRigs());
}

/** Polls the rigs until the returned function is called: every second, a failed poll
 * retried with a short backoff (rigstatus.nextPollIn), never given up. */
export function startRigPolling(): () => void {
  let stopped = false;
  let timer: ReturnType<typeof setTimeout> | undefined;
  rigsStore.status.value = pollStarted(Date.now());
  const next = async () => {
    await pollRigs();
    if (!stopped) timer = setTimeout(next, nextPollIn(rigsStore.status.value.failures));
  };
  void next();
  return () => {
    stopped = true;
    clearTimeout(timer);
  };
}

/** The ids of the rigs the emergency-stop bar shows (online and running). */
export function runningRigs(): string[] {
  return rigsStore.rigs.value.filter((r) => r.online && r.state === "running").map((r) => r.id);
}

/** A stop-only capability (server/auth/stopcap.py): asked for while signed in, for the rigs
 * the emergency-stop bar shows, and kept in this page's memory only. Once the sign-in ends
 * (signed out here or on another device, expired) it still presses those rigs' emergency
 * stop — and nothing else — until it expires. */
export type StopCapability = { token: string; rigs: string[]; expires: number; lifetime: number };
export const stopCapability = { held: null as StopCapability | null, asking: false, failedAt: 0 };

async function keepStopCapability(running: string[]): Promise<void> {
  const held = stopCapability.held;
  const now = Date.now();
  if (!running.length || stopCapability.asking || now - stopCapability.failedAt < 10_000) return;
  // Renewed at half its life, or when a rig it does not cover starts.
  if (held && running.every((r) => held.rigs.includes(r)) && now < held.expires - held.lifetime * 500) return;
  stopCapability.asking = true;
  try {
    const r = await postJson<{ token: string; rig_ids: string[]; lifetime_s: number }>("/api/auth/stop-capability", { rig_ids: running });
    // Expiry on this browser's clock (the server checks its own).
    stopCapability.held = { token: r.token, rigs: r.rig_ids, expires: now + r.lifetime_s * 1000, lifetime: r.lifetime_s };
    document.documentElement.dataset.stopOnly = r.rig_ids.join(" ");
  } catch {
    stopCapability.failedAt = Date.now();
  } finally {
    stopCapability.asking = false;
  }
}

/** Alt+E (any keyboard layout's E key, with or without Shift) presses the first emergency
 * stop of the bar, wherever the focus is in `win` (the page, or the 3D view's same-origin
 * frame: a key pressed there never reaches the page). HTML `accesskey` alone varies by
 * browser and system (Firefox Alt+Shift, macOS Ctrl+Option). */
export function bindEstopKey(win: Window): void {
  win.addEventListener(
    "keydown",
    (e: KeyboardEvent) => {
      if (!e.altKey || e.ctrlKey || e.metaKey || (e.code !== "KeyE" && e.key.toLowerCase() !== "e")) return;
      const button = document.querySelector<HTMLButtonElement>(".estop-bar button.estop");
      if (!button) return;
      e.preventDefault();
      e.stopPropagation();
      button.click();
    },
    true,
  );
}

export async function emergencyStop(rigId: string, capability?: string): Promise<{ ok: boolean; text: string; clicked: number; answered: number }> {
  const clicked = performance.now();
  if (capability) return stopOnly(rigId, capability, clicked);
  try {
    const r = data(await api.POST("/api/rigs/{rig_id}/estop", { params: { path: { rig_id: rigId } } }));
    void pollRigs();
    return { ok: r.accepted, text: `${rigId}: ${r.accepted ? "emergency stop confirmed" : "refused"} (rig state ${r.state}) ${r.reason}`, clicked, answered: performance.now() };
  } catch (e) {
    return { ok: false, text: `${rigId}: emergency stop NOT confirmed: ${(e as Error).message}`, clicked, answered: performance.now() };
  }
}

/** The emergency stop through the stop-only capability (no sign-in, no CSRF token: the
 * header alone is the permission, and only for this). */
async function stopOnly(rigId: string, capability: string, clicked: number): Promise<{ ok: boolean; text: string; clicked: number; answered: number }> {
  try {
    const r = await fetch(`/api/rigs/${encodeURIComponent(rigId)}/estop`, {
      method: "POST",
      credentials: "omit",
      headers: { "Content-Type": "application/json", "X-Stop-Capability": capability },
      body: JSON.stringify({ reason: "emergency stop from a page whose sign-in had ended" }),
    });
    const text = await r.text();
    let body: unknown = text;
    try {
      body = JSON.parse(text);
    } catch {
      /* plain text */
    }
    if (!r.ok) return { ok: false, text: `${rigId}: emergency stop NOT confirmed: ${messageOf(body, r.status)}`, clicked, answered: performance.now() };
    const b = body as { accepted: boolean; state: string; reason: string };
    return { ok: b.accepted, text: `${rigId}: ${b.accepted ? "emergency stop confirmed" : "refused"} (rig state ${b.state}) ${b.reason}`, clicked, answered: performance.now() };
  } catch (e) {
    return { ok: false, text: `${rigId}: emergency stop NOT confirmed: the server cannot be reached (${String(e)})`, clicked, answered: performance.now() };
  }
}

/** Why a rig stopped, as the rig reports it (its status's `stop_reason`). */
export function stopCause(rig: Rig | undefined): string {
  const why = rig?.health?.stop_reason;
  return typeof why === "string" && why.trim() ? why.trim() : "";
}

