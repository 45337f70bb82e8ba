"""Benchmark of the service's page (GET /ui, issue 31): `measure(quick) -> dict`, called by `pcw-allocator bench`.

A real uvicorn server (`studies.servers.Server`) and the page in Debian's Chromium, headless, driven by
playwright. The page times each interaction itself (`window.pcwUi.latencies`): from the input event (a
pointer move of the wrench's handle) to the answer drawn, which is one step on each of its two streams (the
primary allocator, energy / osqp by default, and the compared one, feasible_zone / clarabel) and one
POST /v1/schemes for Scheme 1, all three awaited, then the top view, the cards and the bars redrawn.

- `ui_interaction_p50_ms`: isolated interactions (one pointer move, then the answer awaited), p50; goal
  <= 16.7 ms, one animation frame at 60 Hz. The p99 beside it.
- `parts`: what an interaction is made of, measured after it in the same run: a /v1/stream step and a
  POST /v1/schemes from the page's JavaScript alone (no drawing), and the same stream step from a Python
  client (`api.client.StreamClient`), p50 and p99 each.
- `drag`: a continuous drag, a pointer move every 16.7 ms (a 60 Hz pointer): the latency of each answered
  input (the page keeps one step in flight per stream and answers the latest input: a move that arrives
  while one is being answered waits for it), p50 and p99, and the answers drawn per second.

Without playwright or a chromium the target is reported as not measured, with the reason. Run alone:
`python -m studies.bench_ui [--quick]` prints the JSON.
"""

from __future__ import annotations

import argparse
import json
import shutil
import time

import numpy as np

from .benchtools import loadavg, not_measured, target
from .servers import Server

