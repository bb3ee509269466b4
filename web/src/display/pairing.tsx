// The live page's control of the patient's screen: pair a screen with the rig (a new window
// to move to the patient's monitor, or a code to type on the patient's tablet), and unpair.
import { useEffect, useState } from "preact/hooks";
import { csrfToken, messageOf } from "../api";

type Paired = { code: string; link: string; code_expires_in_s: number; expires_in_s: number };

async function call<T>(method: string, path: string): Promise<T> {
  const r = await fetch(path, {
    method,
    credentials: "same-origin",
    headers: { "Content-Type": "application/json", "X-CSRF-Token": csrfToken() },
    body: method === "GET" ? undefined : "{}",
  });
  const text = await r.text();
  let body: unknown = text;
  try {
    body = text ? JSON.parse(text) : undefined;
  } catch {
    /* plain text */
  }
  if (!r.ok) throw new Error(messageOf(body, r.status));
  return body as T;
}

export function PatientScreen({ rigId }: { rigId: string }) {
  const base = `/api/display/${encodeURIComponent(rigId)}/pair`;
  const [paired, setPaired] = useState<Paired | null>(null);
  const [screens, setScreens] = useState(0);
  const [note, setNote] = useState("");
  useEffect(() => {
    call<{ screens: number }>("GET", base)
      .then((r) => setScreens(r.screens))
      .catch(() => undefined);
  }, [base]);

  const open = async () => {
    // Opened now (in the click), filled once the pairing is made: no pop-up blocker.
    const win = window.open("", "rehab-patient-screen");
    try {
      const r = await call<Paired>("POST", base);
      setPaired(r);
      setScreens((n) => n + 1);
      setNote("");
      if (win) {
        win.opener = null; // the screen cannot reach back into this page
        win.location.href = r.link;
      }
    } catch (e) {
      win?.close();
      setNote(`The patient's screen could not be paired: ${(e as Error).message}`);
    }
  };

  const unpair = async () => {
    try {
      const r = await call<{ unpaired: number }>("DELETE", base);
      setPaired(null);
      setScreens(0);
      setNote(r.unpaired ? `Unpaired: the patient's screen shows nothing now.` : "No screen was paired.");
    } catch (e) {
      setNote(`Could not unpair: ${(e as Error).message}`);
    }
  };

  return (
    <div class="patient-screen row" data-testid="patient-screen">
      <button type="button" class="secondary" onClick={open} data-testid="open-patient-screen">
        Open the patient's screen
      </button>
      {(screens > 0 || paired) && (
        <button type="button" class="secondary" onClick={unpair} data-testid="unpair-patient-screen">
          Unpair the patient's screen
        </button>
      )}
      {paired && (
        <span class="muted" data-testid="patient-screen-code">
          Move the new window to the patient's monitor, or on the patient's tablet open <code>{location.origin}/display</code> and type <strong class="nowrap" style={{ whiteSpace: "nowrap" }}>{paired.code}</strong> (within {Math.round(paired.code_expires_in_s / 60)} minutes).
        </span>
      )}
      {note && (
        <span class="muted" role="status" data-testid="patient-screen-note">
          {note}
        </span>
      )}
    </div>
  );
}
