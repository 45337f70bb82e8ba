"""The HTTP section of `pcw-allocator bench`: a real uvicorn server, side by side with its own /healthz.

A `uvicorn api.app:app` process on a free 127.0.0.1 port (one worker, --no-access-log, the default
settings), started and stopped by its pid through `studies.servers.Server`.
The client is httpx on the same machine: its cost is in every latency, for both
endpoints alike. Request bodies follow the HTTP contract (docs/api.md).

- `http_vs_naive_fastapi`: concurrency 1, our /v1/allocate against a plain FastAPI app whose endpoint calls
  allocate() (studies/naive_app.py, same backend, same uvicorn settings), requests alternating, p50 against p50.
- concurrency 16 (asyncio, 16 keep-alive connections): throughput and p99 of both endpoints.
- server CPU per request (from /proc), which depends much less on the machine's load than wall time does.
- `batch_vs_inprocess`: one /v1/allocate/batch request per allocation against `Allocator.step_many` on
  the same items in this process, alternating.
"""

from __future__ import annotations

import asyncio
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from allocator import Allocator

from . import servers
from .bench_inprocess import PAPER_ROBOT, Paper
from .benchtools import perf, ratio, ratio_target, summarize

CONCURRENCY = 16


# --- the server: studies.servers.Server (the benchmarks' one way to start one) ---------------------------
Server = servers.Server
ServerError = servers.ServerError


# --- bodies (docs/api.md) ---------------------------------------------------------------------------------
def state_json(paper: Paper, k: int) -> dict:
    s = paper.states
    return {"steering": s.steering[k].tolist(), "joint_velocity": s.joint_velocity[k].tolist()}


def allocate_body(paper: Paper, k: int, backend: str) -> dict:
    return {"robot": PAPER_ROBOT, "state": state_json(paper, k), "wrench": paper.states.wrench[k].tolist(),
            "criterion": "energy", "backend": backend}


def batch_body(paper: Paper, items: list[int], backend: str) -> dict:
    return {"robot": PAPER_ROBOT, "criterion": "energy", "backend": backend,
            "items": [{"state": state_json(paper, k), "wrench": paper.states.wrench[k].tolist()} for k in items]}


def _ok(resp, where: str):
    if resp.status_code != 200:
        raise ServerError(f"{where}: HTTP {resp.status_code}: {resp.text[:300]}")
    return resp


# --- measurements -----------------------------------------------------------------------------------------
def sequential(client, n: int, bodies: list[dict]) -> dict:
    """Concurrency 1: /healthz and /v1/allocate alternating (which goes first alternates too)."""
    times = {"allocate": [], "healthz": []}
    failures = 0
    for i in range(n):
        order = ("healthz", "allocate") if i % 2 == 0 else ("allocate", "healthz")
        for name in order:
            t0 = perf()
            body = bodies[i % len(bodies)]
            r = client.get("/healthz") if name == "healthz" else client.post("/v1/allocate", json=body)
            times[name].append(perf() - t0)
            failures += r.status_code != 200
    return {name: summarize(t) for name, t in times.items()} | {
        "failures": failures,
        **{f"{name}_throughput_rps": len(t) / sum(t) for name, t in times.items()}}


async def _concurrent(base: str, path: str, n: int, concurrency: int, bodies: list[dict] | None):
    import httpx
    limits = httpx.Limits(max_connections=concurrency, max_keepalive_connections=concurrency)
    times, failures = [], 0
    counter = iter(range(n))
    async with httpx.AsyncClient(base_url=base, limits=limits, timeout=60.0) as client:
        async def worker():
            nonlocal failures
            for i in counter:
                t0 = perf()
                r = await (client.get(path) if bodies is None else client.post(path, json=bodies[i % len(bodies)]))
                times.append(perf() - t0)
                failures += r.status_code != 200
        await asyncio.gather(*(client.get("/healthz") for _ in range(concurrency)))  # open the connections
        start = perf()
        await asyncio.gather(*(worker() for _ in range(concurrency)))
        wall = perf() - start
    return {**summarize(times), "throughput_rps": len(times) / wall, "failures": failures}


def concurrent(base: str, n: int, bodies: list[dict]) -> dict:
    return {"healthz": asyncio.run(_concurrent(base, "/healthz", n, CONCURRENCY, None)),
            "allocate": asyncio.run(_concurrent(base, "/v1/allocate", n, CONCURRENCY, bodies))}


def versus_naive(ours, naive, n: int, bodies: list[dict]) -> dict:
    """Concurrency 1: our /v1/allocate and the naive FastAPI app's (studies.naive_app), requests alternating
    between the two servers (which goes first alternates too), the same bodies."""
    times: dict[str, list[float]] = {"ours": [], "naive": []}
    failures = 0
    for i in range(n):
        for name in (("ours", "naive") if i % 2 == 0 else ("naive", "ours")):
            client = ours if name == "ours" else naive
            t0 = perf()
            r = client.post("/v1/allocate", json=bodies[i % len(bodies)])
            times[name].append(perf() - t0)
            failures += r.status_code != 200
    return {name: summarize(t) for name, t in times.items()} | {"failures": failures}


