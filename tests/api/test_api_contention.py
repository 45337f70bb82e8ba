"""The service's promises when the CPU is the bottleneck (issue 27), on a real uvicorn server with the client on
the same machine: 30 slow gpm requests in flight (energy_zone, one joint's limits 5e-7 N m wide, time_limit 2 s,
studies.bench_contention's load), a client polling /healthz and one sending ordinary osqp requests.

The bounds are loose (the bench's targets, `healthz_p99_contended_ms` <= 50 ms, `fast_p99_contended_ms` <= 100 ms,
`slow_latency_over_limit_s` <= 0.5 s, are for `pcw-allocator bench` on a quiet machine): on a shared or a 2-core
CI machine the scheduler, not the service, sets the tail. Before the solve processes (the solves holding the GIL
in the server's threads, and a request's wait not bounded by its time limit) the same load gave /healthz p99
0.2-0.5 s, the osqp request p99 0.5-0.7 s and slow answers up to 10.6 s, 8.6 s over their time limit."""

from __future__ import annotations

import json

from studies.bench_contention import SLOW_TIME_LIMIT, contended

SECONDS = 8.0
OVER_LIMIT_S = 2.5  # every slow request answered within its time_limit + this (the goal: 0.5)
HEALTHZ_P99_MS = 500.0
FAST_P99_MS = 1000.0


def test_health_fast_requests_and_deadlines_hold_under_slow_python_solves(start_server):
    server = start_server()
    run = contended(server.url, SECONDS)
    print(json.dumps(run, indent=1))
    assert run["healthz"]["status_counts"] == {"200": run["healthz"]["n"]} and run["healthz"]["n"] > 20
    assert run["fast"]["status_counts"] == {"200": run["fast"]["n"]} and run["fast"]["n"] > 20
    slow = run["slow"]
    assert slow["not_200_or_503"] == 0, slow
    worst = SLOW_TIME_LIMIT + slow["max_over_limit_s"]
    assert slow["max_over_limit_s"] <= OVER_LIMIT_S, f"a slow request took {worst:.2f} s"
    assert run["healthz"]["p99_ms"] <= HEALTHZ_P99_MS, run["healthz"]
    assert run["fast"]["p99_ms"] <= FAST_P99_MS, run["fast"]
    assert "Traceback" not in server.log_text()
