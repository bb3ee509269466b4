// Small shared pieces: error box, loading, hooks for loading data.
import type { ComponentChildren } from "preact";
import { useCallback, useEffect, useState } from "preact/hooks";
import { ApiError } from "./api";

/** A ref for a message that must be seen: when it appears, the page scrolls it into view
 * (only as far as needed: "nearest"). */
export function inView(el: HTMLElement | null): void {
  if (el) requestAnimationFrame(() => el.scrollIntoView({ block: "nearest" }));
}

export function ErrorBox({ error }: { error: unknown }) {
  if (!error) return null;
  const text = error instanceof Error ? error.message : String(error);
  return (
    <p class="error" role="alert" ref={inView}>
      {text}
    </p>
  );
}

export function Note({ children }: { children: ComponentChildren }) {
  return <p class="note">{children}</p>;
}

/** Roles that may read patient records (the API's therapist routes: therapists and admins). */
export const PATIENT_ROLES: readonly string[] = ["admin", "therapist"];

const ROLE_HINT = "rehab.role";

/** The role of the last user signed in on this browser, or null: a hint for starting a
 * page's requests before the sign-in check answers (the server still decides). */
export function roleHint(): string | null {
  try {
    return localStorage.getItem(ROLE_HINT);
  } catch {
    return null;
  }
}

/** Keep (or, with null, forget) the signed-in user's role for :func:`roleHint`. */
export function rememberRole(role: string | null): void {
  try {
    if (role === null) localStorage.removeItem(ROLE_HINT);
    else localStorage.setItem(ROLE_HINT, role);
  } catch {
    /* private mode: no hint, nothing is started early */
  }
}

export type Loaded<T> = { value: T | undefined; error: unknown; loading: boolean; reload: () => void };

/** Load once (and on `deps`), keeping the error in words. */
export function useLoad<T>(load: () => Promise<T>, deps: unknown[]): Loaded<T> {
  const [value, setValue] = useState<T | undefined>(undefined);
  const [error, setError] = useState<unknown>(null);
  const [loading, setLoading] = useState(true);
  const [n, setN] = useState(0);
  useEffect(() => {
    let live = true;
    setLoading(true);
    load()
      .then((v) => {
        if (!live) return;
        setValue(v);
        setError(null);
      })
      .catch((e) => live && setError(e))
      .finally(() => live && setLoading(false));
    return () => {
      live = false;
    };
  }, [...deps, n]);
  const reload = useCallback(() => setN((x) => x + 1), []);
  return { value, error, loading, reload };
}

export function Loading({ what }: { what: string }) {
  return <p class="loading">Loading {what}…</p>;
}

export function forbidden(e: unknown): boolean {
  return e instanceof ApiError && e.status === 403;
}

export const fmtDate = (s: string | null | undefined): string =>
  s ? new Date(s).toLocaleString(undefined, { dateStyle: "medium", timeStyle: "short" }) : "—";

/** A time of today as "09:12", of another day as "22 Dec, 09:12". */
export const fmtWhen = (s: string | null | undefined): string => {
  if (!s) return "—";
  const d = new Date(s);
  const time = d.toLocaleTimeString("en-GB", { hour: "2-digit", minute: "2-digit" });
  return d.toDateString() === new Date().toDateString() ? time : `${d.toLocaleDateString("en-GB", { day: "numeric", month: "short" })}, ${time}`;
};

/** A busy rig's session in words: whose (for those who may read patient names) and since
 * when, e.g. "Ada Lovelace (P-1)'s session, started 09:12". */
export const busyWords = (r: { session_patient?: string; session_started_at?: string | null }): string =>
  `${r.session_patient ? `${r.session_patient}'s session` : "a session"}${r.session_started_at ? `, started ${fmtWhen(r.session_started_at)}` : ""}`;

export const fmtDuration = (seconds: number): string => {
  const m = Math.floor(seconds / 60);
  const s = Math.round(seconds % 60);
  return m ? `${m} min ${s} s` : `${s} s`;
};

/** A question that must be answered before an action: a dialog over the page (never over
 * the emergency-stop bar, which stays above it and usable), the safe answer focused first.
 * `actions` are the answers that go ahead; `cancel` the one that does nothing. */
export function Confirm({ title, children, actions, cancel, onCancel, testId }: { title: string; children: ComponentChildren; actions: ComponentChildren; cancel: string; onCancel: () => void; testId: string }) {
  useEffect(() => {
    const key = (e: KeyboardEvent) => e.key === "Escape" && onCancel();
    window.addEventListener("keydown", key);
    return () => window.removeEventListener("keydown", key);
  }, [onCancel]);
  return (
    <div class="confirm-backdrop">
      <div class="confirm card" role="alertdialog" aria-modal="true" aria-labelledby={`${testId}-title`} data-testid={testId}>
        <h2 id={`${testId}-title`}>{title}</h2>
        {children}
        <div class="row confirm-actions">
          {/* biome-ignore lint/a11y/noAutofocus: a dialog moves the focus into itself (WAI-ARIA dialog pattern), onto the safe answer, so Enter or Escape never goes ahead by accident */}
          <button type="button" class="secondary" onClick={onCancel} autoFocus data-testid={`${testId}-cancel`}>
            {cancel}
          </button>
          {actions}
        </div>
      </div>
    </div>
  );
}
