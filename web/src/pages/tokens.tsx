// API tokens for scripts (engineers and admins): create one with an expiry (90 days unless
// changed), see its secret once and copy it, list them, revoke one after a question.
// The server's GET/POST /api/auth/tokens and DELETE /api/auth/tokens/{token_id}
// (server/auth/router.py): a token acts as the user who created it.
import { useRef, useState } from "preact/hooks";
import { ApiError, api, data, type Schemas, type User } from "../api";
import { Confirm, ErrorBox, Loading, fmtDate, inView, useLoad } from "../ui";
import { NotAllowed } from "./notallowed";

type Token = Schemas["TokenOut"];
type Created = Schemas["TokenCreated"];

/** Roles the tokens page is for (its link in the navigation, the page itself). */
export const TOKEN_ROLES: readonly string[] = ["admin", "engineer"];
/** The expiry a new token gets unless it is changed (days). */
export const DEFAULT_TOKEN_DAYS = 90;
/** The longest expiry the server accepts (TokenCreate.expires_in_days). */
const MAX_DAYS = 3650;

/** A token's state in words: revoked, expired (by this browser's clock) or active. */
export function tokenState(t: Token, now = Date.now()): "revoked" | "expired" | "active" {
  if (t.revoked) return "revoked";
  if (t.expires_at && new Date(t.expires_at).getTime() <= now) return "expired";
  return "active";
}

/** The day `days` from now, as a date a person reads ("22 Mar 2027"). */
function dayIn(days: number): string {
  return new Date(Date.now() + days * 86_400_000).toLocaleDateString(undefined, { dateStyle: "medium" });
}

/** Copy `text`: the Clipboard API where the page may use it (https, localhost), else the
 * selected field's text by the older copy command (a tablet on the clinic's http address). */
async function copyText(text: string, field: HTMLInputElement | null): Promise<boolean> {
  try {
    if (navigator.clipboard && window.isSecureContext) {
      await navigator.clipboard.writeText(text);
      return true;
    }
  } catch {
    /* refused: try the field */
  }
  if (!field) return false;
  field.focus();
  field.select();
  return document.execCommand("copy");
}

/** The new token's secret, shown once, with a copy button. */
function Secret({ created, onDone }: { created: Created; onDone: () => void }) {
  const [copied, setCopied] = useState<"" | "yes" | "no">("");
  const field = useRef<HTMLInputElement>(null);
  return (
    <section class="card secret" data-testid="token-secret" ref={inView}>
      <h2>Token “{created.name}” is created</h2>
      <p>
        <strong>Copy it now: it is shown only this once.</strong> The server keeps only a fingerprint of it; if it is lost, revoke it and create another.
      </p>
      <div class="row">
        <input
          class="grow token-value"
          readOnly
          value={created.token}
          aria-label="The new token"
          data-testid="token-value"
          ref={field}
          onFocus={(e) => e.currentTarget.select()}
        />
        <button type="button"
          onClick={async () => setCopied((await copyText(created.token, field.current)) ? "yes" : "no")}
          data-testid="token-copy"
        >
          Copy
        </button>
      </div>
      <p role="status" data-testid="token-copied">
        {copied === "yes" ? "Copied to the clipboard." : copied === "no" ? "This browser would not copy it: select the text and copy it yourself." : ""}
      </p>
      <p class="muted">
        {created.expires_at ? `It expires on ${fmtDate(created.expires_at)}.` : "It never expires."} Send it as <code>Authorization: Bearer …</code>; it acts as you.
      </p>
      <button type="button" class="secondary" onClick={onDone} data-testid="token-secret-done">
        I have stored it: hide it
      </button>
    </section>
  );
}

function NewToken({ onCreated }: { onCreated: (t: Created) => void }) {
  const [name, setName] = useState("");
  const [days, setDays] = useState(String(DEFAULT_TOKEN_DAYS));
  const [error, setError] = useState<unknown>(null);
  const [fields, setFields] = useState<Record<string, string>>({});
  const [busy, setBusy] = useState(false);
  const n = Number(days);
  const daysOk = Number.isInteger(n) && n >= 1 && n <= MAX_DAYS;
  const submit = async (e: Event) => {
    e.preventDefault();
    setError(null);
    setFields({});
    const problems: Record<string, string> = {};
    if (!name.trim()) problems.name = "Enter a name that says what the token is for.";
    if (!daysOk) problems.expires_in_days = `Enter a whole number of days from 1 to ${MAX_DAYS}.`;
    if (Object.keys(problems).length) return setFields(problems);
    setBusy(true);
    try {
      const t = data(await api.POST("/api/auth/tokens", { body: { name: name.trim(), expires_in_days: n } }));
      setName("");
      setDays(String(DEFAULT_TOKEN_DAYS));
      onCreated(t);
    } catch (err) {
      if (err instanceof ApiError && Object.keys(err.fields).length) setFields(err.fields);
      else setError(err);
    } finally {
      setBusy(false);
    }
  };
  return (
    <form class="card" data-testid="token-form" onSubmit={submit} noValidate>
      <h2>Create a token</h2>
      <div class="form-grid">
        <label>
          Name
          <input value={name} maxLength={100} autoComplete="off" placeholder="e.g. nightly export" onInput={(e) => {
              setName(e.currentTarget.value);
              setFields(({ name: _, ...rest }) => rest);
            }} aria-invalid={fields.name ? true : undefined} />
          {fields.name && (
            <span class="error" role="alert" data-testid="token-name-error">
              {fields.name}
            </span>
          )}
        </label>
        <label>
          Expires in (days)
          <input type="number" min={1} max={MAX_DAYS} step={1} value={days} onInput={(e) => {
              setDays(e.currentTarget.value);
              setFields(({ expires_in_days: _, ...rest }) => rest);
            }} aria-invalid={fields.expires_in_days ? true : undefined} data-testid="token-days" />
          {fields.expires_in_days ? (
            <span class="error" role="alert" data-testid="token-days-error">
              {fields.expires_in_days}
            </span>
          ) : (
            <span class="muted" data-testid="token-expiry">
              {daysOk ? `expires on ${dayIn(n)}` : ""}
            </span>
          )}
        </label>
      </div>
      <ErrorBox error={error} />
      <p>
        <button type="submit" disabled={busy}>
          {busy ? "Creating…" : "Create token"}
        </button>
      </p>
    </form>
  );
}

