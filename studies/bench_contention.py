"""The service when the CPU is the bottleneck (issue 27): `/healthz`, an ordinary request and slow requests'
deadlines while 30 slow pure-Python solves are in flight, on a real uvicorn server, the client on the same
machine.

The load (`contended`):

- 30 slow clients, each sending `SLOW` back to back: `gpm` on `energy_zone`, paper-4pcw, with joint 0's
  limits 5e-7 N m wide (gpm then runs to its `time_limit` of 2 s); after a 503 a client waits 0.1 s before
  it sends again (a polite retry: without the pause 30 clients resending at once measure a flood of refusals,
  not the solves);
- one client polling `GET /healthz` every 20 ms;
- one client sending the ordinary request `FAST` (osqp, `energy`) every 20 ms.

Each client runs in a thread of its own with its own connection, so that no client's wait delays another's
measurement. Targets for `pcw-allocator bench`:

- `healthz_p99_contended_ms`: /healthz p99 (goal <= 50 ms);
- `fast_p99_contended_ms`: the ordinary request's p99 (goal <= 100 ms);
- `slow_latency_over_limit_s`: the largest latency of a slow request beyond its own `time_limit` (goal
  <= 0.5 s), with every slow answer 200 or 503.

`python -m studies.bench_contention [--quick] [--url URL]` prints the JSON (with --url: against a server
already running, e.g. another checkout's, for a side-by-side run).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import threading
import time

import numpy as np

from .servers import Server

STEERING = [0.1, 0.2, 0.3, 0.4]
VELOCITY = [1, 0, 1, 0, 1, 0, 1, 0]
REST_LOWER = [-5.2974, -4.599873684] * 4
REST_UPPER = [5.2974, 4.599873684] * 4
SLOW_TIME_LIMIT = 2.0  # s, the slow requests' own options.time_limit
NARROW = 5e-7  # N m, the width of joint 0's limits in the slow requests
FAST = {"robot": "paper-4pcw", "state": {"steering": STEERING, "joint_velocity": VELOCITY},
        "wrench": [20.0, -10.0, 3.0], "criterion": "energy", "backend": "osqp"}
SLOW = {**FAST, "criterion": "energy_zone", "backend": "gpm", "options": {"time_limit": SLOW_TIME_LIMIT},
        "limits": {"lower": [0.2, *REST_LOWER[1:]], "upper": [0.2 + NARROW, *REST_UPPER[1:]]}}
SLOW_CLIENTS = 30
PROBE_PERIOD = 0.02  # s between two probes of one prober
RETRY_PAUSE = 0.1  # s a slow client waits after a 503
LOADER_START_S = 60.0  # s at most for the slow clients' process to start (its imports)
WARM_UP_S = 60.0  # s at most until a first slow request is answered 200 (a new server's processes start)
GOALS = {  # name -> (description, op, goal)
    "healthz_p99_contended_ms": ("GET /healthz p99 with 30 slow gpm requests in flight (ms)", "<=", 50.0),
    "fast_p99_contended_ms": ("an ordinary osqp POST /v1/allocate p99 with 30 slow gpm requests in flight (ms)",
                              "<=", 100.0),
    "slow_latency_over_limit_s": ("largest latency of a slow request beyond its own time_limit (s; every answer "
                                  "200 or 503)", "<=", 0.5),
}


def _pct(xs: list[float], q: float) -> float | None:
    return float(np.percentile(np.asarray(xs), q)) if xs else None


def _counts(codes: list) -> dict:
    return {str(k): codes.count(k) for k in sorted(set(codes), key=str)}


def _prober(url: str, method: str, path: str, body: dict | None, stop: threading.Event, out: dict) -> None:
    import httpx

    lat, codes = out.setdefault("latency_s", []), out.setdefault("codes", [])
    with httpx.Client(base_url=url, timeout=60) as c:
        while not stop.is_set():
            t0 = time.perf_counter()
            try:
                r = c.request(method, path, json=body)
                codes.append(r.status_code)
            except httpx.HTTPError as e:
                codes.append(type(e).__name__)
            lat.append(time.perf_counter() - t0)
            stop.wait(PROBE_PERIOD)


def _slow_load(url: str, clients: int, started, finish, results) -> None:
    """In a process of its own (so that its threads never hold the probers' interpreter): `clients` slow clients
    until `finish` is set; puts {"latency_s", "codes"} on the results queue."""
    stop, lock = threading.Event(), threading.Lock()
    out: dict = {"latency_s": [], "codes": []}
    threads = [threading.Thread(target=_slow_client, args=(url, stop, out, lock), daemon=True) for _ in range(clients)]
    for t in threads:
        t.start()
    started.set()
    finish.wait()
    stop.set()
    for t in threads:
        t.join(60 + SLOW_TIME_LIMIT)
    results.put(out)


def _slow_client(url: str, stop: threading.Event, out: dict, lock: threading.Lock) -> None:
    """One slow client: SLOW back to back, RETRY_PAUSE after an answer other than 200."""
    import httpx

    with httpx.Client(base_url=url, timeout=120) as c:
        while not stop.is_set():
            t0 = time.perf_counter()
            try:
                code: object = c.post("/v1/allocate", json=SLOW).status_code
            except httpx.HTTPError as e:
                code = type(e).__name__
            with lock:
                out.setdefault("latency_s", []).append(time.perf_counter() - t0)
                out.setdefault("codes", []).append(code)
            if code != 200:
                stop.wait(RETRY_PAUSE)


def contended(url: str, seconds: float, slow_clients: int = SLOW_CLIENTS) -> dict:
    """Run the load for `seconds` (after 0.5 s of slow load alone) and summarise what each client saw."""
    import httpx

    with httpx.Client(base_url=url, timeout=60) as c:  # warm: the Allocators built, the solve processes up
        c.post("/v1/allocate", json=FAST)
        until = time.monotonic() + WARM_UP_S
        while c.post("/v1/allocate", json=SLOW).status_code != 200 and time.monotonic() < until:
            time.sleep(0.2)
    ctx = multiprocessing.get_context("spawn")
    results, started, finish = ctx.Queue(), ctx.Event(), ctx.Event()
    loader = ctx.Process(target=_slow_load, args=(url, slow_clients, started, finish, results), daemon=True)
    loader.start()
    started.wait(LOADER_START_S)
    time.sleep(0.5)
    probes_stop = threading.Event()
    health: dict = {}
    fast: dict = {}
    probers = [threading.Thread(target=_prober, args=(url, "GET", "/healthz", None, probes_stop, health), daemon=True),
               threading.Thread(target=_prober, args=(url, "POST", "/v1/allocate", FAST, probes_stop, fast),
                                daemon=True)]
    for t in probers:
        t.start()
    time.sleep(seconds)
    probes_stop.set()
    for t in probers:
        t.join(60)
    finish.set()
    slow = results.get(timeout=120 + SLOW_TIME_LIMIT)
    loader.join(10)

    def side(d: dict) -> dict:
        ms = [x * 1e3 for x in d.get("latency_s", [])]
        return {"n": len(ms), "p50_ms": _pct(ms, 50), "p99_ms": _pct(ms, 99), "max_ms": max(ms, default=None),
                "status_counts": _counts(d.get("codes", []))}

    slow_lat = slow.get("latency_s", [])
    over = [t - SLOW_TIME_LIMIT for t in slow_lat]
    return {"seconds": seconds, "slow_clients": slow_clients, "healthz": side(health), "fast": side(fast),
            "slow": {**side(slow), "max_over_limit_s": max(over, default=None),
                     "over_limit_plus_0.5": sum(o > 0.5 for o in over),
                     "not_200_or_503": sum(c not in (200, 503) for c in slow.get("codes", []))}}


def targets(run: dict) -> list[dict]:
    """The three targets of issue 27 from one contended() run."""
    values = {"healthz_p99_contended_ms": run["healthz"]["p99_ms"], "fast_p99_contended_ms": run["fast"]["p99_ms"],
              "slow_latency_over_limit_s": run["slow"]["max_over_limit_s"]}
    bad_status = run["slow"]["not_200_or_503"] or set(run["fast"]["status_counts"]) - {"200"} or \
        set(run["healthz"]["status_counts"]) - {"200"}
    out = []
    for name, value in values.items():
        description, op, goal = GOALS[name]
        met = None if value is None else bool(value <= goal) and not bad_status
        out.append({"name": name, "description": description, "value": value, "goal": goal, "op": op, "met": met,
                    "method": "studies.bench_contention: real uvicorn server, clients on the same machine",
                    **{k: run[k] for k in ("seconds", "slow_clients", "healthz", "fast", "slow")}})
    return out


def measure(quick: bool = False) -> dict:
    seconds = 8.0 if quick else 20.0
    with Server() as server:
        run = contended(server.url, seconds)
    return {"targets": targets(run), "run": run}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--url", help="measure a server already running at this URL")
    parser.add_argument("--seconds", type=float)
    args = parser.parse_args()
    if args.url:
        print(json.dumps(contended(args.url, args.seconds or (8.0 if args.quick else 20.0)), indent=1))
    else:
        print(json.dumps(measure(args.quick), indent=1))


if __name__ == "__main__":
    main()
