"""The service under load (issue 12): `/healthz` p99 while slow solves saturate the service, and
`/v1/allocate` p99 at concurrency 16 with a mixed-backend load, on a real uvicorn server.

`measure(quick)` returns {"targets": [...]} for `pcw-allocator bench`:
- `healthz_p99_saturated_ms`: /healthz p99 while 2 x PCW_MAX_QUEUED gpm requests that each run to their
  time limit keep every gpm solve thread busy and its queue full (goal < 50 ms);
- `allocate_p99_c16_mixed_ms`: /v1/allocate p99 (and p50) at concurrency 16, requests cycling through
  osqp, clarabel, newton, gpm and qpsolvers:daqp on the paper robot (the issue sets no goal; this one,
  1 s, is ours: a tenth of the default deadline).
"""

from __future__ import annotations

import asyncio
import time

import numpy as np

from studies.servers import running

GOOD = {"robot": "paper-4pcw", "state": {"steering": [0.1, 0.2, 0.3, 0.4],
                                         "joint_velocity": [1, 0, 1, 0, 1, 0, 1, 0]},
        "wrench": [20.0, -10.0, 3.0], "criterion": "energy"}
SLOW = {**GOOD, "criterion": "paper", "backend": "gpm",
        "options": {"start": "all_ones", "tolerance": 1e-14, "max_iterations": 1_000_000, "time_limit": 2.0,
                    "preconditioner": "none"}}
MIXED = ("osqp", "clarabel", "newton", "gpm", "qpsolvers:daqp")


def _pct(xs: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(xs) * 1e3, q)) if xs else float("nan")


async def _saturated_healthz(url: str, probes: int, slow: int) -> dict:
    import httpx

    async with httpx.AsyncClient(base_url=url, timeout=120) as c:
        tasks = [asyncio.create_task(c.post("/v1/allocate", json=SLOW)) for _ in range(slow)]
        await asyncio.sleep(0.5)
        lat = []
        for _ in range(probes):
            t0 = time.perf_counter()
            r = await c.get("/healthz")
            lat.append(time.perf_counter() - t0)
            assert r.status_code == 200
            await asyncio.sleep(0.01)
        codes = [r.status_code for r in await asyncio.gather(*tasks)]
    return {"p50_ms": _pct(lat, 50), "p99_ms": _pct(lat, 99), "probes": probes, "slow_requests": slow,
            "slow_status_counts": {str(k): codes.count(k) for k in sorted(set(codes))}}


async def _mixed(url: str, requests: int, concurrency: int) -> dict:
    import httpx

    lat: list[float] = []
    codes: list[int] = []
    rng = np.random.default_rng(0)
    bodies = [{**GOOD, "backend": MIXED[k % len(MIXED)], "wrench": (np.array(GOOD["wrench"]) *
               rng.uniform(0.5, 1.5)).tolist()} for k in range(requests)]
    queue: asyncio.Queue = asyncio.Queue()
    for b in bodies:
        queue.put_nowait(b)

    async def worker(c):
        while not queue.empty():
            body = queue.get_nowait()
            t0 = time.perf_counter()
            r = await c.post("/v1/allocate", json=body)
            lat.append(time.perf_counter() - t0)
            codes.append(r.status_code)

    async with httpx.AsyncClient(base_url=url, timeout=120,
                                 limits=httpx.Limits(max_connections=concurrency)) as c:
        t0 = time.perf_counter()
        await asyncio.gather(*(worker(c) for _ in range(concurrency)))
        wall = time.perf_counter() - t0
    return {"p50_ms": _pct(lat, 50), "p99_ms": _pct(lat, 99), "requests": requests, "concurrency": concurrency,
            "throughput_per_s": requests / wall, "status_counts": {str(k): codes.count(k) for k in sorted(set(codes))}}


def measure(quick: bool = False) -> dict:
    probes, requests = (100, 300) if quick else (400, 2000)
    env = {"PCW_SOLVE_TIME_LIMIT": "3", "PCW_MAX_QUEUED": "8"}
    with running(env) as url:
        health = asyncio.run(_saturated_healthz(url, probes, slow=16))
    with running() as url:
        mixed = asyncio.run(_mixed(url, requests, 16))
    return {"targets": [
        {"name": "healthz_p99_saturated_ms", "value": health["p99_ms"], "goal": 50.0, "op": "<=",
         "met": health["p99_ms"] <= 50.0, **health},
        {"name": "allocate_p99_c16_mixed_ms", "value": mixed["p99_ms"], "goal": 1000.0, "op": "<=",
         "met": mixed["p99_ms"] <= 1000.0, **mixed},
    ]}


if __name__ == "__main__":
    import json
    import sys

    print(json.dumps(measure("--quick" in sys.argv), indent=1))