export function TokensPage({ me }: { me: User }) {
  const allowed = TOKEN_ROLES.includes(me.role);
  const tokens = useLoad(async () => (allowed ? data(await api.GET("/api/auth/tokens")) : []), [allowed]);
  const [created, setCreated] = useState<Created | null>(null);
  const [asking, setAsking] = useState<Token | null>(null);
  const [status, setStatus] = useState("");
  const [rowError, setRowError] = useState<unknown>(null);
  if (!allowed)
    return <NotAllowed what="API tokens are for engineers and administrators." role={me.role} />;

  const revoke = async (t: Token) => {
    setAsking(null);
    setRowError(null);
    try {
      data(await api.DELETE("/api/auth/tokens/{token_id}", { params: { path: { token_id: t.id } } }));
      setStatus(`“${t.name}” is revoked: scripts using it are refused from now on.`);
      if (created?.id === t.id) setCreated(null);
      tokens.reload();
    } catch (e) {
      setRowError(e);
    }
  };
  const rows = [...(tokens.value ?? [])].sort((a, b) => b.created_at.localeCompare(a.created_at));

  return (
    <main>
      <h1>API tokens</h1>
      <p class="lead">Tokens let your scripts use the API as you ({me.username}). Create one per script, give it an expiry, and revoke it when the script is retired.</p>
      {status && (
        <p class="notice" role="status" data-testid="token-status">
          {status}
        </p>
      )}
      {created && <Secret created={created} onDone={() => setCreated(null)} />}
      <NewToken
        onCreated={(t) => {
          setStatus("");
          setCreated(t);
          tokens.reload();
        }}
      />
      <h2>Your tokens</h2>
      <ErrorBox error={tokens.error} />
      <ErrorBox error={rowError} />
      {tokens.loading && !tokens.value ? (
        <Loading what="your tokens" />
      ) : !rows.length ? (
        <p class="muted" data-testid="tokens-none">
          You have no tokens yet.
        </p>
      ) : (
        <div class="table-wrap">
          <table class="list" data-testid="tokens-table">
            <thead>
              <tr>
                <th>Name</th>
                <th>Starts with</th>
                <th>Created</th>
                <th>Last used</th>
                <th>Expires</th>
                <th>Status</th>
                <th />
              </tr>
            </thead>
            <tbody>
              {rows.map((t) => {
                const state = tokenState(t);
                return (
                  <tr key={t.id} data-testid={`token-${t.id}`}>
                    <td>{t.name}</td>
                    <td>
                      <code>{t.prefix}…</code>
                    </td>
                    <td>{fmtDate(t.created_at)}</td>
                    <td>{t.last_used_at ? fmtDate(t.last_used_at) : <span class="muted">never</span>}</td>
                    <td>{t.expires_at ? fmtDate(t.expires_at) : "never"}</td>
                    <td data-testid={`token-state-${t.id}`}>{state === "active" ? "active" : <strong class="down">{state}</strong>}</td>
                    <td>
                      {state === "active" && (
                        <button type="button" class="secondary" onClick={() => setAsking(t)} data-testid={`token-revoke-${t.id}`}>
                          Revoke
                        </button>
                      )}
                    </td>
                  </tr>
                );
              })}
            </tbody>
          </table>
        </div>
      )}
      {asking && (
        <Confirm
          title={`Revoke “${asking.name}”?`}
          testId="revoke-confirm"
          cancel="Keep it"
          onCancel={() => setAsking(null)}
          actions={
            <button type="button" class="danger" onClick={() => void revoke(asking)} data-testid="revoke-confirm-yes">
              Revoke it
            </button>
          }
        >
          <p>
            Every script that uses the token starting <code>{asking.prefix}…</code> is refused from then on. This cannot be undone: a new token would have to be created and put in the script.
          </p>
        </Confirm>
      )}
    </main>
  );
}
