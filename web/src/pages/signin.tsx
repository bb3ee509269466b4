// Sign in. A notice explains why the user is here (expired sign-in, signed out).
import { useState } from "preact/hooks";
import { api, data, type User } from "../api";
import { ErrorBox } from "../ui";

/** A path as a person names the page: "the 3D view of rig-1", else the path itself. */
function pageName(path: string): string {
  const live = /^\/viewer\/([^/?#]+)\/?$/.exec(path);
  if (live && live[1] !== "session") return `the 3D view of ${decodeURIComponent(live[1])}`;
  if (/^\/viewer\/session\/[^/?#]+\/?$/.test(path)) return "the 3D replay of a session";
  return path;
}

export function SignIn({ notice, onSignedIn }: { notice: string; onSignedIn: (u: User) => void }) {
  const [username, setUsername] = useState("");
  const [password, setPassword] = useState("");
  const [error, setError] = useState<unknown>(null);
  const [busy, setBusy] = useState(false);
  const next = new URLSearchParams(location.search).get("next");

  const submit = async (e: Event) => {
    e.preventDefault();
    setBusy(true);
    setError(null);
    try {
      const r = data(await api.POST("/api/auth/login", { body: { username, password } }));
      onSignedIn(r.user);
    } catch (err) {
      setError(err);
    } finally {
      setBusy(false);
    }
  };

  return (
    <main class="signin">
      <h1>rehab — sign in</h1>
      <p class="lead">The therapist's dashboard for the assist-as-needed rehabilitation rigs.</p>
      {notice && (
        <p class="notice" role="status" data-testid="signin-notice">
          {notice}
        </p>
      )}
      {!notice && next && next !== "/" && (
        <p class="notice" role="status" data-testid="signin-notice">
          Please sign in to open {pageName(next)}.
        </p>
      )}
      <form onSubmit={submit} aria-label="Sign in">
        <label>
          Username
          {/* biome-ignore lint/a11y/noAutofocus: the sign-in page has one task, and the therapist types at once (a keyboard user need not Tab past the emergency-stop bar first) */}
          <input name="username" autoComplete="username" required value={username} onInput={(e) => setUsername(e.currentTarget.value)} autoFocus />
        </label>
        <label>
          Password
          <input name="password" type="password" autoComplete="current-password" required value={password} onInput={(e) => setPassword(e.currentTarget.value)} />
        </label>
        <ErrorBox error={error} />
        <button type="submit" disabled={busy}>
          {busy ? "Signing in…" : "Sign in"}
        </button>
      </form>
    </main>
  );
}
