// The dashboard's shell: sign-in state, navigation, the emergency-stop bar, the routes.
import { render } from "preact";
import type { ComponentChildren } from "preact";
import { useEffect, useErrorBoundary, useState } from "preact/hooks";
import { api, auth, data, type User } from "./api";
import { match, navigate, onLink, useLocation } from "./router";
import { Confirm, Loading, PATIENT_ROLES, rememberRole } from "./ui";
import { SignIn } from "./pages/signin";
import { PatientList } from "./pages/patients";
import { PatientPage } from "./pages/patient";
import { NewSession } from "./pages/newsession";
import { LiveSession } from "./pages/live";
import { SessionReview } from "./pages/review";
import { Progress } from "./pages/progress";
import { Engineering, RigPage } from "./pages/engineering";
import { AUDIT_ROLES, AuditPage } from "./pages/audit";
import { USER_ROLES, UsersPage } from "./pages/users";
import { Display } from "./pages/display";
import { TOKEN_ROLES, TokensPage } from "./pages/tokens";
import "./style.css";
import { bindEstopKey, emergencyStop, pollRigs, rigsStore, runningRigs, startRigPolling, stopCapability, stopCause, useRigStatus, useRigs, type StopCapability } from "./rigs";
import { staleWarning } from "./rigstatus";

bindEstopKey(window);

/** The emergency stop a page keeps after its sign-in ended: the rigs it was showing
 * running, through the stop-only capability, until it expires. */
function StopOnlyBar({ kept }: { kept: StopCapability }) {
  const [result, setResult] = useState("");
  const [now, setNow] = useState(Date.now());
  useEffect(() => {
    const id = setInterval(() => setNow(Date.now()), 1000);
    return () => clearInterval(id);
  }, []);
  const live = now < kept.expires;
  const names = kept.rigs.join(", ");
  const until = new Date(kept.expires).toLocaleTimeString([], { hour: "2-digit", minute: "2-digit" });
  return (
    <section class="estop-bar stop-only" aria-label="Emergency stop" data-testid="stop-only-bar">
      {live &&
        kept.rigs.map((id) => (
          <button type="button" key={id} class="estop" data-testid={`estop-${id}`} title="Emergency stop (keyboard: Alt+E)" onClick={async () => setResult((await emergencyStop(id, kept.token)).text)}>
            EMERGENCY STOP {id}
          </button>
        ))}
      <span class="stop-only-note" data-testid="stop-only-note">
        {live
          ? `Signed out: this page keeps the emergency stop of ${names} until ${until}, and can do nothing else. Sign in for Stop and the live view.`
          : `The emergency stop this page kept after signing out has expired: sign in to stop ${names}.`}
      </span>
      {result && (
        <span class="estop-result" role="status" data-testid="estop-result">
          {result}
        </span>
      )}
    </section>
  );
}

/** What the therapist answered before a reset (kept as the audit row's reason). */
const RESET_ANSWERS = {
  checked: "reset from the dashboard: the therapist confirmed they checked the patient",
  empty: "reset from the dashboard: the therapist confirmed no patient is on the rig",
} as const;

/** Rigs latched in an emergency or safety stop: why they cannot be used (the rig's own
 * cause), and Reset, which first asks whether the patient was checked (any staff member
 * may reset; the server audits it with the answer). */
function LatchedRigs() {
  const rigs = useRigs();
  const [msg, setMsg] = useState<Record<string, string>>({});
  const [asking, setAsking] = useState<string | null>(null);
  const latched = rigs.filter((r) => r.online && (r.state === "estop" || r.state === "stopped"));
  if (!latched.length) return null;
  const reset = async (rigId: string, answer: keyof typeof RESET_ANSWERS) => {
    setAsking(null);
    setMsg((m) => ({ ...m, [rigId]: "resetting…" }));
    try {
      const r = data(await api.POST("/api/rigs/{rig_id}/reset", { params: { path: { rig_id: rigId } }, body: { reason: RESET_ANSWERS[answer] } }));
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
          {!(r.state === "estop" && stopCause(r).toLowerCase() === "emergency stop") && (
            // an emergency stop's cause is the press itself: not said twice
            <span data-testid={`stop-cause-${r.id}`}>({stopCause(r) ? `cause: ${stopCause(r)}` : "the rig reported no cause"}) </span>
          )}
          — check the patient, then Reset. It cannot start a session until then.{" "}
          <button type="button" class="secondary" onClick={() => setAsking(r.id)} data-testid={`reset-${r.id}`}>
            Reset {r.id}
          </button>{" "}
          {msg[r.id] && <span>{msg[r.id]}</span>}
        </p>
      ))}
      {asking && (
        <Confirm
          title={`Reset ${asking}?`}
          testId="reset-confirm"
          cancel="Not yet"
          onCancel={() => setAsking(null)}
          actions={
            <>
              <button type="button" onClick={() => reset(asking, "empty")} data-testid="reset-no-patient">
                No patient is on the rig: reset
              </button>
              <button type="button" onClick={() => reset(asking, "checked")} data-testid="reset-checked">
                Yes, I checked the patient: reset
              </button>
            </>
          }
        >
          <p>
            Have you checked the patient on {asking}? The arm should be supported and comfortable, the hand free of the handle or safely on it, with no pain. After the reset the rig can start a new session.
          </p>
          <p class="muted">Your answer is kept in the audit trail.</p>
        </Confirm>
      )}
    </div>
  );
}

