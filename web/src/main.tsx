// The dashboard's shell: sign-in state, navigation, the emergency-stop bar, the routes.
import { render } from "preact";
import type { ComponentChildren } from "preact";
import { useEffect, useErrorBoundary, useState } from "preact/hooks";
import { api, auth, data, type Rig, type User } from "./api";
import { match, navigate, onLink, useLocation } from "./router";
import { Loading, PATIENT_ROLES, rememberRole } from "./ui";
import { SignIn } from "./pages/signin";
import { PatientList } from "./pages/patients";
import { PatientPage } from "./pages/patient";
import { NewSession } from "./pages/newsession";
import { LiveSession } from "./pages/live";
import { SessionReview } from "./pages/review";
import { Progress } from "./pages/progress";
import { Engineering, RigPage } from "./pages/engineering";
import { AUDIT_ROLES, AuditPage, USER_ROLES, UsersPage } from "./pages/admin";
import "./style.css";

/** The rigs, polled while signed in (the emergency-stop bar and rig pickers use it). */
export const rigsStore = {
  rigs: [] as Rig[],
  listeners: new Set<(r: Rig[]) => void>(),
  set(r: Rig[]) {
    this.rigs = r;
    this.listeners.forEach((f) => f(r));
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

async function pollRigs(): Promise<void> {
  try {
    rigsStore.set(data(await api.GET("/api/rigs")));
  } catch {
    /* shown on the pages that need rigs */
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
bindEstopKey(window);

export async function emergencyStop(rigId: string): Promise<{ ok: boolean; text: string; clicked: number; answered: number }> {
  const clicked = performance.now();
  try {
    const r = data(await api.POST("/api/rigs/{rig_id}/estop", { params: { path: { rig_id: rigId } } }));
    void pollRigs();
    return { ok: r.accepted, text: `${rigId}: ${r.accepted ? "emergency stop confirmed" : "refused"} (rig state ${r.state}) ${r.reason}`, clicked, answered: performance.now() };
  } catch (e) {
    return { ok: false, text: `${rigId}: emergency stop NOT confirmed: ${(e as Error).message}`, clicked, answered: performance.now() };
  }
}

/** Rigs latched in an emergency or safety stop: why they cannot be used, and Reset (any
 * staff member may reset; the server audits it). */
function LatchedRigs() {
  const rigs = useRigs();
  const [msg, setMsg] = useState<Record<string, string>>({});
  const latched = rigs.filter((r) => r.online && (r.state === "estop" || r.state === "stopped"));
  if (!latched.length) return null;
  const reset = async (rigId: string) => {
    setMsg((m) => ({ ...m, [rigId]: "resetting…" }));
    try {
      const r = data(await api.POST("/api/rigs/{rig_id}/reset", { params: { path: { rig_id: rigId } }, body: { reason: "reset from the dashboard after checking the patient" } }));
      setMsg((m) => ({ ...m, [rigId]: r.accepted ? `reset accepted: rig state ${r.state}` : `reset refused: ${r.reason}` }));
    } catch (e) {
      setMsg((m) => ({ ...m, [rigId]: `reset failed: ${(e as Error).message}` }));
    }
    void pollRigs();
  };
  return (
    <div class="notice latched" role="status">
      {latched.map((r) => (
        <p key={r.id} data-testid={`latched-${r.id}`}>
          <strong>
            {r.id} is in {r.state === "estop" ? "emergency stop" : "a safety stop"}
          </strong>{" "}
          — check the patient, then Reset. It cannot start a session until then.{" "}
          <button class="secondary" onClick={() => reset(r.id)} data-testid={`reset-${r.id}`}>
            Reset {r.id}
          </button>{" "}
          {msg[r.id] && <span>{msg[r.id]}</span>}
        </p>
      ))}
    </div>
  );
}

function EStopBar() {
  const rigs = useRigs();
  const [result, setResult] = useState("");
  const running = rigs.filter((r) => r.online && r.state === "running");
  if (!running.length && !result) return <LatchedRigs />;
  return (
    <>
    <div class="estop-bar" role="region" aria-label="Emergency stop">
      {running.map((r) => (
        <button
          key={r.id}
          class="estop"
          data-testid={`estop-${r.id}`}
          title="Emergency stop (keyboard: Alt+E, or Tab to it and press Enter)"
          onClick={async () => setResult((await emergencyStop(r.id)).text)}
        >
          EMERGENCY STOP {r.id}
        </button>
      ))}
      {!running.length && <span>No rig is running.</span>}
      {result && (
        <span class="estop-result" role="status" data-testid="estop-result">
          {result}{" "}
          <button class="link" onClick={() => setResult("")}>
            dismiss
          </button>
        </span>
      )}
    </div>
    <LatchedRigs />
    </>
  );
}

/** A page that throws shows the error in words, never a blank screen. */
function Guard({ children, path }: { children: ComponentChildren; path: string }) {
  const [error, reset] = useErrorBoundary();
  useEffect(() => reset(), [path]);
  if (error)
    return (
      <main>
        <h1>This page met an error</h1>
        <p class="error" role="alert">
          {String((error as Error).message ?? error)}
        </p>
        <p>
          <button onClick={() => location.reload()}>Reload the page</button> <a href="/">Go to the start page</a>
        </p>
      </main>
    );
  return <>{children}</>;
}

const THERAPIST_PAGES = ["/patients", "/sessions"];

/** What a user whose role may not read patient records sees on a patient or session page
 * (the page itself is not mounted, so it requests nothing). */
function NotForEngineers() {
  return (
    <main>
      <h1>Not available to your role</h1>
      <p data-testid="not-for-engineers">
        Patient records are for therapists and admins; engineers see rigs on the <a href="/engineering">Rigs page</a>.
      </p>
    </main>
  );
}

function App() {
  const { path, query } = useLocation();
  const [user, setUser] = useState<User | null | undefined>(undefined);
  const [notice, setNotice] = useState("");

  useEffect(() => {
    auth.onExpired = (message) => {
      if (location.pathname === "/signin") return;
      const wasSignedIn = auth.signedIn;
      auth.signedIn = false;
      setUser(null);
      // The server's message already says it ("your sign-in has ended (why); sign in again").
      const said = /^your sign-in has ended/i.test(message) ? message.replace(/^y/, "Y").replace(/; sign in again\.?$/i, ".") : `Your sign-in has ended (${message}).`;
      setNotice(wasSignedIn ? `${said} Sign in again to continue where you were.` : "Please sign in to continue.");
      navigate(`/signin?next=${encodeURIComponent(location.pathname + location.search)}`, true);
    };
    api
      .GET("/api/auth/me")
      .then((r) => {
        const me = data(r);
        auth.signedIn = true;
        rememberRole(me.role);
        setUser(me);
      })
      .catch(() => setUser(null));
  }, []);

  useEffect(() => {
    if (!user) return;
    void pollRigs();
    const id = setInterval(pollRigs, 1000);
    return () => clearInterval(id);
  }, [user]);

  useEffect(() => {
    if (user === null && path !== "/signin") {
      navigate(`/signin?next=${encodeURIComponent(path + location.search)}`, true);
    }
    if (user && path === "/") navigate(user.role === "engineer" ? "/engineering" : "/patients", true);
  }, [user, path]);

  const signedIn = (u: User) => {
    auth.signedIn = true;
    rememberRole(u.role);
    setUser(u);
    setNotice("");
    const asked = query.get("next");
    // Only a page of this site ("/…", never "//host/…", which names another site).
    const next = asked && asked.startsWith("/") && !asked.startsWith("//") && !asked.startsWith("/\\") ? asked : null;
    // The 3D view is the server's own page, not one of the dashboard's: load it.
    if (next && next.startsWith("/viewer/")) return location.assign(next);
    navigate(next && !next.startsWith("/signin") ? next : u.role === "engineer" ? "/engineering" : "/patients", true);
  };

  const signOut = async () => {
    try {
      await api.POST("/api/auth/logout");
    } catch {
      /* signed out either way */
    }
    auth.signedIn = false;
    rememberRole(null);
    setUser(null);
    setNotice("You are signed out.");
    navigate("/signin", true);
  };

  if (path === "/signin") return <SignIn notice={notice} onSignedIn={signedIn} />;
  if (user === undefined) return <Loading what="your account" />;
  if (user === null) return <Loading what="the sign-in page" />;

  const therapist = PATIENT_ROLES.includes(user.role);
  let page;
  let m: Record<string, string> | null;
  if (!therapist && THERAPIST_PAGES.some((p) => path.startsWith(p))) {
    page = <NotForEngineers />;
  } else if (path === "/patients") page = <PatientList />;
  else if ((m = match("/patients/:id/progress", path))) page = <Progress patientId={Number(m.id)} />;
  else if ((m = match("/patients/:id", path))) page = <PatientPage key={m.id} patientId={Number(m.id)} />;
  else if (path === "/sessions/new") page = <NewSession patientId={Number(query.get("patient") ?? 0)} />;
  else if ((m = match("/sessions/:id/live", path))) page = <LiveSession key={m.id} sessionId={m.id} />;
  else if ((m = match("/sessions/:id", path))) page = <SessionReview key={m.id} sessionId={m.id} />;
  else if (path === "/engineering") page = <Engineering />;
  else if ((m = match("/engineering/rigs/:id", path))) page = <RigPage key={m.id} rigId={m.id} />;
  else if (path === "/audit") page = <AuditPage me={user} />;
  else if (path === "/users") page = <UsersPage me={user} />;
  else if (path === "/") page = <Loading what="your start page" />;
  else
    page = (
      <main>
        <h1>Page not found</h1>
        <p>
          There is no page at <code>{path}</code>. <a href="/">Go to the start page</a>.
        </p>
      </main>
    );

  return (
    <div class="shell" onClick={onLink}>
      <EStopBar />
      <header class="top">
        <a class="brand" href="/">
          rehab
        </a>
        <nav aria-label="Main">
          {therapist && <a href="/patients" aria-current={path.startsWith("/patients") ? "page" : undefined}>Patients</a>}
          <a href="/engineering" aria-current={path.startsWith("/engineering") ? "page" : undefined}>
            Rigs
          </a>
          {AUDIT_ROLES.includes(user.role) && (
            <a href="/audit" aria-current={path === "/audit" ? "page" : undefined}>
              Audit trail
            </a>
          )}
          {USER_ROLES.includes(user.role) && (
            <a href="/users" aria-current={path === "/users" ? "page" : undefined}>
              Users
            </a>
          )}
          <a href="/docs">API</a>
        </nav>
        <span class="who" data-testid="who">
          {user.full_name || user.username} ({user.role})
        </span>
        <button class="secondary" onClick={signOut} data-testid="signout" title="Ends every sign-in of this user, on every device">
          Sign out (all devices)
        </button>
      </header>
      <Guard path={path}>{page}</Guard>
    </div>
  );
}

const root = document.getElementById("app")!;
root.textContent = "";
render(<App />, root);
