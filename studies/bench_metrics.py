"""What the Prometheus metrics cost: `/v1/allocate` latency with metrics on against off (docs/metrics.md).

`measure(quick)` starts two real uvicorn servers on free 127.0.0.1 ports, one with `PCW_METRICS=1` and one
with `PCW_METRICS=0`, warms both up, then sends the same requests to both side by side, alternating (the
order within each pair drawn at random, so neither server always goes first), and compares the client-side
latency percentiles. The target `metrics_overhead` is p50(on) / p50(off) <= 1.05. Both servers are stopped
by their PID afterwards. `pcw-allocator bench` calls it.
"""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np

from studies import servers

GOAL = 1.05


def _start(metrics: bool) -> tuple[subprocess.Popen, str]:
    return servers.start({"PCW_METRICS": "1" if metrics else "0"})


def _stop(proc: subprocess.Popen) -> None:
    """Stop one server we started, by its PID."""
    servers.stop(proc)


def _bodies(count: int, rng: np.random.Generator) -> list[dict]:
    """/v1/allocate requests of the README's kind: paper robot, energy criterion, osqp, varied states."""
    out = []
    for _ in range(count):
        out.append({"robot": "paper-4pcw",
                    "state": {"steering": rng.uniform(-np.pi, np.pi, 4).tolist(),
                              "joint_velocity": rng.uniform(-2, 2, 8).tolist()},
                    "wrench": [float(rng.uniform(-30, 30)), float(rng.uniform(-30, 30)), float(rng.uniform(-5, 5))],
                    "criterion": "energy", "backend": "osqp"})
    return out


def measure(quick: bool) -> dict:
    """Latency of /v1/allocate with metrics on and off, measured side by side; the `metrics_overhead` target."""
    import httpx

    pairs, warmup = (300, 50) if quick else (2000, 200)
    rng = np.random.default_rng(17)
    bodies = _bodies(64, rng)
    procs = []
    try:
        on_proc, on_url = _start(True)
        procs.append(on_proc)
        off_proc, off_url = _start(False)
        procs.append(off_proc)
        with httpx.Client(base_url=on_url, timeout=60) as on, httpx.Client(base_url=off_url, timeout=60) as off:
            clients = {"on": on, "off": off}
            checks = {name: c.get("/metrics").status_code for name, c in clients.items()}
            times = {"on": [], "off": []}
            for k in range(warmup + pairs):
                body = bodies[k % len(bodies)]
                order = ("on", "off") if rng.random() < 0.5 else ("off", "on")
                for name in order:
                    t0 = time.perf_counter()
                    r = clients[name].post("/v1/allocate", json=body)
                    dt = time.perf_counter() - t0
                    if r.status_code != 200:
                        raise RuntimeError(f"/v1/allocate (metrics {name}) answered {r.status_code}: {r.text[:300]}")
                    if k >= warmup:
                        times[name].append(dt * 1e3)
            scraped = on.get("/metrics").text
    finally:
        for p in procs:
            _stop(p)
    on_ms, off_ms = np.array(times["on"]), np.array(times["off"])
    p50_on, p50_off = float(np.percentile(on_ms, 50)), float(np.percentile(off_ms, 50))
    ratio = p50_on / p50_off
    counted = 0.0
    for line in scraped.splitlines():  # the "on" server counted the requests it served
        if line.startswith('pcw_http_requests_total{method="POST",route="/v1/allocate",status="200"}'):
            counted = float(line.rsplit(" ", 1)[1])
    return {"targets": [{
        "name": "metrics_overhead", "value": ratio, "goal": GOAL, "op": "<=", "met": bool(ratio <= GOAL),
        "p50_on_ms": p50_on, "p50_off_ms": p50_off,
        "p99_on_ms": float(np.percentile(on_ms, 99)), "p99_off_ms": float(np.percentile(off_ms, 99)),
        "requests": int(pairs), "warmup": int(warmup),
        "metrics_status": checks, "counted_by_server": counted,
        "method": "two uvicorn servers (PCW_METRICS=1 / 0) side by side on 127.0.0.1, alternating /v1/allocate "
                  "requests in random order per pair; client-side latency, keep-alive",
    }]}


if __name__ == "__main__":
    import json

    print(json.dumps(measure("--quick" in sys.argv), indent=2))
