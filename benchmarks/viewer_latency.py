"""End-to-end latency of the live 3D view: control tick → browser → screen.

A simulated rig streams over real Zenoh on loopback with a session running (the hand moves
as a patient's would); the server (bridge, API, viewer relay) runs under uvicorn; headless
Chromium opens ``/viewer/{rig}/`` signed in, in a 720×480 viewport at device pixel ratio 1
(the dashboard embeds the view in a frame 480 px high, ``iframe.viewer``; a 768-px tablet
leaves it about 720 px of width). The view runs with a probe: a panel line carrying the
Unix time at which the rig's sender took the sample (``LiveState.wall``, ≤ 1 ms after its
tick), sent in the same viser frame as that sample's scene updates. The probe is the
position of a hidden scene node (``LiveView.probe``): an earlier probe, a panel line of
text, made the page re-render markdown 50 times a second, which the real panel (5 Hz)
does not, and held back the page's main thread.

A script installed before viser's page (``INSTRUMENT``) time-stamps, on the page's own
clock (same machine, same clock as the rig):

- **worker**: viser's client reads its WebSocket in a worker (an inline blob); the script
  prepends a few lines to it that note when each WebSocket message arrives there;
- **received**: the worker decodes each frame (and paces frames to the server's spacing)
  and posts it to the page; the script wraps that hand-over and records every probe in it
  as it reaches the page's main thread (where the scene is updated);
- **drawn**: viser applies what arrived in the next animation frame and draws it there; the
  script wraps ``requestAnimationFrame`` and WebGL's draw calls, and records each frame that
  drew (its start, end, draw calls, triangles). A probe is drawn at the end of the first
  drawing frame that started after it arrived (its draw calls issued);
- **on screen**: Chromium starts the next frame once the previous one was taken by its
  compositor, so the start of the following drawing frame bounds the moment it was shown
  (an upper bound; *drawn* is the lower one). This is the figure compared with the target.

Every probe that reached the page counts (one that a newer state replaced before the frame
counts until the frame that showed the newer one): the age of what the user sees, not only
of the freshest value. An earlier version timed when the probe's text changed in the DOM,
which counted only the newest probe of each frame and timed React's commit, before the
frame was shown: on the former scene (800×560, no session) it read p50 32 / p95 126 ms where
this instrument, a minute later, read p50 254 / p95 386 ms.

WebGL here is software (SwiftShader: no GPU on this machine), run on the same two cores as
the server, the rig and the relay: ``browser_frames_per_s`` and the triangles per frame say
how much of the latency is drawing; a tablet's GPU draws this scene at its display rate.
Beside it, tick → handover: the relay time-stamps every frame as it hands it to the
browser's connection (``View.tap``, kept only for benchmarks); afterwards each frame is
decoded (viser's frame: zstd msgpack) and matched with the newest probe it carries.

    nice -n 10 .venv/bin/python benchmarks/viewer_latency.py --seconds 20
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

#: Installed with ``BrowserContext.add_init_script``: runs before viser's page. Unix ms.
INSTRUMENT = """
(() => {
  const now = () => performance.timeOrigin + performance.now();
  const S = (window.__viewer = {recv: [], frames: [], draws: 0, tris: 0, busy: 0});
  // Main-thread tasks over 50 ms (their whole length), which hold back what arrives.
  new PerformanceObserver((list) => {
    for (const e of list.getEntries()) S.busy += e.duration;
  }).observe({type: "longtask", buffered: false});
  // Prepended to viser's worker (an inline blob): the time each WebSocket message reached
  // the worker, attached to the batch the worker posts for it (in order: viser keeps it).
  const PRELUDE = `(() => {
    const now = () => performance.timeOrigin + performance.now();
    const arrivals = [];
    const NativeSocket = self.WebSocket;
    self.WebSocket = class extends NativeSocket {
      set onmessage(h) {
        super.onmessage = (e) => { arrivals.push(now()); return h.call(this, e); };
      }
    };
    const post = self.postMessage.bind(self);
    self.postMessage = (data, transfer) => {
      if (data && data.type === "message_batch") data.socketAt = arrivals.shift();
      return post(data, transfer);
    };
  })();\n`;
  const NativeWorker = window.Worker;
  window.Worker = class extends NativeWorker {
    constructor(url, options) {
      let source = url;
      if (String(url).startsWith("blob:")) {
        const xhr = new XMLHttpRequest();
        xhr.open("GET", String(url), false);  // a blob of this page: at once
        xhr.send();
        source = URL.createObjectURL(new Blob([PRELUDE, xhr.responseText],
                                              {type: "text/javascript"}));
      }
      super(source, options);
    }
    set onmessage(handler) {
      super.onmessage = (event) => {
        const data = event.data;
        if (data && data.type === "message_batch") {
          const t = now();
          for (const m of data.messages) {
            if (m && m.type === "SetPositionMessage" && m.name === "/probe") {
              // position[0]: the sample's Unix time modulo 1000 s (PROBE_PERIOD_S)
              let wall = Math.floor(t / 1e6) * 1e6 + 1000 * m.position[0];
              if (wall > t + 5e5) wall -= 1e6;
              S.recv.push([wall, t, data.socketAt ?? NaN]);
            }
          }
        }
        handler.call(this, event);
      };
    }
  };
  const triangles = (mode, n) => (mode === 4 ? n / 3 : 0);  // gl.TRIANGLES
  for (const proto of [window.WebGL2RenderingContext, window.WebGLRenderingContext]) {
    if (!proto) continue;
    const p = proto.prototype;
    const wrap = (name, tris) => {
      const f = p[name];
      p[name] = function (...a) { S.draws += 1; S.tris += tris(a); return f.apply(this, a); };
    };
    wrap("drawElements", (a) => triangles(a[0], a[1]));
    wrap("drawArrays", (a) => triangles(a[0], a[2]));
    wrap("drawElementsInstanced", (a) => triangles(a[0], a[1]) * a[4]);
    wrap("drawArraysInstanced", (a) => triangles(a[0], a[2]) * a[3]);
  }
  const raf = window.requestAnimationFrame.bind(window);
  window.requestAnimationFrame = (cb) => raf((ts) => {
    const d0 = S.draws, t0 = S.tris, start = now();
    cb(ts);
    if (S.draws > d0) S.frames.push([start, now(), S.draws - d0, S.tris - t0]);
  });
})();
"""


def probe_wall(mod: float, near: float) -> float:
    """The Unix time (s) whose remainder modulo ``PROBE_PERIOD_S`` is ``mod``, nearest to
    ``near`` (s, just after it)."""
    from server.viewer.hub import PROBE_PERIOD_S

    wall = near - near % PROBE_PERIOD_S + mod
    return wall - PROBE_PERIOD_S if wall > near + PROBE_PERIOD_S / 2 else wall


def handover_latencies(frames: list[tuple[float, bytes | str]]) -> np.ndarray:
    """ms from the newest probe's sample time to the frame's handover to the browser's
    connection, per frame with a probe (viser's frame: two 8-byte sizes, then the
    zstd-compressed msgpack of its messages; the probe: a ``SetPositionMessage``)."""
    import msgspec
    import zstandard

    unpack = zstandard.ZstdDecompressor()
    out = []
    for t, raw in frames:
        if not isinstance(raw, bytes):
            continue
        size, packed = int.from_bytes(raw[:8], "little"), int.from_bytes(raw[8:16], "little")
        inner = msgspec.msgpack.decode(
            unpack.decompress(raw[16 : 16 + packed], max_output_size=size)
        )
        walls = [
            probe_wall(float(m["position"][0]), t)
            for m in inner.get("messages", ())
            if m.get("type") == "SetPositionMessage" and m.get("name") == "/probe"
        ]
        if walls:
            out.append(1000.0 * (t - max(walls)))
    return np.array(out, dtype=float)


def page_latencies(recv: np.ndarray, frames: np.ndarray) -> dict[str, np.ndarray]:
    """ms from each probe's sample time (``recv[:, 0]``, Unix ms) to its arrival in viser's
    worker (``recv[:, 2]``), on the page (``recv[:, 1]``), to the end of the first drawing
    frame that started after it (drawn) and to the start of the frame after that (on
    screen, an upper bound); ``frames`` rows are ``(start, end, draws, triangles)``, Unix ms."""
    if recv.size == 0 or frames.shape[0] < 2:
        empty = np.array([])
        return {"worker": empty, "received": empty, "drawn": empty, "screen": empty}
    starts, ends = frames[:, 0], frames[:, 1]
    i = np.searchsorted(starts, recv[:, 1])
    ok = i < len(starts) - 1
    worker = recv[:, 2] - recv[:, 0]
    return {
        "worker": worker[np.isfinite(worker)],
        "received": recv[:, 1] - recv[:, 0],
        "drawn": ends[i[ok]] - recv[ok, 0],
        "screen": starts[i[ok] + 1] - recv[ok, 0],
    }


def _percentiles(name: str, values: np.ndarray) -> dict[str, float]:
    if values.size == 0:
        return {}
    p50, p95, p99 = np.percentile(values, [50, 95, 99])
    return {
        f"{name}_p50_ms": round(float(p50), 1),
        f"{name}_p95_ms": round(float(p95), 1),
        f"{name}_p99_ms": round(float(p99), 1),
        f"{name}_max_ms": round(float(values.max()), 1),
    }


def run(
    seconds: float = 20.0, warmup: float = 5.0, width: int = 720, height: int = 480
) -> dict[str, Any]:
    from server.viewer.router import hub_of, live_view
    from tests.browser import chromium
    from tests.server.conftest import PASSWORD
    from tests.viewer.stack import stack, wait_for

    with tempfile.TemporaryDirectory() as tmp, stack(Path(tmp)) as s, chromium() as browser:
        hub_of(s.app).probe = True
        with s.sign_in("tina") as client:
            s.start_session(client, "P-LAT", "Latency Bench")
        context = browser.new_context(
            base_url=s.url, viewport={"width": width, "height": height}, device_scale_factor=1
        )
        context.add_init_script(INSTRUMENT)
        context.request.post("/api/auth/login", data={"username": "tina", "password": PASSWORD})
        page = context.new_page()
        page.goto("/viewer/rig-v/")
        view = wait_for(lambda: live_view(s.app, "rig-v"), 180.0)
        page.wait_for_function("() => window.__viewer.recv.length > 0", timeout=180_000)
        time.sleep(warmup)
        page.evaluate(
            "() => { const S = window.__viewer; S.recv = []; S.frames = []; S.busy = 0; }"
        )
        shown0 = view.scene.samples_shown
        assert view.tap is not None
        view.tap.clear()
        t0 = time.monotonic()
        time.sleep(seconds)
        shown = view.scene.samples_shown - shown0
        handed = list(view.tap)
        elapsed = time.monotonic() - t0  # the page's calls below may take long under load
        seen = page.evaluate("() => window.__viewer")
        server_ages = 1000.0 * np.array(view.ages, dtype=float)
        context.close()
    recv = np.array(seen["recv"], dtype=float).reshape(-1, 3)
    frames = np.array(seen["frames"], dtype=float).reshape(-1, 4)
    if recv.size == 0 or frames.shape[0] < 2:
        raise SystemExit(
            f"no probe update reached the browser ({recv.shape[0]}), or it drew no frames "
            f"({frames.shape[0]})"
        )
    span = (frames[-1, 0] - frames[0, 0]) / 1000.0
    lat = page_latencies(recv, frames)
    handovers = handover_latencies(handed)
    return {
        "viewport": f"{width}x{height} at device pixel ratio 1",
        "probes_received": int(recv.shape[0]),
        "viewer_updates_per_s_server": round(shown / elapsed, 1),
        "browser_frames_per_s": round((frames.shape[0] - 1) / max(span, 1e-9), 1),
        "frame_interval_p50_ms": round(float(np.median(np.diff(frames[:, 0]))), 1),
        "frame_script_p50_ms": round(float(np.median(frames[:, 1] - frames[:, 0])), 1),
        "main_thread_long_tasks_ms_per_s": round(float(seen["busy"]) / max(span, 1e-9), 1),
        "draw_calls_per_frame": int(np.median(frames[:, 2])),
        "triangles_per_frame": int(np.median(frames[:, 3])),
        **_percentiles("tick_to_screen", lat["screen"]),
        **_percentiles("tick_to_drawn", lat["drawn"]),
        **_percentiles("tick_to_page", lat["received"]),
        **_percentiles("tick_to_worker", lat["worker"]),
        "handover_samples": int(handovers.size),
        "handover_frames_per_s": round(len(handed) / elapsed, 1),
        **_percentiles("tick_to_handover", handovers),
        "rig_to_server_p50_ms": round(float(np.percentile(server_ages, 50)), 2),
        "rig_to_server_p95_ms": round(float(np.percentile(server_ages, 95)), 2),
        "load_average_1min": round(os.getloadavg()[0], 1),
        "rendering": "software WebGL (SwiftShader), on the server's own cores",
        "note": "tick_to_screen: to the start of the frame after the one that drew the "
        "sample (upper bound of when it was shown); tick_to_drawn: to the end of that "
        "frame (its draw calls issued, lower bound); tick_to_page: to the page's main "
        "thread (after viser's worker); tick_to_worker: to the WebSocket message reaching "
        "viser's worker; tick_to_handover: to the relay handing it to the "
        "browser's connection; the sample is taken ≤ 1 ms after its tick",
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--width", type=int, default=720, help="viewport (CSS px)")
    parser.add_argument("--height", type=int, default=480, help="viewport (CSS px)")
    args = parser.parse_args()
    print(json.dumps(run(args.seconds, width=args.width, height=args.height), indent=2))


if __name__ == "__main__":
    main()
