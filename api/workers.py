"""Solve threads: a bounded set of daemon threads per pool and one cheap hop to them and back.

`anyio.to_thread.run_sync` costs several context switches per call: its worker thread gives the limiter
token back through `anyio.from_thread.run_sync`, which blocks the worker until the event loop has run it,
and it copies the context and enters cancel scopes on the way. For a 0.3 ms solve that was a large part of
a request. Here a job goes to an idle thread of the pool (the most recently idle one: `Workers`), and its
result comes back with one `loop.call_soon_threadsafe`; `after` (e.g. giving a limiter token back) runs on
the event loop in that same callback, whether or not the awaiting task is still there.

Cancelling the awaiting task abandons the job: its thread finishes it in the background (a solve cannot be
interrupted), `after` still runs when it does, and its result is dropped.

Why not `concurrent.futures.ThreadPoolExecutor` with `asyncio.wrap_future`, which hops the same way: its
threads are joined at interpreter exit, so one abandoned solve (a backend that ignores its time limit) would
hold up the server's shutdown for as long as it runs; these threads are daemons.
"""

from __future__ import annotations

import asyncio
import threading
from collections import deque
from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")

__all__ = ["Workers", "run_in", "start_in"]


class Workers:
    """At most `size` daemon threads (started as they are needed) running the jobs submitted, in order of
    arrival.

    A job goes to the thread that became idle last (a stack of idle threads, each waiting on a lock of its
    own), not to whichever thread of a shared queue the system wakes: one stream's steps, one after the other,
    run in one thread whose stack, Python frames and caches are warm, where a shared queue handed each step to
    the next of the 32 threads in turn. When every thread is busy a job waits in a backlog (first in, first
    out) that the threads empty before they go idle. Daemon threads: a solve abandoned at its deadline never
    holds up the process's exit."""

    def __init__(self, size: int, name: str) -> None:
        self.size = size
        self.name = name
        self._lock = threading.Lock()
        self._idle: list[_Thread] = []  # idle threads, the most recently idle last
        self._backlog: deque[Callable[[], None]] = deque()  # jobs waiting for a thread
        self._threads: list[threading.Thread] = []

    def submit(self, job: Callable[[], None]) -> None:
        """Run job() in one of the threads (job must not raise)."""
        with self._lock:
            if self._idle:
                worker = self._idle.pop()
                worker.job = job
                worker.wake.release()
                return
            if len(self._threads) >= self.size:
                self._backlog.append(job)
                return
            worker = _Thread(job)
            t = threading.Thread(target=self._loop, args=(worker,), name=f"{self.name}-{len(self._threads)}",
                                 daemon=True)
            self._threads.append(t)
        t.start()

    def _loop(self, worker: _Thread) -> None:
        lock, backlog, idle, wake = self._lock, self._backlog, self._idle, worker.wake
        while True:
            job, worker.job = worker.job, None
            assert job is not None
            job()
            with lock:
                if backlog:
                    worker.job = backlog.popleft()
                    continue
                idle.append(worker)
            wake.acquire()  # released by submit() once it has given this thread a job


class _Thread:
    """One worker thread's slot: the job it is given, and the lock it waits on while idle (held: no job)."""

    __slots__ = ("job", "wake")

    def __init__(self, job: Callable[[], None]) -> None:
        self.job: Callable[[], None] | None = job
        self.wake = threading.Lock()
        self.wake.acquire()


async def run_in(workers: Workers, fn: Callable[[], T], after: Callable[[], Any] | None = None) -> T:
    """fn() in one of the workers' threads, awaited; `after()` runs on the event loop once fn has returned
    or raised (even when the awaiting task was cancelled meanwhile)."""
    return await start_in(workers, fn, after)


def start_in(workers: Workers, fn: Callable[[], T], after: Callable[[], Any] | None = None) -> asyncio.Future[T]:
    """run_in without the await (called on the event loop): fn() is handed to a thread now and its future
    returned, to be awaited later (or by another task); `after()` runs on the event loop just before the future
    gets fn's result (or exception), whether or not anyone awaits it."""
    loop = asyncio.get_running_loop()
    fut: asyncio.Future[T] = loop.create_future()

    def deliver(ok: bool, value: Any) -> None:
        try:
            if after is not None:
                after()
        finally:
            if not fut.done():
                if ok:
                    fut.set_result(value)
                else:
                    fut.set_exception(value)

    def job() -> None:
        value: Any
        try:
            value, ok = fn(), True
        except BaseException as e:  # noqa: BLE001 - handed to the awaiting task, which re-raises it
            value, ok = e, False
        try:
            loop.call_soon_threadsafe(deliver, ok, value)
        except RuntimeError:  # the event loop is closed (the server is shutting down): nobody waits
            pass

    workers.submit(job)
    return fut
