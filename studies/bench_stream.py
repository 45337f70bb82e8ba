"""Benchmarks of the WebSocket /v1/stream (issue 14): `measure(quick) -> dict`, called by `pcw-allocator bench`.

On a real uvicorn server (`studies.servers.Server`: a subprocess on a free 127.0.0.1 port, stopped by its
PID), over the paper
trajectory (paper-4pcw, `energy`, `osqp`, each step warm-started from the one before everywhere):

- `stream_vs_step`: one stream round trip (`api.client.StreamClient.step`) per step against one in-process
  `Allocator.step`, p50 over p50; goal <= 3.
- `stream_vs_http`: the stream round trip against one `POST /v1/allocate` per step (a keep-alive httpx
  client, the previous torques as `warm_start`), p50 over p50; goal <= 0.5.
- `setup.latency.step_response`: `Allocator.step` plus the response built and serialised in process (what
  the server does per step, without the transport), to tell the transport's share from the response's.
- `sustained_steps_per_s`: steps per second answered in all, one step in flight per connection, on 1 and on
  16 connections at once (clients in threads of this process).

The three latencies are measured interleaved, in rounds over the same steps, so that the machine's load
weighs on each alike. Run alone: `python -m studies.bench_stream [--quick]` prints the JSON.
"""

from __future__ import annotations

import argparse
import json
import threading
import time

import numpy as np

from .servers import Server

ROBOT = "paper-4pcw"
BACKEND = "osqp"
CRITERION = "energy"
GOALS = {
    "stream_vs_step": ("stream round trip per step / in-process Allocator.step (p50)", "<=", 3.0),
    "stream_vs_http": ("stream round trip per step / POST /v1/allocate per step (p50)", "<=", 0.5),
}
perf = time.perf_counter


