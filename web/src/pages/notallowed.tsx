// A page refused to the user's role, in words.
/** A page refused to the user's role, in words (no request of the page is made). */
export function NotAllowed({ what, role }: { what: string; role: string }) {
  return (
    <main>
      <h1>Not allowed</h1>
      <p class="error" role="alert" data-testid="not-allowed">
        {what} Your account's role ({role}) is not allowed to open it; ask an administrator.
      </p>
      <p>
        <a href="/">Go to the start page</a>
      </p>
    </main>
  );
}

