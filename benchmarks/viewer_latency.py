"""End-to-end latency of the live 3D view: control tick → browser.

A simulated rig streams over real Zenoh on loopback; the server (bridge, API, viewer relay)
runs under uvicorn; headless Chromium opens ``/viewer/{rig}/`` signed in. The view is
started with a probe: a panel line carrying the Unix time at which the rig's sender took the
sample (``LiveState.wall``, at most one control period after the tick). In the page, a
MutationObserver records, for every change of that line, the browser's clock minus that
time — the age of the sample when the browser had it on screen (same machine, same clock):
tick → on screen, which includes the software rendering of headless Chromium (SwiftShader
WebGL; a few frames per second on a loaded 2-core machine).
Beside it, tick → handover: the relay time-stamps every frame as it hands it to the
browser's connection (``View.tap``, kept only for benchmarks); afterwards each frame is
decoded (viser's frame: zstd msgpack) and matched with the newest probe it carries — the
server's whole path, slowed by the browser only when it reads slowly (flow control). viser's
client reads its WebSocket in a worker, out of reach of a script in the page.

    .venv/bin/python benchmarks/viewer_latency.py --seconds 20
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

OBSERVER = """
() => {
  window.__lat = [];
  window.__frames = 0;
  window.__t0 = performance.now();
  const tick = () => { window.__frames += 1; requestAnimationFrame(tick); };
  requestAnimationFrame(tick);
  const seen = new Set();
  const scan = () => {
    const now = performance.timeOrigin + performance.now();
    for (const el of document.querySelectorAll("p, div, span")) {
      if (el.childElementCount) continue;
      const m = /^probe (\\d+\\.\\d+)$/.exec(el.textContent.trim());
      if (m && !seen.has(m[1])) {
        seen.add(m[1]);
        window.__lat.push(now - 1000 * parseFloat(m[1]));
      }
    }
  };
  new MutationObserver(scan).observe(document.body,
    {subtree: true, childList: true, characterData: true});
}
"""


PROBE = re.compile(rb"probe (\d+\.\d+)")


def handover_latencies(frames: list[tuple[float, bytes | str]]) -> np.ndarray:
    """ms from the newest probe's sample time to the frame's handover to the browser's
    connection, per frame with a probe (viser's frame: two 8-byte sizes, then the
    zstd-compressed msgpack of its messages)."""
    import zstandard

    unpack = zstandard.ZstdDecompressor()
    out = []
    for t, raw in frames:
        if not isinstance(raw, bytes):
            continue
        size, packed = int.from_bytes(raw[:8], "little"), int.from_bytes(raw[8:16], "little")
        inner = unpack.decompress(raw[16 : 16 + packed], max_output_size=size)
        walls = [float(m) for m in PROBE.findall(inner)]
        if walls:
            out.append(1000.0 * (t - max(walls)))
    return np.array(out, dtype=float)


def _percentiles(name: str, values: np.ndarray) -> dict[str, float]:
    if values.size == 0:
        return {}
    p50, p95, p99 = np.percentile(values, [50, 95, 99])
    return {
        f"{name}_p50_ms": round(float(p50), 2),
        f"{name}_p95_ms": round(float(p95), 2),
        f"{name}_p99_ms": round(float(p99), 2),
        f"{name}_max_ms": round(float(values.max()), 2),
    }


def run(seconds: float = 20.0, warmup: float = 5.0) -> dict[str, Any]:
    from server.viewer.router import hub_of, live_view
    from tests.browser import chromium
    from tests.server.conftest import PASSWORD
    from tests.viewer.stack import stack, wait_for

    with tempfile.TemporaryDirectory() as tmp, stack(Path(tmp)) as s, chromium() as browser:
        hub_of(s.app).probe = True
        context = browser.new_context(base_url=s.url, viewport={"width": 800, "height": 560})
        context.request.post("/api/auth/login", data={"username": "tina", "password": PASSWORD})
        page = context.new_page()
        page.goto("/viewer/rig-v/")
        view = wait_for(lambda: live_view(s.app, "rig-v"), 180.0)
        page.wait_for_function("() => document.body.innerText.includes('probe ')", timeout=180_000)
        time.sleep(warmup)
        page.evaluate(OBSERVER)
        shown0 = view.scene.samples_shown
        assert view.tap is not None
        view.tap.clear()
        t0 = time.monotonic()
        time.sleep(seconds)
        shown = view.scene.samples_shown - shown0
        handed = list(view.tap)
        elapsed = time.monotonic() - t0  # the page's calls below may take long under load
        seen = page.evaluate(
            "() => ({lat: window.__lat, frames: window.__frames,"
            " span: (performance.now() - window.__t0) / 1000})"
        )
        latencies = np.array(seen["lat"], dtype=float)
        frames, span = int(seen["frames"]), float(seen["span"])
        workers = [w.url[:60] for w in page.workers]
        server_ages = 1000.0 * np.array(view.ages, dtype=float)
        context.close()
    if latencies.size == 0:
        raise SystemExit("no probe update reached the browser")
    handovers = handover_latencies(handed)
    return {
        "viewer_latency_samples": int(latencies.size),
        "viewer_updates_per_s_browser": latencies.size / span,
        "viewer_updates_per_s_server": shown / elapsed,
        "browser_frames_per_s": frames / span,
        **_percentiles("viewer_latency", latencies),
        "handover_samples": int(handovers.size),
        "handover_frames_per_s": len(handed) / elapsed,
        **_percentiles("handover_latency", handovers),
        "rig_to_server_p50_ms": round(float(np.percentile(server_ages, 50)), 2),
        "rig_to_server_p95_ms": round(float(np.percentile(server_ages, 95)), 2),
        "page_workers": workers,
        "load_average_1min": round(os.getloadavg()[0], 1),
        "note": "viewer_latency: tick→DOM of the probe (includes software rendering); "
        "handover_latency: tick→the relay handing the frame with it to the browser's "
        "connection (the server's whole path, slowed when the browser reads slowly); "
        "the sample is taken ≤ 1 ms after its tick",
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=20.0)
    args = parser.parse_args()
    print(json.dumps(run(args.seconds), indent=2))


if __name__ == "__main__":
    main()
