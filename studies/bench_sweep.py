"""Sweep benchmarks (issue 16), called by `pcw-allocator bench`: `measure(quick) -> {"targets": [...], ...}`.

The same 200-task sweep (20 caster offsets x 10 speed factors, the exact energy optimum by clarabel over the
first seconds of the paper's trajectory) is run serially in this process (studies.sweep.run_sweep with
serial=True: the same batches, the same Parquet parts) and on a LocalCluster of 2 worker processes, both from
cold per-process caches (robots and caster ODEs built during the timed run), the cluster already started and
its workers' imports done.

- sweep_parallel_efficiency = serial wall time / cluster wall time (goal >= 1.6 on two cores);
- sweep_overhead = per-task time on the cluster (wall x workers / tasks) / per-task time in-process (serial
  wall / tasks) = workers / speedup: what a task costs a core on the cluster, scheduling, serialisation and
  the client's part writes included, against the same task in-process (goal <= 1.2).

The full run also times a 1-worker cluster (how it scales with workers). Wall times depend on what else the
machine runs: the load average is recorded beside them.
"""

from __future__ import annotations

import os
import tempfile
import time

N_OFFSETS, N_SPEEDS = 20, 10


def bench_spec(duration: float):
    from studies.sweep_spec import parse_spec

    offsets = [round(0.03 + 0.002 * i, 4) for i in range(N_OFFSETS)]
    speeds = [1.0 + i for i in range(N_SPEEDS)]
    return parse_spec({"name": "bench", "base": {"duration": duration, "criterion": "energy", "backend": "clarabel",
                                                 "options": {"delta": 0.0}},
                       "grid": {"robot.wheels[*].offset": offsets, "speed": speeds}})


def _cold():
    from studies import sweep_task

    sweep_task._ROBOTS.clear()
    sweep_task._STEERING.clear()


def _warm_worker():
    import studies.sweep_task  # noqa: F401  (imports allocator, scipy, the solvers)
    from allocator import Allocator

    Allocator("paper-4pcw", "energy", "clarabel", delta=0.0)
    studies.sweep_task._ROBOTS.clear()
    studies.sweep_task._STEERING.clear()
    return os.getpid()


def _cluster_run(spec, workers: int, tmp: str):
    from distributed import Client, LocalCluster

    from studies.sweep import run_sweep

    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0")
    client = Client(cluster)
    try:
        client.run(_warm_worker)
        o = run_sweep(spec, os.path.join(tmp, f"cluster{workers}"), client=client, progress=False, report=False,
                      quiet=True)
    finally:
        client.close()
        cluster.close()
    return o


def measure(quick: bool = False) -> dict:
    from studies.sweep import run_sweep

    duration = 2.0 if quick else 6.0
    spec = bench_spec(duration)
    n = N_OFFSETS * N_SPEEDS
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp:
        _warm_worker()
        _cold()
        serial = run_sweep(spec, os.path.join(tmp, "serial"), serial=True, progress=False, report=False,
                           quiet=True)
        two = _cluster_run(spec, 2, tmp)
        one = None if quick else _cluster_run(spec, 1, tmp)
        assert serial.ran == two.ran == n and not serial.failed and not two.failed
        serial_task = float(serial.results["task_time_s"].mean())
        cluster_task = float(two.results["task_time_s"].mean())
    speedup = serial.wall_s / two.wall_s
    overhead = two.wall_s * two.workers / serial.wall_s
    common = {"tasks": n, "steps_per_task": int(round(duration / 0.1)) + 1, "serial_wall_s": serial.wall_s,
              "cluster_wall_s": two.wall_s, "workers": two.workers, "batches": two.batches,
              "batch_size": two.batch_size, "load_average_before": load_before, "load_average_after": os.getloadavg(),
              "cpu_count": os.cpu_count()}
    targets = [
        {"name": "sweep_parallel_efficiency", "value": speedup, "goal": 1.6, "op": ">=", "met": speedup >= 1.6,
         "unit": "x", "what": f"the same {n}-task sweep, serial in one process / on a 2-worker LocalCluster",
         **common},
        {"name": "sweep_overhead", "value": overhead, "goal": 1.2, "op": "<=", "met": overhead <= 1.2,
         "unit": "x", "what": "per-task time on the cluster (wall x workers / tasks) / in-process (wall / tasks)",
         "in_task_time_ratio": cluster_task / serial_task, "serial_task_s": serial_task,
         "cluster_task_s": cluster_task, **common},
    ]
    out = {"targets": targets}
    if one is not None:
        out["scaling"] = {"serial": serial.wall_s, "1 worker": one.wall_s, "2 workers": two.wall_s,
                          "speedup_1": serial.wall_s / one.wall_s, "speedup_2": speedup}
    return out


if __name__ == "__main__":
    import json
    import sys

    t0 = time.perf_counter()
    print(json.dumps(measure("--quick" in sys.argv), indent=1, default=float))
    print(f"({time.perf_counter() - t0:.0f} s)")