def _stats(times_s: list[float]) -> dict:
    a = np.asarray(times_s) * 1e3
    return {"p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)), "count": int(a.size)}


def _steps(quick: bool) -> list[tuple[dict, list[float]]]:
    from allocator import load_robot
    from allocator.trajectory import trajectory_states

    traj = trajectory_states(load_robot(ROBOT), duration=20.0 if quick else None)
    return [({"steering": traj.steering[k].tolist(), "joint_velocity": traj.joint_velocity[k].tolist()},
             traj.wrench[k].tolist()) for k in range(len(traj))]


def _latencies(url: str, steps, rounds: int) -> dict[str, list[float]]:
    """Per-step wall time of the three ways, interleaved in rounds over the same steps."""
    import httpx

    from allocator import Allocator
    from api.client import StreamClient
    from api.service import dumps, to_response

    out: dict[str, list[float]] = {"step": [], "step_response": [], "stream": [], "http": []}
    alloc = Allocator(ROBOT, criterion=CRITERION, backend=BACKEND)
    with StreamClient(url, robot=ROBOT, criterion=CRITERION, backend=BACKEND) as s, \
            httpx.Client(base_url=url, timeout=60.0) as c:
        for st, w in steps[:20]:  # warm up all three (imports, workspaces, connections)
            alloc.step(st["steering"], w, st["joint_velocity"])
            s.step(st, w)
            c.post("/v1/allocate", json={"robot": ROBOT, "state": st, "wrench": w, "backend": BACKEND})
        for _ in range(rounds):
            alloc.reset()
            for st, w in steps:
                t0 = perf()
                alloc.step(st["steering"], w, st["joint_velocity"])
                out["step"].append(perf() - t0)
            alloc.reset()
            for st, w in steps:  # what the server does per step, without the transport (optimality included)
                t0 = perf()
                r = alloc.step(st["steering"], w, st["joint_velocity"])
                dumps(to_response(r, r.lower.tolist(), r.upper.tolist()))
                out["step_response"].append(perf() - t0)
            s.configure(robot=ROBOT, criterion=CRITERION, backend=BACKEND)  # a fresh Allocator: the same chain
            for st, w in steps:
                t0 = perf()
                s.step(st, w)
                out["stream"].append(perf() - t0)
            previous = None
            for st, w in steps:
                body = {"robot": ROBOT, "state": st, "wrench": w, "criterion": CRITERION, "backend": BACKEND}
                if previous is not None:
                    body["warm_start"] = previous
                t0 = perf()
                r = c.post("/v1/allocate", json=body)
                out["http"].append(perf() - t0)
                previous = r.json()["torques"]
    return out


def _sustained(url: str, steps, connections: int, seconds: float) -> float:
    """Steps answered per second in all, `connections` streams at once, one step in flight on each."""
    from api.client import StreamClient

    counts = [0] * connections
    errors: list[BaseException] = []
    start = threading.Barrier(connections + 1)
    stop = threading.Event()

    def run(i: int) -> None:
        try:
            with StreamClient(url, robot=ROBOT, criterion=CRITERION, backend=BACKEND) as s:
                start.wait()
                k = (37 * i) % len(steps)
                while not stop.is_set():
                    st, w = steps[k]
                    s.step(st, w)
                    counts[i] += 1
                    k = (k + 1) % len(steps)
        except BaseException as e:  # noqa: BLE001 - re-raised below
            errors.append(e)
            try:
                start.abort()
            except threading.BrokenBarrierError:
                pass

    threads = [threading.Thread(target=run, args=(i,), daemon=True) for i in range(connections)]
    for t in threads:
        t.start()
    start.wait()
    t0 = perf()
    time.sleep(seconds)
    stop.set()
    total = sum(counts)
    elapsed = perf() - t0
    for t in threads:
        t.join(60)
    if errors:
        raise errors[0]
    return total / elapsed


def _target(name: str, value: float, **extra) -> dict:
    description, op, goal = GOALS[name]
    met = value <= goal if op == "<=" else value >= goal
    return {"name": name, "description": description, "value": value, "goal": goal, "op": op, "met": bool(met),
            **extra}


def measure(quick: bool) -> dict:
    """The stream benchmarks (module docstring) as a dict: `targets` (stream_vs_step, stream_vs_http, each
    with its p50s and p99s) and `sustained_steps_per_s` on "1" and "16" connections."""
    steps = _steps(quick)
    rounds = 2 if quick else 3
    seconds = 2.0 if quick else 5.0
    with Server() as server:
        lat = _latencies(server.url, steps, rounds)
        sustained = {str(n): _sustained(server.url, steps, n, seconds) for n in (1, 16)}
    st, sr, sm, ht = (_stats(lat[k]) for k in ("step", "step_response", "stream", "http"))
    targets = [
        _target("stream_vs_step", sm["p50_ms"] / st["p50_ms"], stream_p50_ms=sm["p50_ms"],
                stream_p99_ms=sm["p99_ms"], step_p50_ms=st["p50_ms"], step_p99_ms=st["p99_ms"]),
        _target("stream_vs_http", sm["p50_ms"] / ht["p50_ms"], stream_p50_ms=sm["p50_ms"],
                stream_p99_ms=sm["p99_ms"], http_p50_ms=ht["p50_ms"], http_p99_ms=ht["p99_ms"]),
    ]
    return {"targets": targets, "sustained_steps_per_s": sustained,
            "setup": {"robot": ROBOT, "criterion": CRITERION, "backend": BACKEND, "steps": len(steps),
                      "rounds": rounds, "sustained_seconds": seconds, "quick": bool(quick),
                      "latency": {"step": st, "step_response": sr, "stream": sm, "http": ht},
                      "notes": "step_response: Allocator.step plus the /v1/allocate response built and serialised "
                               "in process (the optimality measure included, which Allocator.step alone "
                               "computes only when read): the stream's cost without the transport"}}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description="benchmarks of /v1/stream (prints JSON)")
    parser.add_argument("--quick", action="store_true", help="fewer steps and shorter runs")
    args = parser.parse_args(argv)
    print(json.dumps(measure(args.quick), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
