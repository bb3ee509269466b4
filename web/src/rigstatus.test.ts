import { describe, expect, it } from "vitest";
import { ageWords, failureWords, nextPollIn, pollFailed, pollStarted, pollSucceeded, staleFor, staleWarning } from "./rigstatus";

const T0 = 1_000_000;
const down = "the server cannot be reached (TypeError: Failed to fetch)";

describe("the poll's schedule", () => {
  it("polls every second while it succeeds", () => {
    expect(nextPollIn(0)).toBe(1000);
  });
  it("retries after 0.5 s, 1 s, then every 2 s, and never stops", () => {
    expect([1, 2, 3, 4, 50, 10_000].map(nextPollIn)).toEqual([500, 1000, 2000, 2000, 2000, 2000]);
  });
  it("counts failures in a row and starts again from a success", () => {
    let s = pollStarted(T0);
    s = pollFailed(pollFailed(s, down), down);
    expect([s.failures, s.error]).toEqual([2, down]);
    s = pollSucceeded(s, T0 + 4000);
    expect(s).toEqual({ since: T0, lastOk: T0 + 4000, error: null, failures: 0 });
  });
});

describe("staleness", () => {
  const ok = pollSucceeded(pollStarted(T0), T0);
  it("is fresh until 3 s after the last success, stale from then on", () => {
    expect(staleFor(ok, T0 + 2999)).toBeNull();
    expect(staleFor(ok, T0 + 3000)).toBe(3000);
    expect(staleFor(pollFailed(ok, down), T0 + 6400)).toBe(6400);
  });
  it("counts from the start of polling when no poll succeeded yet", () => {
    expect(staleFor(pollStarted(T0), T0 + 2000)).toBeNull();
    expect(staleFor(pollStarted(T0), T0 + 3500)).toBe(3500);
  });
  it("is fresh again as soon as a poll succeeds", () => {
    expect(staleFor(pollSucceeded(pollFailed(ok, down), T0 + 9000), T0 + 9000)).toBeNull();
  });
});

describe("the words", () => {
  it("say the server's status code with its message, and a client error as it is", () => {
    expect(failureWords("Service Unavailable", 503)).toBe("the server answered 503 (Service Unavailable)");
    expect(failureWords("the server answered 502", 502)).toBe("the server answered 502");
    expect(failureWords(down, 0)).toBe(down);
  });
  it("give the age in seconds, then minutes", () => {
    expect([0, 999, 6400, 59_999, 65_000, 600_000, 725_000].map(ageWords)).toEqual(["0 s", "0 s", "6 s", "59 s", "1 min 5 s", "10 min", "12 min"]);
  });
  it("warn under a running rig's bar that its button still sends", () => {
    const s = pollFailed(pollSucceeded(pollStarted(T0), T0), down);
    expect(staleWarning(s, T0 + 2000, ["rig-1"])).toBeNull();
    expect(staleWarning(s, T0 + 6200, ["rig-1"])).toBe(
      "Rig status not updated for 6 s: the server cannot be reached (TypeError: Failed to fetch). The emergency stop button still sends (each press says whether the server confirmed it); check the robot.",
    );
    expect(staleWarning(s, T0 + 6200, ["rig-1", "rig-2"])).toContain("The emergency stop buttons still send");
  });
  it("warn with no rig running that a rig started since has no button here", () => {
    const s = pollSucceeded(pollStarted(T0), T0);
    expect(staleWarning(s, T0 + 4000, [])).toBe(
      "Rig status not updated for 4 s: the server has not answered. A rig started since would have no emergency stop button here; check the robots.",
    );
  });
  it("say 'not loaded' when no poll ever succeeded", () => {
    expect(staleWarning(pollFailed(pollStarted(T0), down), T0 + 3000, [])).toMatch(/^Rig status not loaded for 3 s: the server cannot be reached/);
  });
});