NAME = "ui_interaction_p50_ms"
DESCRIPTION = "the page's input event to the answer drawn (two stream steps and Scheme 1), isolated, p50 (ms)"
FRAME_MS = 1000.0 / 60.0
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def _stats(ms: list[float]) -> dict:
    a = np.asarray(ms, dtype=float)
    return {"median_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)), "count": int(a.size)}


def _settle(page, timeout: float = 30.0) -> None:
    end = time.monotonic() + timeout
    expr = ("!window.pcwUi.configuring && window.pcwUi.primary.answer && !window.pcwUi.busy && "
            "!window.pcwUi.dirty && window.pcwUi.since === null")
    while time.monotonic() < end:
        if page.evaluate(expr):
            return
        time.sleep(0.01)
    raise RuntimeError("the page did not answer within 30 s")


def _handle(page) -> tuple[float, float]:
    box = page.locator("circle[data-drag=wrench]").bounding_box()
    return box["x"] + box["width"] / 2, box["y"] + box["height"] / 2


def _isolated(page, count: int) -> list[float]:
    """One pointer move at a time, the answer awaited before the next."""
    x, y = _handle(page)
    page.mouse.move(x, y)
    page.mouse.down()
    start = page.evaluate("window.pcwUi.latencies.length")
    for k in range(count):
        page.mouse.move(x + 40 * np.sin(k / 7.0), y + 30 * np.cos(k / 5.0))
        _settle(page)
    page.mouse.up()
    return page.evaluate(f"window.pcwUi.latencies.slice({start})")


def _drag(page, seconds: float) -> tuple[list[float], float]:
    """A pointer move every frame for `seconds`: latencies of the answered inputs, answers per second."""
    _settle(page)
    x, y = _handle(page)
    page.mouse.move(x, y)
    page.mouse.down()
    start = page.evaluate("window.pcwUi.latencies.length")
    t0 = time.perf_counter()
    k = 0
    while time.perf_counter() - t0 < seconds:
        page.mouse.move(x + 50 * np.sin(k / 20.0), y + 40 * np.sin(k / 13.0))
        k += 1
        time.sleep(max(0.0, t0 + k * FRAME_MS / 1e3 - time.perf_counter()))
    page.mouse.up()
    _settle(page)
    elapsed = time.perf_counter() - t0
    lat = page.evaluate(f"window.pcwUi.latencies.slice({start})")
    return lat, len(lat) / elapsed


RAW = """async (count) => {
  const state = {steering: [0.05, -0.05, -0.05, 0.05], twist: [0.5, 0, 0.1]};
  const scheme = location.protocol === "https:" ? "wss://" : "ws://";
  const ws = new WebSocket(scheme + location.host + "/v1/stream", ["pcw.v1"]);
  await new Promise((r) => { ws.onopen = r; });
  const next = () => new Promise((r) => { ws.onmessage = (e) => r(e.data); });
  ws.send(JSON.stringify({robot: "paper-4pcw", criterion: "energy", backend: "osqp"}));
  await next();
  const out = {stream: [], schemes: []};
  for (let k = 0; k < count; k++) {
    let t = performance.now();
    ws.send(JSON.stringify({id: k, state, wrench: [120 + k, -40, 10]}));
    JSON.parse(await next());
    out.stream.push(performance.now() - t);
    t = performance.now();
    await fetch("/v1/schemes", {method: "POST", headers: {"Content-Type": "application/json"},
      body: JSON.stringify({robot: "paper-4pcw", items: [{state, wrench: [120 + k, -40, 10]}]})}).then((r) => r.json());
    out.schemes.push(performance.now() - t);
  }
  ws.close();
  return out;
}"""


def _python_stream(url: str, count: int) -> list[float]:
    """The same stream step from a Python client (api.client.StreamClient), outside the browser."""
    from api.client import StreamClient

    out = []
    with StreamClient(url, robot="paper-4pcw", criterion="energy", backend="osqp") as s:
        for k in range(count):
            t = time.perf_counter()
            s.step({"steering": [0.05, -0.05, -0.05, 0.05], "twist": [0.5, 0.0, 0.1]}, [120.0 + k, -40.0, 10.0])
            out.append((time.perf_counter() - t) * 1e3)
    return out


def measure(quick: bool) -> dict:
    """The page's interaction latency (module docstring) as a dict: `targets` ([ui_interaction_p50_ms]) and
    `drag` (continuous dragging at 60 Hz)."""
    try:
        from playwright.sync_api import sync_playwright
    except ModuleNotFoundError:
        return {"targets": [not_measured(NAME, "playwright is not installed (the [test] extra)", DESCRIPTION)]}
    chromium = shutil.which("chromium") or "/usr/bin/chromium"
    if not shutil.which(chromium):
        return {"targets": [not_measured(NAME, "no chromium (apt-get install chromium)", DESCRIPTION)]}
    count = 40 if quick else 200
    seconds = 3.0 if quick else 10.0
    with Server() as server, sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, args=FLAGS)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 1000})
            page.goto(server.url + "/ui")
            _settle(page, 90.0)
            _isolated(page, 10)  # warm-up: the streams' solvers set up, the page's code compiled
            isolated = _stats(_isolated(page, count))
            drag_lat, rate = _drag(page, seconds)
            set_up = page.evaluate("[document.getElementById('criterion').value, document.getElementById('backend')"
                                   ".value, document.getElementById('cmp-criterion').value, "
                                   "document.getElementById('cmp-backend').value]")
            raw = page.evaluate(RAW, count)
            python = _python_stream(server.url, count)
        finally:
            browser.close()
    drag = {**_stats(drag_lat), "answers_per_s": rate, "pointer_hz": 1000.0 / FRAME_MS, "seconds": seconds}
    t = target(NAME, isolated["median_ms"], DESCRIPTION, goal=round(FRAME_MS, 1), op="<=",
               ours=("page interaction", isolated), method="the page's own timing (performance.now) from the "
               "pointer event to the redraw with the answers; isolated moves", value_p99=isolated["p99_ms"])
    parts = {"browser_stream_step": _stats(raw["stream"]), "browser_schemes_post": _stats(raw["schemes"]),
             "python_stream_step": _stats(python)}
    return {"targets": [t], "drag": drag, "parts": parts,
            "setup": {"primary": set_up[:2], "compare": set_up[2:], "isolated_moves": count, "quick": bool(quick),
                      "browser": "Debian chromium, headless", "loadavg": loadavg(),
                      "notes": "parts, measured after the interactions in the same run: one /v1/stream step "
                               "(energy / osqp) and one POST /v1/schemes from the page's JavaScript without the "
                               "page's code, and the same stream step from a Python client"}}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description="benchmark of the service's page (prints JSON)")
    parser.add_argument("--quick", action="store_true", help="fewer interactions and a shorter drag")
    args = parser.parse_args(argv)
    print(json.dumps(measure(args.quick), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
