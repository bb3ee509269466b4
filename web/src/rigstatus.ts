// How fresh the rigs' status is (the poll behind the emergency-stop bar and the rig pickers):
// when it last succeeded, its last error, when to poll next, and the warning in words that
// the bar shows when the status is stale. Pure: the time is always passed in.

/** A poll every second while the last one succeeded. */
export const POLL_EVERY_MS = 1000;
/** A failed poll is retried after 0.5 s, then 1 s, then every 2 s for as long as it fails
 * (never given up): a single lost answer is made good before anyone sees a warning, and a
 * server that is down is not hammered by every open tab. */
export const RETRY_MS = [500, 1000, 2000] as const;
/** A poll with no answer after this long counts as failed (and is retried). */
export const POLL_TIMEOUT_MS = 2500;
/** The status is stale, and the bar says so, 3 s after the last successful poll: at one poll
 * a second that is two missed polls and a failed retry, longer than a busy server's slow
 * answer, and short enough that a therapist looking at the bar is not misled for long. */
export const STALE_AFTER_MS = 3000;

/** What the poll knows of itself (times in ms on the page's clock, `Date.now()`). */
export type PollStatus = {
  /** When polling began (the age of a status never loaded counts from here). */
  since: number;
  /** When a poll last succeeded (null: none yet). */
  lastOk: number | null;
  /** The last failed poll's reason in words (null after a success). */
  error: string | null;
  /** Failed polls in a row. */
  failures: number;
};

export function pollStarted(now: number): PollStatus {
  return { since: now, lastOk: null, error: null, failures: 0 };
}

export function pollSucceeded(s: PollStatus, now: number): PollStatus {
  return { ...s, lastOk: now, error: null, failures: 0 };
}

export function pollFailed(s: PollStatus, reason: string): PollStatus {
  return { ...s, error: reason, failures: s.failures + 1 };
}

/** How long to wait before the next poll, after `failures` failed polls in a row. */
export function nextPollIn(failures: number): number {
  if (failures <= 0) return POLL_EVERY_MS;
  return RETRY_MS[Math.min(failures, RETRY_MS.length) - 1];
}

/** How old the status is when it is stale (ms since the last success, or since polling
 * began if none succeeded), else null. */
export function staleFor(s: PollStatus, now: number): number | null {
  const age = now - (s.lastOk ?? s.since);
  return age >= STALE_AFTER_MS ? age : null;
}

/** A failed poll's reason: the client's message (status 0: no answer at all, already in
 * words), or the server's answer with its status code. */
export function failureWords(message: string, status: number): string {
  if (status <= 0 || /^the server answered \d+$/.test(message)) return message;
  return `the server answered ${status} (${message})`;
}

/** "6 s", "59 s", "1 min 5 s", "12 min". */
export function ageWords(ms: number): string {
  const s = Math.max(0, Math.floor(ms / 1000));
  if (s < 60) return `${s} s`;
  const min = Math.floor(s / 60);
  return min < 10 && s % 60 ? `${min} min ${s % 60} s` : `${min} min`;
}

/** The warning under the emergency-stop bar when the status is stale, else null. With a
 * rig shown running its buttons still send (each press reports whether the server
 * confirmed it); with none, a rig started since would have no button on this page. */
export function staleWarning(s: PollStatus, now: number, running: readonly string[]): string | null {
  const age = staleFor(s, now);
  if (age === null) return null;
  const what = s.lastOk === null ? "Rig status not loaded" : "Rig status not updated";
  const why = s.error ?? "the server has not answered";
  const advice = running.length
    ? `The emergency stop ${running.length === 1 ? "button still sends" : "buttons still send"} (each press says whether the server confirmed it); check the robot.`
    : "A rig started since would have no emergency stop button here; check the robots.";
  return `${what} for ${ageWords(age)}: ${why}. ${advice}`;
}