def server_cpu(server: Server, client, n: int, bodies: list[dict]) -> dict:
    """Server CPU ms per request, each endpoint in a block of its own."""
    out = {}
    for name in ("healthz", "allocate"):
        c0 = server.cpu_seconds
        for i in range(n):
            client.get("/healthz") if name == "healthz" else client.post("/v1/allocate", json=bodies[i % len(bodies)])
        c1 = server.cpu_seconds
        out[f"{name}_ms"] = None if c0 is None or c1 is None else 1e3 * (c1 - c0) / n
    out["ratio"] = ratio(out["allocate_ms"], out["healthz_ms"])
    out["requests"] = n
    return out


def batch_vs_inprocess(server: Server, client, paper: Paper, backend: str, size: int, repeats: int) -> dict:
    """One /v1/allocate/batch request of `size` items against `Allocator.step_many` on the same items,
    alternating which goes first; per allocation, wall time over the items of each (descheduled time in
    both). The service resets the Allocator it lends a request, so the in-process side resets its own."""
    items = list(range(1, min(size, len(paper) - 1) + 1))
    body = batch_body(paper, items, backend)
    s = paper.states
    alloc = Allocator(paper.robot, "energy", backend)
    args = ([s.steering[k] for k in items], [s.wrench[k] for k in items], [s.joint_velocity[k] for k in items])
    _ok(client.post("/v1/allocate/batch", json=body), "/v1/allocate/batch")  # warm-up, both sides
    alloc.step_many(*args)
    times = {"batch": [], "inprocess": []}
    cpu = {"batch": [], "inprocess": []}
    last = {}
    for rep in range(repeats):
        for name in (("batch", "inprocess") if rep % 2 == 0 else ("inprocess", "batch")):
            if name == "batch":
                c0, t0 = server.cpu_seconds, perf()
                last["batch"] = _ok(client.post("/v1/allocate/batch", json=body), "/v1/allocate/batch")
                t1, c1 = perf(), server.cpu_seconds
            else:
                c0, t0 = time.process_time(), perf()
                alloc.reset()
                last["inprocess"] = alloc.step_many(*args)
                t1, c1 = perf(), time.process_time()
            times[name].append((t1 - t0) / len(items))
            if c0 is not None and c1 is not None:
                cpu[name].append((c1 - c0) / len(items))
    served = np.array([r["torques"] for r in last["batch"].json()["results"]])
    ours = np.array([r.torques for r in last["inprocess"]])
    b, i = summarize(times["batch"]), summarize(times["inprocess"])
    cpu_ms = {k: float(np.median(v)) * 1e3 if v else None for k, v in cpu.items()}
    return ratio_target(
        "batch_vs_inprocess", "/v1/allocate/batch per allocation / Allocator.step_many per "
        "allocation, median", ours=("/v1/allocate/batch", b), reference=("Allocator.step_many", i),
        method=f"One batch request of {len(items)} items of the paper trajectory ({backend}, energy) against "
               f"Allocator.step_many on the same items after reset() (the service resets the Allocator it "
               f"lends each request), {repeats} repeats alternating which goes first; each side's wall time "
               f"over its items", batch_size=len(items), repeats=repeats,
        cpu_per_allocation_ms={"batch_server": cpu_ms["batch"], "inprocess": cpu_ms["inprocess"],
                               "ratio": ratio(cpu_ms["batch"], cpu_ms["inprocess"])},
        max_torque_deviation=float(np.abs(served - ours).max()))


