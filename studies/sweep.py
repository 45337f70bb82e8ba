"""`pcw-allocator sweep SPEC --out DIR`: design sweeps on Dask (issue 16; docs/sweeps.md).

The sweep file is expanded into tasks (studies.sweep_spec), the tasks not yet in DIR are batched and run on
a Dask cluster (a local `distributed.LocalCluster` by default, or `--scheduler tcp://host:port`), each batch
by studies.sweep_task.run_batch on a worker. Every completed batch is written at once as a Parquet part
(studies.sweep_store), so an interrupted sweep re-run with the same --out does only what is missing. A batch
lost with its worker is recomputed by Dask; a batch that Dask gives up on (KilledWorker) is split into single
tasks, and a single task that still kills its worker gets an error row.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from dataclasses import dataclass, field


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("spec", help="the sweep file (.toml, .yaml or .yml); see docs/sweeps.md")
    from studies import outputs

    outputs.add_arguments(parser, "sweep", note="re-run with the same --out to resume")
    parser.add_argument("--scheduler", default=None,
                        help="address of a running Dask scheduler (tcp://host:port); default: a LocalCluster")
    parser.add_argument("--workers", type=int, default=None,
                        help="LocalCluster worker processes (default: the number of cores)")
    parser.add_argument("--batch-size", type=int, default=None,
                        help="tasks per Dask task (default: the file's batch_size, else about 8 batches per worker)")
    parser.add_argument("--serial", action="store_true", help="run in this process, without Dask")
    parser.add_argument("--dashboard", action="store_true", help="print the Dask dashboard's address")
    parser.add_argument("--retry-failed", action="store_true", help="run again the tasks whose row has an error")
    parser.add_argument("--heatmap", default=None, metavar="A,B",
                        help="the two swept parameters of the heat map (default: the file's [report], else the "
                             "first two swept)")
    parser.add_argument("--metric", default=None, help="the heat map's metric (default energy_total_J)")
    parser.add_argument("--no-plots", action="store_true", help="skip the figures")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--dry-run", action="store_true", help="list the tasks and exit")


@dataclass
class Outcome:
    total: int
    skipped: int
    ran: int
    failed: int
    wall_s: float
    batches: int
    batch_size: int
    workers: int
    results: object = None  # DataFrame
    resplit: int = 0
    dashboard: str | None = None
    extra: dict = field(default_factory=dict)


def auto_batch_size(n_tasks: int, workers: int) -> int:
    """About 8 batches per worker (balance at the end of the sweep), at most 50 tasks per batch."""
    return max(1, min(50, math.ceil(n_tasks / max(1, 8 * workers))))


def _payload(task) -> dict:
    return {"task_id": task.task_id, "params": task.params, "columns": task.columns}


def _resources(tasks) -> dict:
    """Trajectory files read once by the client and shipped to the workers (they need no shared disk)."""
    from studies.sweep_task import read_trajectory_file

    res = {}
    for t in tasks:
        tr = t.params["trajectory"]
        if tr is not None and tr["sha256"] not in res:
            res[tr["sha256"]] = read_trajectory_file(tr["path"])
    return res


def _kill_row(task, message: str) -> dict:
    from studies.sweep_task import METRICS

    return {"task_id": task.task_id, **task.columns, **{k: float("nan") for k in METRICS}, "error": message,
            "worker": None}


def run_sweep(spec, out: str, *, scheduler: str | None = None, client=None, workers: int | None = None,
              batch_size: int | None = None, serial: bool = False, progress: bool = True, dashboard: bool = False,
              retry_failed: bool = False, on_part=None, report: bool = True, plots: bool = True,
              heatmap=None, metric=None, quiet: bool = False) -> Outcome:
    """Run (or resume) a sweep into `out`. spec: a path or a parsed studies.sweep_spec.Spec. client: an
    existing distributed.Client to use (not closed here). on_part(name, rows): called after each part is
    written (tests use it to kill a worker mid-sweep)."""
    from tqdm import tqdm

    from studies.sweep_spec import Spec, expand, load_spec
    from studies.sweep_store import Store
    from studies.sweep_task import run_batch

    spec = spec if isinstance(spec, Spec) else load_spec(spec)
    tasks = expand(spec)
    store = Store(out)
    store.write_tasks(spec, tasks)
    done = store.done_ids(include_failed=not retry_failed)
    todo = [t for t in tasks if t.task_id not in done]
    resources = _resources(todo)
    say = (lambda *a: None) if quiet else (lambda *a: print(*a, file=sys.stderr))
    t0 = time.perf_counter()
    failed = 0
    bar = tqdm(total=len(tasks), initial=len(tasks) - len(todo), desc=f"sweep {spec.name}", unit="task",
               disable=not progress, smoothing=0.1)

    def stored(rows):
        nonlocal failed
        name = store.write_part(rows)
        failed += sum(r.get("error") is not None for r in rows)
        bar.update(len(rows))
        if failed:
            bar.set_postfix_str(f"{failed} failed")
        if on_part is not None:
            on_part(name, rows)

    own_cluster = own_client = None
    n_workers, n_batches, resplit, link = 1, 0, 0, None
    try:
        if serial or not todo:
            bs = batch_size or spec.batch_size or auto_batch_size(len(todo), 1)
            batches = [todo[i:i + bs] for i in range(0, len(todo), bs)]
            n_batches = len(batches)
            for b in batches:
                stored(run_batch([_payload(t) for t in b], resources))
        else:
            from distributed import Client, KilledWorker, LocalCluster, as_completed

            if client is None:
                if scheduler:
                    client = own_client = Client(scheduler)
                else:
                    n = workers or os.cpu_count() or 1
                    own_cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                               dashboard_address=":0")
                    client = own_client = Client(own_cluster)
            link = client.dashboard_link
            if dashboard:
                say(f"Dask dashboard: {link}")
            n_workers = max(1, len(client.scheduler_info().get("workers", {})) or (workers or 1))
            bs = batch_size or spec.batch_size or auto_batch_size(len(todo), n_workers)
            batches = [todo[i:i + bs] for i in range(0, len(todo), bs)]
            n_batches = len(batches)
            res = client.scatter(resources, broadcast=True) if resources else None
            pending = {}  # key -> (future, batch): the futures stay referenced until their rows are stored
            ac = as_completed(raise_errors=False)
            for i, b in enumerate(batches):
                f = client.submit(run_batch, [_payload(t) for t in b], res, pure=False,
                                  key=f"sweep-batch-{b[0].task_id}-{len(b)}-{i}-{time.time_ns()}")
                pending[f.key] = (f, b)
                ac.add(f)
            for f in ac:
                _, b = pending.pop(f.key)
                try:
                    rows = f.result()
                except KilledWorker as exc:
                    if len(b) > 1:  # find the task that kills its worker: run the batch's tasks one by one
                        resplit += 1
                        for t in b:
                            g = client.submit(run_batch, [_payload(t)], res, pure=False,
                                              key=f"sweep-single-{t.task_id}-{time.time_ns()}")
                            pending[g.key] = (g, [t])
                            ac.add(g)
                        continue
                    rows = [_kill_row(b[0], f"KilledWorker: {exc}")]
                except Exception as exc:  # noqa: BLE001 - e.g. a worker that cannot import the project
                    rows = [_kill_row(t, f"{type(exc).__name__}: {exc}") for t in b]
                stored(rows)
                f.release()
    finally:
        bar.close()
        if own_client is not None:
            own_client.close()
        if own_cluster is not None:
            own_cluster.close()
    wall = time.perf_counter() - t0
    df = store.read()
    outcome = Outcome(len(tasks), len(tasks) - len(todo), len(todo), failed, wall, n_batches,
                      batch_size or spec.batch_size or (math.ceil(len(todo) / n_batches) if n_batches else 0),
                      n_workers, df, resplit, link)
    if report and len(df):
        from studies import sweep_report

        store.write_results(df)
        text = sweep_report.write_report(out, spec, tasks, df, outcome, plots=plots, heatmap=heatmap,
                                         metric=metric)
        if not quiet:
            print(text)
    return outcome


def run(args) -> int:
    from studies.sweep_spec import expand, load_spec

    spec = load_spec(args.spec)
    if args.dry_run:
        tasks = expand(spec)
        for t in tasks:
            print(t.task_id, {k: v for k, v in t.columns.items()})
        print(f"{len(tasks)} tasks")
        return 0
    from studies import outputs

    heat = args.heatmap.split(",") if args.heatmap else None
    args.out = str(outputs.out_dir(args, "sweep"))
    o = run_sweep(spec, args.out, scheduler=args.scheduler, workers=args.workers, batch_size=args.batch_size,
                  serial=args.serial, progress=not args.no_progress, dashboard=args.dashboard,
                  retry_failed=args.retry_failed, plots=not args.no_plots, heatmap=heat, metric=args.metric)
    print(f"{o.total} tasks: {o.skipped} already done, {o.ran} run ({o.failed} failed) in {o.wall_s:.1f} s on "
          f"{o.workers} worker(s), {o.batches} batches; results in {args.out}/results.parquet")
    return 0
