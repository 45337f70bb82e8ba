"""Solve processes: the CPU-heavy solves run in worker processes of their own, apart from the event loop.

A solve that is an iterative method written in Python (`BackendSpec.python_loop`: gpm, newton, the SQP of the
barrier criteria, cvxpy) holds the interpreter for its whole run. In a thread of the server it competes for the
GIL with the event loop and with every fast solve: with 30 such requests in flight on 2 cores, `/healthz` took
0.5 s at p99 and an ordinary osqp request 0.7 s (docs/api.md, "CPU-heavy solves"). Here each such solve runs in
one of `PCW_SOLVE_PROCESSES` worker processes, which have their own interpreter, their own presets and their own
`AllocatorPool`, and run at a lower scheduling priority (`PCW_SOLVE_PROCESS_NICE`): the operating system's
scheduler, not the GIL, shares the CPU between them and the server, and it gives the server's event loop and its
fast solves the CPU first.

A job is the validated request (pickled) and the seconds left of its deadline; the answer is the response (the
dict and its JSON text, written in the worker) or the service's error, by class. Each worker is a process
started with "spawn" (the server has threads: a fork could copy a lock held by one of them), connected by a pipe
whose end the event loop watches (`loop.add_reader`): no thread hop per job. A worker serves one job at a time;
`api.admission` hands a worker only to a request holding one of its tokens.

A job still running past its deadline (a backend that overran its time limit) is abandoned by killing its
worker, which is replaced at once: unlike a thread, the solve does not go on using a core in the background. A
worker that dies during a job (killed from outside, a crash in a solver's compiled code) is replaced as well; its
request gets a 500 (logged).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import multiprocessing
import os
import pickle
import signal
import time
import traceback
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any

from .errors import ServiceError

log = logging.getLogger("api")

__all__ = ["SolveProcesses", "WorkerDied"]

READY = b"ready"


class WorkerDied(RuntimeError):
    """A solve process ended during a job (a bug or a crash, not a solver's answer: the request gets a 500)."""


def _pack_error(e: ServiceError) -> tuple[type[ServiceError], dict]:
    return type(e), dict(vars(e))


def _unpack_error(cls: type[ServiceError], state: dict) -> ServiceError:
    """The service's error as raised in the worker: same class (so metrics and handlers treat it alike), same
    fields."""
    e = cls.__new__(cls)
    Exception.__init__(e, state.get("message", ""))
    e.__dict__.update(state)
    return e


def _serve(conn: Connection, settings: Any, nice: int) -> None:
    """A worker's loop: (kind, request, deadline as time.monotonic()) in, ("ok", response, text) or ("error",
    class, fields) or ("bug", traceback) out, until the server closes its end of the pipe."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a terminal's Ctrl-C reaches the server, which stops us
    if nice:
        os.nice(nice)
    from . import service  # imported here: the worker's own presets and Allocators

    solves: dict[str, Callable[..., dict]] = {"one": service.allocate_one, "batch": service.allocate_batch}
    robots = service.RobotCache()
    pool = service.AllocatorPool(settings.allocator_cache)
    conn.send_bytes(READY)
    while True:
        try:
            kind, req, deadline = pickle.loads(conn.recv_bytes())
        except (EOFError, OSError):
            return
        out: tuple
        try:  # time.monotonic() is the system's CLOCK_MONOTONIC: the server's deadline holds here as it is
            resp = solves[kind](req, robots, pool, settings, max(deadline - time.monotonic(), 1e-6))
            out = ("ok", resp, service.dumps(resp))
        except ServiceError as e:
            out = ("error", *_pack_error(e))
        except Exception:  # a bug of ours: the server logs it and answers 500
            out = ("bug", traceback.format_exc())
        try:
            conn.send_bytes(pickle.dumps(out, protocol=pickle.HIGHEST_PROTOCOL))
        except (BrokenPipeError, OSError):
            return


class _Worker:
    """One solve process, the server's end of its pipe, and the job it runs (a future of the event loop). The
    process is started in a thread (the forkserver's first fork waits for its imports); `ready` is set when the
    process says it is."""

    def __init__(self, ctx: Any, settings: Any, nice: int, index: int) -> None:
        here, there = ctx.Pipe(duplex=True)
        self.conn: Connection = here
        self.proc = ctx.Process(target=_serve, args=(there, settings, nice), name=f"pcw-solve-{index}", daemon=True)
        self.loop = asyncio.get_running_loop()
        self.ready: asyncio.Future[None] = self.loop.create_future()
        self.job: asyncio.Future[tuple] | None = None
        self.killed = False
        self.loop.run_in_executor(None, self._launch, there)

    def _launch(self, there: Connection) -> None:  # in a thread
        try:
            self.proc.start()
        except Exception as e:  # noqa: BLE001 - handed to whoever waits for the process
            log.error("solve process %s did not start: %r", self.proc.name, e)
            self.loop.call_soon_threadsafe(self._failed, WorkerDied(f"solve process did not start: {e!r}"))
            return
        finally:
            there.close()
        self.loop.call_soon_threadsafe(self._watch)

    def _watch(self) -> None:
        if self.killed:  # killed while it started
            self._end_process()
            return
        self.loop.add_reader(self.conn.fileno(), self._readable)

    def _failed(self, why: Exception) -> None:
        for fut in (self.ready, self.job):
            if fut is not None and not fut.done():
                fut.set_exception(why)
        self.job = None

    def _readable(self) -> None:
        try:
            data = self.conn.recv_bytes()
        except (EOFError, OSError):
            self.loop.remove_reader(self.conn.fileno())
            self._failed(WorkerDied(f"solve process {self.proc.name} ended (exit code {self.proc.exitcode})"))
            return
        if data == READY and not self.ready.done():
            self.ready.set_result(None)
            return
        job, self.job = self.job, None
        if job is not None and not job.done():
            job.set_result(pickle.loads(data))

    @property
    def alive(self) -> bool:
        return not self.killed and not self.conn.closed and (self.proc.pid is None or self.proc.is_alive())

    def send(self, message: tuple) -> asyncio.Future[tuple]:
        self.job = self.loop.create_future()
        self.conn.send_bytes(pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL))
        return self.job

    def kill(self) -> None:
        """End the process (SIGKILL, never waited for on the event loop) and close the pipe."""
        if self.killed:
            return
        self.killed = True
        if self.proc.pid is not None:
            self._end_process()
        for fut in (self.ready, self.job):
            if fut is not None and not fut.done():
                fut.cancel()

    def _end_process(self) -> None:
        if not self.conn.closed:
            self.loop.remove_reader(self.conn.fileno())
            self.conn.close()
        if self.proc.pid is not None:
            try:
                os.kill(self.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


class SolveProcesses:
    """`size` solve processes (started by `start()`, or when the first job comes); `run` hands a job to an idle
    one. The caller (api.admission) admits at most `size` jobs at a time.

    The processes are forked by multiprocessing's forkserver, which imports the service and the CPU-heavy
    backends' modules once (`preload`): a process replaced after a kill is ready in milliseconds, where a
    spawned one imported everything again (5.5 s measured on a loaded 2-core machine). The forkserver has one
    thread, so its forks copy no lock held by another thread (the server's own threads are never forked)."""

    def __init__(self, size: int, settings: Any, nice: int = 0) -> None:
        self.size = size
        self.settings = settings
        self.nice = nice
        self._ctx = multiprocessing.get_context("forkserver")
        self._idle: list[_Worker] = []
        self._all: set[_Worker] = set()  # idle and busy
        self._started = 0  # workers started in all (names them)
        self._begun = False
        self.replaced = 0  # workers killed at a deadline or found dead, and replaced

    def start(self) -> None:
        """Start the workers (on the event loop; once: later calls do nothing)."""
        if not self._begun:
            self._begun = True
            self._ctx.set_forkserver_preload(preload())
            self._idle.extend(self._spawn() for _ in range(self.size))

    async def wait_ready(self, timeout: float) -> bool:
        """Start the workers and wait until every one is ready (False when `timeout` passed first)."""
        self.start()
        with contextlib.suppress(asyncio.TimeoutError):
            await asyncio.wait_for(asyncio.gather(*(asyncio.shield(w.ready) for w in list(self._idle)),
                                                  return_exceptions=True), timeout)
            return True
        return False

    def _spawn(self) -> _Worker:
        self._started += 1
        worker = _Worker(self._ctx, self.settings, self.nice, self._started)
        self._all.add(worker)
        return worker

    def _replace(self, worker: _Worker) -> _Worker:
        worker.kill()
        self._all.discard(worker)
        self.replaced += 1
        return self._spawn()

    async def run(self, kind: str, req: Any, deadline: float) -> tuple[dict, bytes]:
        """The response (dict, JSON text) of allocate_one ("one") or allocate_batch ("batch") for req, solved in
        a worker with what is left of the deadline (time.monotonic()) when the worker takes it up. Raises the
        service's error as the worker raised it; WorkerDied for a worker that ended; cancelled (the deadline)
        during the solve, the worker is killed and replaced (cancelled while it was still starting, it is kept)."""
        self.start()
        worker = self._idle.pop()
        busy = False
        try:
            if not worker.alive:
                worker = self._replace(worker)
            await asyncio.shield(worker.ready)
            busy = True
            answer = await worker.send((kind, req, deadline))
            busy = False
        finally:
            # abandoned during its job, or dead: a fresh worker takes its place
            self._idle.append(self._replace(worker) if busy or not worker.alive else worker)
        status = answer[0]
        if status == "ok":
            return answer[1], answer[2]
        if status == "error":
            raise _unpack_error(answer[1], answer[2])
        raise RuntimeError(f"solve process: unexpected error in the solve:\n{answer[1]}")

    def stats(self) -> dict:
        return {"processes": self.size, "idle": len(self._idle), "replaced": self.replaced}

    def close(self) -> None:
        """Stop every worker (at shutdown)."""
        for worker in self._all:
            worker.kill()
        self._all.clear()
        self._idle.clear()


def preload() -> list[str]:
    """The modules the forkserver imports before it forks a worker: the service, and the modules of the installed
    backends whose solves come here (by name, from the registry, as allocator.Allocator loads them)."""
    from allocator.backends import backend_installed, backend_specs

    modules = {spec.module for spec in backend_specs(include_missing=False).values()
               if spec.python_loop and spec.module and backend_installed(spec)}
    return ["api.service", *sorted(modules)]