/** The warning in words when the rigs' status is stale (no successful poll for 3 s, see
 * rigstatus.ts): under the emergency-stop buttons while a rig is shown running, or alone
 * in the bar's place when none is (then this page could be missing a rig's button). */
function RigStatusWarning({ running, alone }: { running: string[]; alone?: boolean }) {
  const { status, now } = useRigStatus();
  const words = staleWarning(status, now, running);
  if (!words) return null;
  return (
    <p class={alone ? "rig-stale alone" : "rig-stale"} role="alert" data-testid="rig-status-stale">
      {words}
    </p>
  );
}

function EStopBar() {
  const rigs = useRigs();
  const [result, setResult] = useState("");
  const running = rigs.filter((r) => r.online && r.state === "running");
  if (!running.length && !result)
    return (
      <>
        <RigStatusWarning running={[]} alone />
        <LatchedRigs />
      </>
    );
  return (
    <>
    <section class="estop-bar" aria-label="Emergency stop">
      {running.map((r) => (
        <button
          type="button"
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
          <button type="button" class="link" onClick={() => setResult("")}>
            dismiss
          </button>
        </span>
      )}
      <RigStatusWarning running={running.map((r) => r.id)} />
    </section>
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
          <button type="button" onClick={() => location.reload()}>Reload the page</button> <a href="/">Go to the start page</a>
        </p>
      </main>
    );
  return <>{children}</>;
}

const THERAPIST_PAGES = ["/patients", "/sessions"];

/** The routes: an exact path, or a pattern with ":name" parts (see router.match), and its page. */
const ROUTES: [string, (m: Record<string, string>, query: URLSearchParams, user: User) => ComponentChildren][] = [
  ["/patients", () => <PatientList />],
  ["/patients/:id/progress", (m) => <Progress patientId={Number(m.id)} />],
  ["/patients/:id", (m) => <PatientPage key={m.id} patientId={Number(m.id)} />],
  ["/sessions/new", (_, query) => <NewSession patientId={Number(query.get("patient") ?? 0)} />],
  ["/sessions/:id/live", (m) => <LiveSession key={m.id} sessionId={m.id} />],
  ["/sessions/:id", (m) => <SessionReview key={m.id} sessionId={m.id} />],
  ["/engineering", () => <Engineering />],
  ["/engineering/rigs/:id", (m) => <RigPage key={m.id} rigId={m.id} />],
  ["/audit", (_, __, user) => <AuditPage me={user} />],
  ["/users", (_, __, user) => <UsersPage me={user} />],
  ["/tokens", (_, __, user) => <TokensPage me={user} />],
  ["/", () => <Loading what="your start page" />],
];

/** The page at a path: the first route that matches, or "Page not found". */
function pageAt(path: string, query: URLSearchParams, user: User): ComponentChildren {
  for (const [pattern, page] of ROUTES) {
    const m = pattern.includes(":") ? match(pattern, path) : path === pattern ? {} : null;
    if (m) return page(m, query, user);
  }
  return (
    <main>
      <h1>Page not found</h1>
      <p>
        There is no page at <code>{path}</code>. <a href="/">Go to the start page</a>.
      </p>
    </main>
  );
}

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
  // The emergency stop kept when the sign-in ends, and the question before signing out.
  const [kept, setKept] = useState<StopCapability | null>(null);
  const [leaving, setLeaving] = useState<{ id: string; who: string }[] | null>(null);

  useEffect(() => {
    auth.onExpired = (message) => {
      if (location.pathname === "/signin") return;
      const wasSignedIn = auth.signedIn;
      auth.signedIn = false;
      keepEstop();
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
    return startRigPolling();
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
    setKept(null);
    const asked = query.get("next");
    // Only a page of this site ("/…", never "//host/…", which names another site).
    const next = asked?.startsWith("/") && !asked.startsWith("//") && !asked.startsWith("/\\") ? asked : null;
    // The 3D view is the server's own page, not one of the dashboard's: load it.
    if (next?.startsWith("/viewer/")) return location.assign(next);
    navigate(next && !next.startsWith("/signin") ? next : u.role === "engineer" ? "/engineering" : "/patients", true);
  };

  /** Keep the emergency stop of the rigs the bar shows running, if the capability covers
   * them; no capability is renewed without a sign-in. */
  const keepEstop = () => {
    const held = stopCapability.held;
    stopCapability.held = null;
    delete document.documentElement.dataset.stopOnly;
    const rigs = held ? runningRigs().filter((r) => held.rigs.includes(r)) : [];
    if (held && rigs.length && Date.now() < held.expires) setKept({ ...held, rigs });
  };

  /** Sign out, but first ask when a rig runs a session this user started (naming the rig
   * and the patient): Stop and the live page need a sign-in. */
  const askSignOut = async () => {
    if (!user) return;
    const mine: { id: string; who: string }[] = [];
    for (const r of rigsStore.rigs.value.filter((x) => x.online && x.state === "running")) {
      if (!r.session_id) continue;
      try {
        const s = data(await api.GET("/api/sessions/{session_id}", { params: { path: { session_id: r.session_id } } }));
        if (s.created_by === user.username) mine.push({ id: r.id, who: s.patient_name ? `${s.patient_name} (${s.patient_code})` : "a patient" });
      } catch {
        mine.push({ id: r.id, who: "a patient (who started it could not be checked)" });
      }
    }
    if (mine.length) setLeaving(mine);
    else void signOut();
  };

  const signOut = async () => {
    setLeaving(null);
    keepEstop();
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

  const keptBar = kept && !user ? <StopOnlyBar kept={kept} /> : null;
  if (path === "/signin")
    return (
      <>
        {keptBar}
        <SignIn notice={notice} onSignedIn={signedIn} />
      </>
    );
  if (user === undefined) return <Loading what="your account" />;
  if (user === null)
    return (
      <>
        {keptBar}
        <Loading what="the sign-in page" />
      </>
    );

  const therapist = PATIENT_ROLES.includes(user.role);
  const who = `${user.full_name || user.username} (${user.role})`;
  const page = !therapist && THERAPIST_PAGES.some((p) => path.startsWith(p)) ? <NotForEngineers /> : pageAt(path, query, user);

  return (
    // biome-ignore lint/a11y/useKeyWithClickEvents lint/a11y/noStaticElementInteractions: delegates the clicks of the <a> links inside (router.onLink); Enter on a focused link fires the same click, so the keyboard is served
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
          {TOKEN_ROLES.includes(user.role) && (
            <a href="/tokens" aria-current={path === "/tokens" ? "page" : undefined} title="API tokens for scripts">
              Tokens
            </a>
          )}
          <a href="/docs">API</a>
        </nav>
        <div class="account">
          <span class="who" data-testid="who" title={who}>
            {who}
          </span>
          <button type="button" class="secondary" onClick={askSignOut} data-testid="signout" title="Ends every sign-in of this user, on every device">
            Sign out (all devices)
          </button>
        </div>
      </header>
      {leaving && (
        <Confirm
          title={leaving.length === 1 ? "A session you started is still running" : "Sessions you started are still running"}
          testId="signout-warning"
          cancel="Stay signed in"
          onCancel={() => setLeaving(null)}
          actions={
            <button type="button" class="danger" onClick={() => void signOut()} data-testid="signout-anyway">
              Sign out anyway
            </button>
          }
        >
          {leaving.map((r) => (
            <p key={r.id} data-testid={`signout-running-${r.id}`}>
              <strong>{r.id}</strong> is running the session of {r.who}.
            </p>
          ))}
          <p>
            Signing out ends your sign-in on every device: Stop, the live page and a_h changes need it. This page and your other open pages keep only the emergency stop of{" "}
            {leaving.map((r) => r.id).join(", ")} for up to {Math.round((stopCapability.held?.lifetime ?? 900) / 60)} minutes.
          </p>
        </Confirm>
      )}
      <Guard path={path}>{page}</Guard>
    </div>
  );
}

const root = document.getElementById("app");
if (!root) throw new Error("index.html has no element with id app");
root.textContent = "";
// The patient's screen signs nobody in: display-only, by its own capability.
render(location.pathname === "/display" || location.pathname.startsWith("/display/") ? <Display /> : <App />, root);
