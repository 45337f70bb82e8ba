"""Bounded load test on loopback: 2,000 allocations at concurrency 16 against the real server, mixed
backends, criteria and states (some saturated). No failures but the documented load shedding (503
`overloaded` / `time_limit` when a request's deadline passes, at most 1 % of them), every torque vector
within the limits computed here, every optimal answer meets its wrench. No timing assertions: the numbers
are printed."""

from __future__ import annotations

import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from apihelp import ROBOT, criteria_of, expected_limits, installed_backends

REQUESTS = 2000
CONCURRENCY = 16


def _bodies(n: int) -> list[dict]:
    rng = np.random.default_rng(20261213)
    backends = installed_backends()
    out = []
    for k in range(n):
        backend = backends[k % len(backends)]
        crits = criteria_of(backend)
        body = {"robot": ROBOT, "backend": backend, "criterion": crits[int(rng.integers(len(crits)))],
                "state": {"steering": rng.uniform(-np.pi, np.pi, 4).round(6).tolist()},
                "wrench": (rng.normal(0, 25, 3) * [1, 1, 0.2]).round(6).tolist()}
        kind = k % 3
        if kind == 0:
            body["state"]["joint_velocity"] = rng.normal(0, 3, 8).round(6).tolist()
        elif kind == 1:
            body["state"]["twist"] = rng.normal(0, 0.5, 3).round(6).tolist()
        if k % 10 == 7:
            body["wrench"] = [2000.0, -1500.0, 300.0]  # beyond the limits
        out.append(body)
    return out


def test_load(server, robot):
    bodies = _bodies(REQUESTS)
    local = threading.local()
    clients = []

    def send(body):
        c = getattr(local, "client", None)
        if c is None:
            c = local.client = server.client()
            clients.append(c)
        try:
            r = c.post("/v1/allocate", json=body)
            return r.status_code, r.json()
        except Exception as e:  # noqa: BLE001 - counted as a failure
            return None, repr(e)

    t0 = time.perf_counter()
    with ThreadPoolExecutor(CONCURRENCY) as pool:
        answers = list(pool.map(send, bodies))
    elapsed = time.perf_counter() - t0
    for c in clients:
        c.close()

    shed = [(b, a) for b, a in zip(bodies, answers)
            if a[0] == 503 and isinstance(a[1], dict) and a[1].get("error") in ("overloaded", "time_limit")]
    failures = [(b, a) for b, a in zip(bodies, answers) if a[0] != 200 and (b, a) not in shed]
    outside, missed, saturated = 0, 0, 0
    for body, (status, res) in zip(bodies, answers):
        if status != 200:
            continue
        lo, up = expected_limits(robot, body)
        tau = np.array(res["torques"], dtype=float)
        outside += int(tau.shape != lo.shape or not (np.all(tau >= lo) and np.all(tau <= up)))
        if res["status"] == "optimal":
            C = robot.constraint_matrix(body["state"]["steering"])
            F = np.array(body["wrench"])
            missed += int(np.max(np.abs(C.T @ tau - F)) > 1e-6 * (1 + np.max(np.abs(F))))
        else:
            saturated += 1
    print(f"\nload: {REQUESTS} requests, concurrency {CONCURRENCY}, {len(failures)} failures, {len(shed)} shed, "
          f"{saturated} saturated, {elapsed:.1f} s ({REQUESTS / elapsed:.0f} req/s), "
          f"{len(installed_backends())} backends")
    assert not failures, failures[:3]
    assert len(shed) <= REQUESTS // 100, shed[:3]
    assert outside == 0
    assert missed == 0
    assert saturated >= REQUESTS // 10
