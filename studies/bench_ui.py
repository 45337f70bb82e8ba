"""Benchmark of the service's page (GET /ui, issue 31): `measure(quick) -> dict`, called by `pcw-allocator bench`.

A real uvicorn server (`studies.servers.Server`) and the page in Debian's Chromium, headless, driven by
playwright. The page times each interaction itself (`window.pcwUi.latencies`, and User Timing measures
`pcw:interaction`, `pcw:answers`, `pcw:render` for Chromium's traces): from the input event's own time
(`event.timeStamp`: when the browser received the pointer move) to the answer drawn, which is one step on
each of its two streams (the primary allocator, energy / osqp by default, whose answer carries Scheme 1 as
the stream's `baselines`, and the compared one, feasible_zone / clarabel), sent together and both awaited,
then the top view, the cards and the bars updated in place.

- `ui_interaction_p50_ms`: isolated interactions (one pointer move, then the answer awaited), p50; goal
  <= 16.7 ms, one animation frame at 60 Hz. The p99 beside it.
- `page_parts`: the page's own split of those interactions: `queued` (the input's time to the steps sent),
  `primary` and `compare` (sent to answered, each), `render` (the redraw), and `to_frame` (the input to the
  next animation frame after the redraw: the frame that shows the answer).
- `parts`: what an interaction is made of, measured after it in the same run from the page's JavaScript
  without the page's code: one step of each stream alone and the two sent together; the same steps from a
  Python client (`api.client.StreamClient`); and the compared allocator's solve alone, in process
  (`Allocator.step`, the floor under its stream's step). p50 and p99 each.
- `drag`: a continuous drag, a pointer move every 16.7 ms (a 60 Hz pointer): the latency of each answered
  input (the page keeps one step in flight per stream and answers the latest input: a move that arrives
  while one is being answered waits for it), p50 and p99, and the answers drawn per second (at most the
  pointer's 60: "an interaction answers within one animation frame at the stream's rate").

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
DESCRIPTION = ("the page's input event to the answer drawn (two stream steps, Scheme 1 carried in the primary's), "
               "isolated, p50 (ms)")
STATE = {"steering": [0.05, -0.05, -0.05, 0.05], "twist": [0.5, 0.0, 0.1]}
STREAMS = {"primary": ("energy", "osqp"), "compare": ("feasible_zone", "clarabel")}  # the page's defaults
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


RAW = """async ([count, state, streams]) => {
  const url = (location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/v1/stream";
  const open = async ([criterion, backend], extra) => {
    const ws = new WebSocket(url, ["pcw.v1"]);
    await new Promise((r) => { ws.onopen = r; });
    const next = () => new Promise((r) => { ws.onmessage = (e) => r(JSON.parse(e.data)); });
    ws.send(JSON.stringify({robot: "paper-4pcw", criterion, backend, ...extra}));
    await next();
    return {ws, next};
  };
  const a = await open(streams.primary, {baselines: ["scheme1"]}), b = await open(streams.compare, {});
  const step = (s, k) => {
    const p = s.next();
    s.ws.send(JSON.stringify({id: k, state, wrench: [120 + k % 40, -40, 10]}));
    return p;
  };
  const out = {primary: [], compare: [], both: []};
  for (let k = 0; k < count; k++) {
    let t = performance.now();
    await step(a, k);
    out.primary.push(performance.now() - t);
    t = performance.now();
    await step(b, k);
    out.compare.push(performance.now() - t);
    t = performance.now();
    await Promise.all([step(a, k), step(b, k)]);
    out.both.push(performance.now() - t);
  }
  a.ws.close(); b.ws.close();
  return out;
}"""


def _python_stream(url: str, count: int, criterion: str, backend: str) -> list[float]:
    """The same stream step from a Python client (api.client.StreamClient), outside the browser."""
    from api.client import StreamClient

    out = []
    with StreamClient(url, robot="paper-4pcw", criterion=criterion, backend=backend) as s:
        for k in range(count):
            t = time.perf_counter()
            s.step(STATE, [120.0 + k % 40, -40.0, 10.0])
            out.append((time.perf_counter() - t) * 1e3)
    return out[min(5, count // 4):]  # the first steps set the solver up


def _in_process(count: int, criterion: str, backend: str) -> list[float]:
    """The allocator's solve itself: Allocator.step in this process, warm, on the same inputs."""
    from allocator import Allocator, load_robot

    alloc = Allocator(load_robot("paper-4pcw"), criterion, backend)
    out = []
    for k in range(count + 5):
        t = time.perf_counter()
        alloc.step(STATE["steering"], [120.0 + k % 40, -40.0, 10.0], twist=STATE["twist"])
        out.append((time.perf_counter() - t) * 1e3)
    return out[5:]


def measure(quick: bool) -> dict:
    """The page's interaction latency (module docstring) as a dict: `targets` ([ui_interaction_p50_ms]),
    `page_parts`, `parts`, `drag` and `setup`."""
    try:
        from playwright.sync_api import sync_playwright
    except ModuleNotFoundError:
        return {"targets": [not_measured(NAME, "playwright is not installed (the [test] extra)", DESCRIPTION)]}
    chromium = shutil.which("chromium") or "/usr/bin/chromium"
    if not shutil.which(chromium):
        return {"targets": [not_measured(NAME, "no chromium (apt-get install chromium)", DESCRIPTION)]}
    count = 40 if quick else 200
    seconds = 3.0 if quick else 10.0
    load_before = loadavg()
    with Server() as server, sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium, args=FLAGS)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 1000})
            page.goto(server.url + "/ui")
            _settle(page, 90.0)
            _isolated(page, 10)  # warm-up: the streams' solvers set up, the page's code compiled
            first = page.evaluate("window.pcwUi.parts.length")
            isolated = _stats(_isolated(page, count))
            page_parts = page.evaluate(f"window.pcwUi.parts.slice({first})")
            drag_lat, rate = _drag(page, seconds)
            set_up = page.evaluate("[document.getElementById('criterion').value, document.getElementById('backend')"
                                   ".value, document.getElementById('cmp-criterion').value, "
                                   "document.getElementById('cmp-backend').value]")
            raw = page.evaluate(RAW, [count, STATE, STREAMS])
        finally:
            browser.close()
        python = {side: _python_stream(server.url, count, *STREAMS[side]) for side in STREAMS}
    solve = _in_process(count, *STREAMS["compare"])
    drag = {**_stats(drag_lat), "answers_per_s": rate, "pointer_hz": 1000.0 / FRAME_MS, "seconds": seconds}
    t = target(NAME, isolated["median_ms"], DESCRIPTION, goal=round(FRAME_MS, 1), op="<=",
               ours=("page interaction", isolated), method="the page's own timing (performance.now) from the "
               "pointer event's timeStamp to the redraw with both answers; isolated moves",
               value_p99=isolated["p99_ms"])
    split = {k: _stats([q[k] for q in page_parts if k in q]) for k in ("queued", "primary", "compare", "render",
                                                                        "to_frame")}
    parts = {"browser_primary_step": _stats(raw["primary"]), "browser_compare_step": _stats(raw["compare"]),
             "browser_both_steps": _stats(raw["both"]),
             "python_primary_step": _stats(python["primary"]), "python_compare_step": _stats(python["compare"]),
             "compare_solve_in_process": _stats(solve)}
    return {"targets": [t], "page_parts": split, "parts": parts, "drag": drag,
            "setup": {"primary": set_up[:2], "compare": set_up[2:], "isolated_moves": count, "quick": bool(quick),
                      "browser": "Debian chromium, headless", "loadavg_before": load_before,
                      "loadavg": loadavg(),
                      "notes": "parts, measured after the interactions in the same run: each stream's step "
                               "alone and both together from the page's JavaScript without the page's code, "
                               "the same steps from a Python client, the compared allocator's Allocator.step "
                               "in process"}}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description="benchmark of the service's page (prints JSON)")
    parser.add_argument("--quick", action="store_true", help="fewer interactions and a shorter drag")
    args = parser.parse_args(argv)
    print(json.dumps(measure(args.quick), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
