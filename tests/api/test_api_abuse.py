"""The service under abuse (issue 12): no request can poison, starve or outlast another, and work is refused
before it is done. Real uvicorn servers on loopback, real concurrent clients; the bounds asserted are
generous (seconds, where the old behaviour was tens of seconds) so that a loaded machine cannot flake them."""

from __future__ import annotations

import concurrent.futures as cf
import os
import signal
import socket
import time

import httpx
import numpy as np
import pytest
from apihelp import ROBOT

GOOD = {"robot": ROBOT, "state": {"steering": [0.1, 0.2, 0.3, 0.4], "joint_velocity": [1, 0, 1, 0, 1, 0, 1, 0]},
        "wrench": [20.0, -10.0, 3.0], "criterion": "energy", "backend": "clarabel"}
# a gpm call that runs until its time limit: the non-convex criterion from all-ones at a tolerance it cannot meet
SLOW_GPM = {**GOOD, "criterion": "paper", "backend": "gpm",
            "options": {"start": "all_ones", "tolerance": 1e-14, "max_iterations": 1_000_000, "time_limit": 1.0,
                        "preconditioner": "none"}}


def corpus() -> list[dict]:
    rng = np.random.default_rng(12)
    out = []
    for k in range(12):
        body = {**GOOD, "backend": ["clarabel", "osqp", "newton", "cvxpy"][k % 4],
                "criterion": ["energy", "energy_zone", "min_norm"][k % 3],
                "state": {"steering": rng.uniform(-3, 3, 4).tolist(), "joint_velocity": rng.normal(0, 1, 8).tolist()},
                "wrench": rng.normal(0, 15, 3).tolist()}
        out.append(body)
    return out


HOSTILE = [
    {**GOOD, "options": {"delta": 5e-324}},  # once poisoned every later clarabel request of the worker
    {**GOOD, "options": {"delta": 1e-12}},
    {**GOOD, "backend": "osqp", "options": {"time_limit": 1e-9}, "wrench": [17.3, -4.1, 1.7]},
    {**GOOD, "wrench": [1e5, -1e5, 1e4]},
    {**GOOD, "backend": "cvxpy", "options": {"solver": "SCIPY"}},
    {**GOOD, "backend": "osqp", "failed_joints": [0, 1, 2, 3, 4, 5, 6]},
    {**GOOD, "backend": ""},
]


def test_hostile_prefix_leaves_no_trace(start_server):
    """The same corpus answered by a fresh server and by one that first took the hostile requests: equal to
    1e-7 N m (every request resets its Allocator: iterates and rho start anew, a failed solve drops its
    workspace; what is left is OSQP's set-up scaling, far inside its 1e-9 tolerance with polishing)."""
    fresh, used = start_server(), start_server()
    with fresh.client() as a, used.client() as b:
        expected = [a.post("/v1/allocate", json=body).json() for body in corpus()]
        statuses = [b.post("/v1/allocate", json=body).status_code for body in HOSTILE]
        assert 500 not in statuses and statuses[0] == 422 and statuses[1] == 422 and statuses[6] == 422
        for _ in range(2):
            got = [b.post("/v1/allocate", json=body).json() for body in corpus()]
            for e, g in zip(expected, got):
                assert e["status"] == g["status"], (e, g)
                assert np.max(np.abs(np.subtract(e["torques"], g["torques"]))) <= 1e-7, (e, g)


def test_validation_names_the_field(client):
    for body, field in ((HOSTILE[0], "options.delta"), (HOSTILE[1], "options.delta"), (HOSTILE[4], "options.solver"),
                        (HOSTILE[6], "backend"), ({**GOOD, "backend": "cvxpy", "criterion": "energy_zone",
                                                   "options": {"solver": "DAQP"}}, "options.solver")):
        r = client.post("/v1/allocate", json=body)
        assert r.status_code == 422 and r.json()["field"] == field, r.text
    schema = client.get("/openapi.json").json()["components"]["schemas"]
    assert schema["AllocationOptions"]["properties"]["tolerance"]["anyOf"][0]["maximum"] == 1e6


def test_slow_solves_starve_neither_healthz_nor_other_backends(start_server):
    """60 gpm requests that each run to their 1 s time limit once blocked /healthz for 21 s and an unrelated
    osqp request for 20 s. Now gpm queues in its own pool (or is shed), /healthz is answered on the event loop."""
    s = start_server({"PCW_SOLVE_TIME_LIMIT": "3"})
    with cf.ThreadPoolExecutor(40) as ex, s.client() as c:
        slow = [ex.submit(httpx.post, s.url + "/v1/allocate", json=SLOW_GPM, timeout=60) for _ in range(30)]
        time.sleep(1.0)
        health = []
        for _ in range(10):
            t0 = time.perf_counter()
            assert c.get("/healthz").status_code == 200
            health.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        fast = c.post("/v1/allocate", json={**GOOD, "backend": "osqp"})
        fast_s = time.perf_counter() - t0
        codes = [f.result().status_code for f in slow]
    assert max(health) < 2.0, health
    assert fast.status_code == 200 and fast_s < 5.0, fast_s
    assert set(codes) <= {200, 503} and 500 not in codes
    shed = [f.result() for f in slow if f.result().status_code == 503]
    assert all("retry-after" in r.headers or r.json()["error"] == "time_limit" for r in shed)


