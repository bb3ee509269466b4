// The users (admins only: GET/POST/PATCH /api/users): list, create, change role or active.
import { useState } from "preact/hooks";
import { api, data, type Schemas, type User } from "../api";
import { ErrorBox, Loading, forbidden, useLoad } from "../ui";
import { NotAllowed } from "./notallowed";

type Role = Schemas["Role"];

/** Roles that may list and create users: server/auth/router.py's ``Admin`` dependency. */
export const USER_ROLES: readonly string[] = ["admin"];

const ROLES: Role[] = ["therapist", "engineer", "admin"];

function NewUser({ onCreated }: { onCreated: (u: User) => void }) {
  const [username, setUsername] = useState("");
  const [fullName, setFullName] = useState("");
  const [role, setRole] = useState<Role>("therapist");
  const [password, setPassword] = useState("");
  const [error, setError] = useState<unknown>(null);
  const [busy, setBusy] = useState(false);
  const submit = async (e: Event) => {
    e.preventDefault();
    setError(null);
    if (!username.trim()) return setError(new Error("Enter a username."));
    if (!password) return setError(new Error("Enter an initial password."));
    setBusy(true);
    try {
      const u = data(await api.POST("/api/users", { body: { username: username.trim(), full_name: fullName.trim(), role, password } }));
      setUsername("");
      setFullName("");
      setPassword("");
      setRole("therapist");
      onCreated(u);
    } catch (err) {
      setError(err);
    } finally {
      setBusy(false);
    }
  };
  return (
    <form class="card" data-testid="user-form" onSubmit={submit}>
      <h2>Create a user</h2>
      <div class="form-grid">
        <label>
          Username
          <input value={username} autoComplete="off" onInput={(e) => setUsername(e.currentTarget.value)} />
        </label>
        <label>
          Full name
          <input value={fullName} autoComplete="off" onInput={(e) => setFullName(e.currentTarget.value)} />
        </label>
        <label>
          Role
          <select value={role} onChange={(e) => setRole(e.currentTarget.value as Role)}>
            {ROLES.map((r) => (
              <option key={r} value={r}>
                {r}
              </option>
            ))}
          </select>
        </label>
        <label>
          Initial password
          <input type="password" value={password} autoComplete="new-password" onInput={(e) => setPassword(e.currentTarget.value)} />
        </label>
      </div>
      <p class="muted">Hand the initial password over in person; the user should change it at their first sign-in.</p>
      <ErrorBox error={error} />
      <button type="submit" disabled={busy}>
        {busy ? "Creating…" : "Create the user"}
      </button>
    </form>
  );
}

export function UsersPage({ me }: { me: User }) {
  const allowed = USER_ROLES.includes(me.role);
  const users = useLoad(async () => (allowed ? data(await api.GET("/api/users")) : []), [allowed]);
  const [created, setCreated] = useState("");
  const [rowError, setRowError] = useState<unknown>(null);
  if (!allowed) return <NotAllowed what="The users page is for administrators." role={me.role} />;
  if (forbidden(users.error)) return <NotAllowed what="The server refused to list the users." role={me.role} />;

  const setActive = async (u: User, active: boolean) => {
    setRowError(null);
    if (!active && !confirm(`Deactivate ${u.username}? Every sign-in of theirs ends now.`)) return;
    try {
      data(await api.PATCH("/api/users/{user_id}", { params: { path: { user_id: u.id } }, body: { active } }));
      setCreated(`${u.username} is ${active ? "active again" : "deactivated"}.`);
      users.reload();
    } catch (e) {
      setRowError(e);
    }
  };

  return (
    <main>
      <h1>Users</h1>
      <p class="lead">Everyone who can sign in, with their role. Every change here is in the audit trail.</p>
      {created && (
        <p class="notice" role="status" data-testid="user-status">
          {created}
        </p>
      )}
      <ErrorBox error={users.error} />
      <ErrorBox error={rowError} />
      {users.loading && !users.value ? (
        <Loading what="the users" />
      ) : (
        <div class="table-wrap">
          <table class="list" data-testid="users-table">
            <thead>
              <tr>
                <th>Username</th>
                <th>Name</th>
                <th>Role</th>
                <th>Status</th>
                <th />
              </tr>
            </thead>
            <tbody>
              {(users.value ?? []).map((u) => (
                <tr key={u.id} data-testid={`user-${u.username}`}>
                  <td>{u.username}</td>
                  <td>{u.full_name || <span class="muted">—</span>}</td>
                  <td>{u.role}</td>
                  <td>{u.active ? "active" : <strong class="down">deactivated</strong>}</td>
                  <td>
                    {u.id === me.id ? (
                      <span class="muted">you</span>
                    ) : (
                      <button type="button" class="secondary" onClick={() => setActive(u, !u.active)}>
                        {u.active ? "Deactivate" : "Reactivate"}
                      </button>
                    )}
                  </td>
                </tr>
              ))}
            </tbody>
          </table>
        </div>
      )}
      <NewUser
        onCreated={(u) => {
          setCreated(`${u.username} (${u.role}) is created.`);
          users.reload();
        }}
      />
    </main>
  );
}