def run(cfg, paper: Paper, log) -> dict:
    import httpx
    backend, n = cfg.http_backend, cfg.requests
    bodies = [allocate_body(paper, k, backend) for k in range(min(len(paper), 500))]
    out = {"backend": backend, "criterion": "energy", "requests": n,
           "server": "uvicorn api.app:app, 1 worker, 127.0.0.1, --no-access-log; client httpx on the same machine"}
    log(f"http: uvicorn on 127.0.0.1, {n} requests per measurement, backend {backend}")
    with Server() as server, httpx.Client(base_url=server.url, timeout=60.0) as client:
        _ok(client.post("/v1/allocate", json=bodies[0]), "/v1/allocate")
        for i in range(30):  # warm-up: imports, Allocator pool, connection
            client.get("/healthz")
            client.post("/v1/allocate", json=bodies[i % len(bodies)])
        c1 = out["concurrency_1"] = sequential(client, n, bodies)
        a, h = c1["allocate"], c1["healthz"]
        log(f"  c=1: /v1/allocate p50 {a['median_ms']:.3f} ms p99 {a['p99_ms']:.3f} ms; /healthz p50 "
            f"{h['median_ms']:.3f} ms p99 {h['p99_ms']:.3f} ms")
        out["server_cpu"] = server_cpu(server, client, max(n // 2, 10), bodies)
        c16 = out[f"concurrency_{CONCURRENCY}"] = concurrent(server.url, n, bodies)
        log(f"  c={CONCURRENCY}: /v1/allocate {c16['allocate']['throughput_rps']:.0f} req/s, p99 "
            f"{c16['allocate']['p99_ms']:.1f} ms; /healthz {c16['healthz']['throughput_rps']:.0f} req/s")
        batch = batch_vs_inprocess(server, client, paper, backend, cfg.batch_size, cfg.batch_repeats)
        log(f"  batch: {batch['ours_median_ms']:.3f} vs {batch['reference_median_ms']:.3f} ms per allocation")
        with Server(app="studies.naive_app:app") as naive_server, \
                httpx.Client(base_url=naive_server.url, timeout=60.0) as naive:
            for i in range(30):  # warm-up of both
                _ok(naive.post("/v1/allocate", json=bodies[i % len(bodies)]), "naive /v1/allocate")
                client.post("/v1/allocate", json=bodies[i % len(bodies)])
            vs = out["versus_naive"] = versus_naive(client, naive, n, bodies)
        log(f"  vs naive FastAPI: ours p50 {vs['ours']['median_ms']:.3f} ms, naive p50 "
            f"{vs['naive']['median_ms']:.3f} ms")
    http = ratio_target(
        "http_vs_naive_fastapi", "/v1/allocate p50 / a plain FastAPI app calling allocate() p50, concurrency 1",
        ours=("/v1/allocate", vs["ours"]), reference=("naive FastAPI + allocate()", vs["naive"]),
        method=f"Two uvicorn servers (one worker each, 127.0.0.1, --no-access-log): the service and "
               f"studies/naive_app.py (a FastAPI endpoint that calls allocate() with the same backend, "
               f"{backend}); httpx clients on the same machine, {n} requests to each, alternating between the "
               f"two servers, paper trajectory states (energy); /healthz of the service beside it: p50 "
               f"{h['median_ms']:.3f} ms", requests=n, failures=vs["failures"],
        healthz_p50_ms=h["median_ms"], allocate_c1_p50_ms=a["median_ms"])
    out["targets"] = [http, batch]
    return out


# --- the server under pyinstrument ------------------------------------------------------------------------
def profile_server(cfg, paper: Paper, profile_dir: str | None) -> dict:
    """The uvicorn process under pyinstrument while it serves /v1/allocate, then /healthz (a server each).

    pyinstrument samples the server's main thread: the event loop (HTTP parsing, middleware, routing,
    request validation, response serialisation, and the waits for the thread pool where the sync endpoints
    run). Reported per request, by function, cumulative, where the time splits."""
    import httpx
    tmp = Path(tempfile.mkdtemp(prefix="bench-profile-"))
    n = min(cfg.requests, 300 if cfg.quick else 1000)
    bodies = [allocate_body(paper, k, cfg.http_backend) for k in range(min(len(paper), 500))]
    out = {"label": "uvicorn server (event loop)", "requests": n}
    for endpoint in ("/v1/allocate", "/healthz"):
        path = tmp / f"server{endpoint.replace('/', '_')}.json"
        with Server(profile_path=str(path)) as server, httpx.Client(base_url=server.url, timeout=60) as client:
            for i in range(n):
                client.get(endpoint) if endpoint == "/healthz" else client.post(endpoint, json=bodies[i % len(bodies)])
        if not path.exists():
            out[endpoint] = {"error": "pyinstrument wrote no profile"}
            continue
        if profile_dir:
            Path(profile_dir).mkdir(parents=True, exist_ok=True)
            (Path(profile_dir) / path.name).write_text(path.read_text())
        out[endpoint] = request_path_profile(json.loads(path.read_text())["root_frame"], n)
    return out


def request_path_profile(root: dict, requests: int, top: int = 14) -> dict:
    """Per-request wall time (ms) of each function under uvicorn's run_asgi, counted once per path, leaving
    out pass-through frames (whose time is all in one child): what remains is where the time splits."""
    cumulative: dict[str, float] = {}
    through: dict[str, float] = {}
    total = 0.0

    def walk(frame, stack, inside):
        nonlocal total
        fn = frame.get("function", "")
        key = f"{fn} ({frame.get('file_path_short', '')}:{frame.get('line_no', '')})"
        children = frame.get("children", ())
        if not inside and fn.endswith("run_asgi"):
            inside = True
            total += frame["time"]
        if inside and key not in stack:
            cumulative[key] = cumulative.get(key, 0.0) + frame["time"]
            if max((c["time"] for c in children), default=0.0) >= 0.97 * frame["time"]:
                through[key] = through.get(key, 0.0) + frame["time"]
        for child in children:
            walk(child, stack | {key}, inside)

    walk(root, frozenset(), False)
    ranked = sorted(cumulative.items(), key=lambda kv: -kv[1])
    kept = [(k, v) for k, v in ranked if not k.startswith("[") and v >= 0.01 * total
            and through.get(k, 0.0) < 0.9 * v][:top]
    return {"requests": requests, "ms_per_request": 1e3 * total / max(requests, 1),
            "functions": [{"function": k, "ms_per_request": 1e3 * v / max(requests, 1)} for k, v in kept]}
