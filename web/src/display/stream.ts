// The patient's screen's stream (server/display/router.py): server-sent events read with
// fetch, because the display-only capability travels in a header (EventSource cannot set
// one, and an address would put it in the server's logs). Reconnects by itself; a refusal
// (401/403: unpaired, expired, another rig's) ends it.
import { messageOf } from "../api";

export const DISPLAY_HEADER = "X-Display-Capability";

export type Scene = { type: "scene"; path: [number, number][]; closed: boolean; a_h: number; a_r: number; a_t: number; first_name: string };
export type Frame = {
  type: "frame";
  state: string;
  session: boolean;
  t?: number[];
  x?: [number, number][];
  x_des?: [number, number][];
  region?: number[];
  repetitions?: number;
  of?: number | null;
  time_left?: number | null;
  elapsed?: number;
};
export type Summary = { type: "summary"; in_free_s: number; total_s: number; repetitions: number; of: number | null; show_s: number };
export type Ended = { type: "unpaired" | "expired" };
export type DisplayMessage = Scene | Frame | Summary | Ended;

export type StreamEvents = {
  message: (m: DisplayMessage) => void;
  /** "open" once the server answered, "lost" while it cannot be reached (retrying). */
  link: (state: "open" | "lost") => void;
  /** The capability was refused: the stream will not retry. */
  refused: (why: string) => void;
};

/** Reads the stream until `stop()`; returns `stop`. */
export function openStream(rigId: string, token: string, on: StreamEvents): () => void {
  let stopped = false;
  let controller: AbortController | null = null;
  let retry = 500;

  const run = async (): Promise<void> => {
    while (!stopped) {
      controller = new AbortController();
      try {
        const r = await fetch(`/api/display/${encodeURIComponent(rigId)}/stream`, {
          headers: { [DISPLAY_HEADER]: token, Accept: "text/event-stream" },
          credentials: "omit",
          cache: "no-store",
          signal: controller.signal,
        });
        if (r.status === 401 || r.status === 403 || r.status === 404) {
          const text = await r.text();
          let body: unknown = text;
          try {
            body = JSON.parse(text);
          } catch {
            /* plain text */
          }
          on.refused(messageOf(body, r.status));
          return;
        }
        if (!r.ok || !r.body) throw new Error(`the server answered ${r.status}`);
        on.link("open");
        retry = 500;
        const reader = r.body.pipeThrough(new TextDecoderStream()).getReader();
        let buffer = "";
        for (;;) {
          const { value, done } = await reader.read();
          if (done) break;
          buffer += value;
          for (let end = buffer.indexOf("\n\n"); end >= 0; end = buffer.indexOf("\n\n")) {
            const block = buffer.slice(0, end);
            buffer = buffer.slice(end + 2);
            const data = block
              .split("\n")
              .filter((l) => l.startsWith("data:"))
              .map((l) => l.slice(5).trimStart())
              .join("\n");
            if (!data) {
              on.link("open"); // a comment: the link is alive
              continue;
            }
            const m = JSON.parse(data) as DisplayMessage;
            on.message(m);
            if (m.type === "unpaired" || m.type === "expired") {
              stopped = true;
              return;
            }
          }
        }
      } catch {
        if (stopped) return;
      }
      if (stopped) return;
      on.link("lost");
      await new Promise((f) => setTimeout(f, retry));
      retry = Math.min(5000, retry * 2);
    }
  };
  void run();
  return () => {
    stopped = true;
    controller?.abort();
  };
}
