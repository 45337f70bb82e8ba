"""Solve threads: a fixed set of daemon threads per pool and one cheap hop to them and back.

`anyio.to_thread.run_sync` costs several context switches per call: its worker thread gives the limiter
token back through `anyio.from_thread.run_sync`, which blocks the worker until the event loop has run it,
and it copies the context and enters cancel scopes on the way. For a 0.3 ms solve that was a large part of
a request. Here a job goes into a queue that the pool's threads wait on, and its result comes back with
one `loop.call_soon_threadsafe`; `after` (e.g. giving a limiter token back) runs on the event loop in that
same callback, whether or not the awaiting task is still there.

Cancelling the awaiting task abandons the job: its thread finishes it in the background (a solve cannot be
interrupted), `after` still runs when it does, and its result is dropped.

Why not `concurrent.futures.ThreadPoolExecutor` with `asyncio.wrap_future`, which hops the same way: its
threads are joined at interpreter exit, so one abandoned solve (a backend that ignores its time limit) would
hold up the server's shutdown for as long as it runs; these threads are daemons.
"""

from __future__ import annotations

import asyncio
import queue
import threading
from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")

__all__ = ["Workers", "run_in"]


class Workers:
    """`size` daemon threads (started on first use) running jobs from one queue, in order of arrival.

    Daemon threads: a solve abandoned at its deadline never holds up the process's exit."""

    def __init__(self, size: int, name: str) -> None:
        self.size = size
        self.name = name
        self._jobs: queue.SimpleQueue[Callable[[], None]] = queue.SimpleQueue()
        self._threads: list[threading.Thread] = []
        self._lock = threading.Lock()

    def submit(self, job: Callable[[], None]) -> None:
        """Run job() in one of the threads (job must not raise)."""
        if len(self._threads) < self.size:
            self._start()
        self._jobs.put(job)

    def _start(self) -> None:
        with self._lock:
            while len(self._threads) < self.size:
                t = threading.Thread(target=self._loop, name=f"{self.name}-{len(self._threads)}", daemon=True)
                t.start()
                self._threads.append(t)

    def _loop(self) -> None:
        get = self._jobs.get
        while True:
            get()()


async def run_in(workers: Workers, fn: Callable[[], T], after: Callable[[], Any] | None = None) -> T:
    """fn() in one of the workers' threads, awaited; `after()` runs on the event loop once fn has returned
    or raised (even when the awaiting task was cancelled meanwhile)."""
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
    return await fut