def test_the_deadline_bounds_latency(start_server):
    """Four slow requests with a 2 s cap: each is answered (or shed) within the cap plus the grace, counted
    from its arrival; once the 4th returned after 40 s."""
    s = start_server({"PCW_SOLVE_TIME_LIMIT": "2", "PCW_SOLVE_THREADS": "1"})
    body = {**SLOW_GPM, "options": {**SLOW_GPM["options"], "time_limit": 30.0}}

    def timed():
        t0 = time.perf_counter()
        r = httpx.post(s.url + "/v1/allocate", json=body, timeout=60)
        return r, time.perf_counter() - t0

    with cf.ThreadPoolExecutor(4) as ex:
        results = list(ex.map(lambda _: timed(), range(4)))
    for r, elapsed in results:
        assert r.status_code in (200, 503) and elapsed < 2 + 0.25 + 1.5, (r.status_code, elapsed, r.text)


def test_auth_before_the_body_and_batch_cap_before_parsing(auth_server):
    from apihelp import AUTH_MAX_BATCH, TOKEN
    with auth_server.client() as c:
        r = c.post("/v1/allocate", content=b"{not json", headers={"content-type": "application/json"})
        assert r.status_code == 401  # not 422: nothing of the body is looked at without the token
        items = [{"state": GOOD["state"], "wrench": GOOD["wrench"]}] * (AUTH_MAX_BATCH + 1)
        r = c.post("/v1/allocate/batch", json={"robot": ROBOT, "items": items},
                   headers={"Authorization": f"Bearer {TOKEN}"})
        assert r.status_code == 422 and r.json()["field"] == "items"


def test_half_open_upload_is_dropped(start_server):
    s = start_server({"PCW_BODY_TIMEOUT": "1"})
    host, port = s.url.removeprefix("http://").split(":")
    with socket.create_connection((host, int(port)), timeout=10) as sock:
        sock.sendall(b"POST /v1/allocate HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                     b"Content-Length: 1000\r\n\r\n{\"robot\"")
        t0 = time.perf_counter()
        reply = sock.recv(4096)
        assert b" 408 " in reply.split(b"\r\n", 1)[0] and time.perf_counter() - t0 < 5


def test_non_ascii_token_is_refused_at_start_up():
    from pydantic import ValidationError

    from api.settings import Settings
    with pytest.raises(ValidationError, match="ASCII"):
        Settings(token="schlüssel")


@pytest.mark.parametrize("kind,status", [("nan", 200), ("shape", 200), ("fail", 200), ("hang", 503)])
def test_injected_faults_are_bounded_and_recovered(fake_backend_client, kind, status):
    """A backend that returns NaN, the wrong shape, fails, or hangs past its deadline: answered in bounded time
    (by a certified fallback where one can answer, issue 26; a 503 at the deadline for the hang), and the next
    ordinary request is answered."""
    with fake_backend_client(solve_time_limit=0.5, deadline_grace=0.1) as c:
        t0 = time.perf_counter()
        r = c.post("/v1/allocate", json={**GOOD, "backend": f"fake:{kind}"})
        assert r.status_code == status and time.perf_counter() - t0 < 2.5, r.text
        assert c.post("/v1/allocate", json=GOOD).status_code == 200


def _children(pid: int) -> list[int]:
    """The live worker processes of a uvicorn supervisor (not its resource tracker, not zombies)."""
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as fh:
                    fields = fh.read().rsplit(")", 1)[1].split()
                with open(f"/proc/{entry}/cmdline", "rb") as fh:
                    cmdline = fh.read()
            except OSError:
                continue
            if int(fields[1]) == pid and fields[0] != "Z" and b"resource_tracker" not in cmdline:
                out.append(int(entry))
    return out


def test_a_killed_worker_is_replaced_and_only_its_requests_fail(start_server):
    s = start_server(workers=2)
    workers = _children(s.proc.pid)
    assert len(workers) == 2
    victim = workers[0]
    ok = failed = 0
    with s.client() as c:
        for k in range(60):
            if k == 10:
                os.kill(victim, signal.SIGKILL)  # a worker this test's server started, by its PID
            try:
                r = c.post("/v1/allocate", json={**GOOD, "backend": "osqp"})
                ok += r.status_code == 200
            except httpx.HTTPError:
                failed += 1
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and victim in _children(s.proc.pid):
            time.sleep(0.2)
        while time.monotonic() < deadline and len(_children(s.proc.pid)) < len(workers):
            time.sleep(0.2)
        assert c.get("/healthz").status_code == 200
    assert victim not in _children(s.proc.pid) and len(_children(s.proc.pid)) == 2
    assert failed <= 2 and ok >= 58
