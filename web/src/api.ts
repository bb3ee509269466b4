// The typed API client (generated from the server's /openapi.json) with the dashboard's
// conventions: the CSRF header on every change, every error turned into one readable
// message (RFC 9457 problem details, or FastAPI's older {detail} shape), and an expired
// sign-in sent back to the sign-in page.
import createClient, { type Middleware } from "openapi-fetch";
import type { components, paths } from "./api/schema";

export type Schemas = components["schemas"];
/** The JSON body of a GET's 200 answer (by path, so schema renames do not matter). */
type Ok<P extends keyof paths> = paths[P] extends { get: { responses: { 200: { content: { "application/json": infer T } } } } } ? T : never;
export type Patient = Ok<"/api/patients/{patient_id}">;
export type Session = Ok<"/api/sessions">[number];
export type SessionDetail = Ok<"/api/sessions/{session_id}">;
export type Rig = Ok<"/api/rigs/{rig_id}">;
export type Stage = Ok<"/api/stages/{stage_id}">;
export type User = Ok<"/api/auth/me">;
export type Audit = Ok<"/api/audit">[number];
export type Regions = Ok<"/api/regions">;

/** What names a refusal's cause for a machine: the problem's ``type`` and, for a refused
 * exercise, its ``code`` and the numbers it rests on (SI). */
export type ProblemCause = { type: string; code?: string; values?: Record<string, number | string> };

/** An error from the server, in words. */
export class ApiError extends Error {
  constructor(
    message: string,
    readonly status: number,
    /** A refusal's message per invalid field (the 422's ``errors``: field → words). */
    readonly fields: Record<string, string> = {},
    /** The problem's type, code and numbers, when the body says them. */
    readonly problem?: ProblemCause,
  ) {
    super(message);
  }
}

/** The problem's type, code and values of an error body (RFC 9457), if it has a type. */
export function causeOf(body: unknown): ProblemCause | undefined {
  if (!body || typeof body !== "object") return undefined;
  const b = body as Record<string, unknown>;
  if (typeof b.type !== "string") return undefined;
  const values = b.values && typeof b.values === "object" ? (b.values as Record<string, number | string>) : undefined;
  return { type: b.type, code: typeof b.code === "string" ? b.code : undefined, values };
}

/** The 422's ``errors`` of a body as field → message (the server's words). */
export function fieldsOf(body: unknown): Record<string, string> {
  const errors = body && typeof body === "object" ? (body as Record<string, unknown>).errors : undefined;
  const out: Record<string, string> = {};
  if (Array.isArray(errors))
    for (const e of errors as Record<string, unknown>[]) if (typeof e.field === "string" && typeof e.msg === "string" && !(e.field in out)) out[e.field] = e.msg;
  return out;
}

export function csrfToken(): string {
  const m = document.cookie.match(/(?:^|;\s*)rehab_csrf=([^;]+)/);
  return m ? decodeURIComponent(m[1]) : "";
}

/** Called when the server says the sign-in is gone (set by the app shell). */
export const auth = { onExpired: (_message: string) => {}, signedIn: false };

/** One line of text from any error body the server sends. */
export function messageOf(body: unknown, status: number): string {
  if (body && typeof body === "object") {
    const b = body as Record<string, unknown>;
    const detail = b.detail;
    const errors = (b.errors ?? (Array.isArray(detail) ? detail : undefined)) as unknown;
    if (Array.isArray(errors) && errors.length) {
      return errors
        .map((e) => {
          const o = e as Record<string, unknown>;
          const loc = String(Array.isArray(o.loc) ? o.loc.filter((x) => x !== "body").join(".") : (o.pointer ?? o.field ?? "")).replace(/_/g, " ");
          return `${loc ? `${loc}: ` : ""}${String(o.msg ?? o.detail ?? o.message ?? JSON.stringify(e))}`;
        })
        .join("; ");
    }
    if (typeof detail === "string" && detail) return detail;
    if (typeof b.title === "string" && b.title) return b.title;
  }
  if (typeof body === "string" && body) return body.slice(0, 300);
  return `the server answered ${status}`;
}

const conventions: Middleware = {
  onRequest({ request }) {
    if (!["GET", "HEAD", "OPTIONS"].includes(request.method)) request.headers.set("X-CSRF-Token", csrfToken());
    return request;
  },
  async onResponse({ response, request }) {
    if (response.ok) return response;
    let body: unknown;
    const text = await response.clone().text();
    try {
      body = JSON.parse(text);
    } catch {
      body = text;
    }
    const message = messageOf(body, response.status);
    if (response.status === 401 && !request.url.endsWith("/api/auth/login")) auth.onExpired(message);
    throw new ApiError(message, response.status, fieldsOf(body), causeOf(body));
  },
  onError({ error }) {
    if (error instanceof ApiError) return error;
    return new ApiError(`the server cannot be reached (${String(error)})`, 0);
  },
};

export const api = createClient<paths>({ baseUrl: "" });
api.use(conventions);

/** The data of an openapi-fetch answer (errors were already thrown by the middleware). */
export function data<T>(r: { data?: T; error?: unknown; response: Response }): T {
  if (r.data === undefined) {
    if (r.response.status === 204) return undefined as T;
    throw new ApiError(messageOf(r.error, r.response.status), r.response.status);
  }
  return r.data;
}

/** For the few endpoints whose answer is untyped JSON (series, progress). */
export async function getJson<T>(path: string): Promise<T> {
  let r: Response;
  try {
    r = await fetch(path, { credentials: "same-origin", headers: { Accept: "application/json" } });
  } catch (e) {
    throw new ApiError(`the server cannot be reached (${String(e)})`, 0);
  }
  if (!r.ok) {
    const text = await r.text();
    let body: unknown = text;
    try {
      body = JSON.parse(text);
    } catch {
      /* plain text */
    }
    const message = messageOf(body, r.status);
    if (r.status === 401) auth.onExpired(message);
    throw new ApiError(message, r.status);
  }
  return (await r.json()) as T;
}

/** POST JSON to a path the generated client may not know yet (new endpoints). */
export async function postJson<T>(path: string, body: unknown): Promise<T> {
  let r: Response;
  try {
    r = await fetch(path, {
      method: "POST",
      credentials: "same-origin",
      headers: { "Content-Type": "application/json", "X-CSRF-Token": csrfToken() },
      body: JSON.stringify(body ?? {}),
    });
  } catch (e) {
    throw new ApiError(`the server cannot be reached (${String(e)})`, 0);
  }
  const text = await r.text();
  let parsed: unknown = text;
  try {
    parsed = text ? JSON.parse(text) : undefined;
  } catch {
    /* plain text */
  }
  if (!r.ok) {
    const message = messageOf(parsed, r.status);
    if (r.status === 401) auth.onExpired(message);
    throw new ApiError(message, r.status);
  }
  return parsed as T;
}
