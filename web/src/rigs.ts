// The rigs as the dashboard sees them (polled while signed in) and the emergency stop: what
// the entry module's bar and the pages share, in a module of its own so that no page
// imports the entry module (main.tsx).
import { useEffect, useState } from "preact/hooks";
import { api, data, messageOf, postJson, type Rig } from "./api";

/** The rigs, polled while signed in (the emergency-stop bar and rig pickers use it). */
export const rigsStore = {
  rigs: [] as Rig[],
  listeners: new Set<(r: Rig[]) => void>(),
  set(r: Rig[]) {
    this.rigs = r;
    for (const f of this.listeners) f(r);
  },
};

export function useRigs(): Rig[] {
  const [rigs, setRigs] = useState(rigsStore.rigs);
  useEffect(() => {
    rigsStore.listeners.add(setRigs);
    return () => void rigsStore.listeners.delete(setRigs);
  }, []);
  return rigs;
}

export async function pollRigs(): Promise<void> {
  try {
    rigsStore.set(data(await api.GET("/api/rigs")));
  } catch {
    /* shown on the pages that need rigs */
    return;
  }
  void keepStopCapability(runningRigs());
}

/** The ids of the rigs the emergency-stop bar shows (online and running). */
export function runningRigs(): string[] {
  return rigsStore.rigs.filter((r) => r.online && r.state === "running").map((r) => r.id);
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

