"""Admission and deadlines: no request may starve, poison or outlast the others.

- A request's deadline starts when it arrives: PCW_SOLVE_TIME_LIMIT later, or its own options.time_limit
  later when that is shorter (/v1/allocate: the time limit bounds the whole latency); waiting counts against it.
- CPU-heavy solves (a Python loop: `BackendSpec.python_loop`) run in the solve processes (PCW_SOLVE_PROCESSES,
  api/processes.py), one request per process at a time, every backend's in order of arrival; the other solves
  run in bounded thread pools, one per backend (PCW_SOLVE_THREADS each, api/workers.py), so a slow backend's
  requests queue behind each other, never in front of a fast backend's; the event loop (and so `/healthz`,
  `/readyz`, parsing, authentication) never waits for a solve.
- A backend's queue is bounded (PCW_MAX_QUEUED): past it, or when a request's deadline passes while it
  waits, the request is shed at once with 503 and `Retry-After` instead of holding a thread.
- A solve still running at the deadline is abandoned (its thread finishes in the background, and its
  Allocator is not lent again until it has): the client gets 503 at the deadline, not later.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TypeVar

import anyio

from allocator.backends import backend_specs

from .errors import Overloaded, TimeLimitError
from .processes import SolveProcesses
from .settings import Settings
from .workers import Workers, run_in

T = TypeVar("T")


@dataclass
class Pool:
    """One backend's solve threads and the requests waiting for them (a request holds a limiter token from
    admission until its solve has ended, so at most `threads.size` solves run at once)."""

    limiter: anyio.CapacityLimiter
    threads: Workers | None  # None: the solve processes' pool
    waiting: int = 0
    shed: int = 0
    mean_solve_s: float = 0.0  # moving average of its solves' durations (0 before the first)

    @property
    def size(self) -> int:
        return int(self.limiter.total_tokens)

    def observe(self, seconds: float) -> None:
        """One solve's duration into the moving average (weight SOLVE_AVERAGE_WEIGHT)."""
        w = SOLVE_AVERAGE_WEIGHT if self.mean_solve_s else 1.0
        self.mean_solve_s += w * (seconds - self.mean_solve_s)

    def expected_wait(self) -> float:
        """About how long a request joining the queue now waits for a thread or process: the requests ahead of
        it and itself, shared among the pool's threads, at the average solve's duration."""
        return self.mean_solve_s * (self.waiting + 1) / self.size


SOLVE_AVERAGE_WEIGHT = 0.2  # of the newest solve in Pool.mean_solve_s (about the last 5 solves)


PROCESSES = "processes"  # the pool of the solve processes (api/processes.py), in stats() beside the backends'


@dataclass
class Admission:
    settings: Settings
    pools: dict[str, Pool] = field(default_factory=dict)
    processes: SolveProcesses | None = None

    def __post_init__(self) -> None:
        if self.settings.solve_processes and self.processes is None:
            self.processes = SolveProcesses(self.settings.solve_processes, self.settings,
                                            self.settings.solve_process_nice)

    def pool(self, backend: str) -> Pool:
        p = self.pools.get(backend)
        if p is None:
            if backend == PROCESSES:
                p = Pool(anyio.CapacityLimiter(self.settings.solve_processes), None)
            else:
                n = self.settings.solve_threads
                p = Pool(anyio.CapacityLimiter(n), Workers(n, f"solve-{backend}"))
            self.pools[backend] = p
        return p

    def heavy(self, backend: str, criterion: str) -> bool:
        """Whether the request goes to the solve processes: its solve is a Python loop (BackendSpec.python_loop)
        and the server has solve processes. An unknown backend is not (its error comes from the thread pool)."""
        spec = backend_specs().get(backend) if self.processes is not None else None
        return spec is not None and spec.runs_python_loop(criterion)

    def stats(self) -> dict:
        return {name: {"running": p.limiter.borrowed_tokens, "waiting": p.waiting, "shed": p.shed,
                       "mean_solve_s": p.mean_solve_s} for name, p in self.pools.items()}

    def deadline(self, arrived: float, time_limit: float | None) -> tuple[float, float]:
        """(deadline, its length): arrival + the cap, or + the request's own time_limit when shorter."""
        cap = self.settings.solve_time_limit
        length = cap if time_limit is None else min(cap, time_limit)
        return arrived + length, length

    async def run(self, backend: str, arrived: float, solve: Callable[[float], T], *, time_limit: float | None = None,
                  job: tuple[str, object] | None = None) -> T:
        """solve(seconds left) in the backend's thread pool, or, with job = (kind, request) (a CPU-heavy request,
        `heavy`), that job in the solve processes; within the request's deadline (arrived: monotonic; time_limit:
        the request's own, bounding its whole latency)."""
        deadline, cap = self.deadline(arrived, time_limit)
        in_process = job is not None and self.processes is not None
        p = self.pool(PROCESSES if in_process else backend)
        borrower = object()  # the token is the request's until its solve has really ended (even if abandoned)
        try:
            p.limiter.acquire_on_behalf_of_nowait(borrower)
        except anyio.WouldBlock:
            await self._wait(p, backend, deadline, cap, borrower)
        left = deadline - time.monotonic()
        if left <= 0:
            p.limiter.release_on_behalf_of(borrower)
            raise TimeLimitError(f"the request's deadline of {cap:g} s passed while it waited", backend=backend)

        started = time.monotonic()

        def ended() -> None:  # on the event loop, when the solve has really ended (even if abandoned)
            p.observe(time.monotonic() - started)
            p.limiter.release_on_behalf_of(borrower)

        if in_process:
            assert job is not None and self.processes is not None
            try:  # an abandoned job's process is killed and replaced: its token goes back at once
                with anyio.move_on_after(left + self.settings.deadline_grace):
                    return await self.processes.run(job[0], job[1], deadline)  # type: ignore[return-value]
            finally:
                ended()
        else:
            # the token goes back (on the event loop) when the solve has really ended, even if abandoned
            with anyio.move_on_after(left + self.settings.deadline_grace):
                assert p.threads is not None
                return await run_in(p.threads, lambda: solve(left), after=ended)
        raise TimeLimitError(f"backend {backend!r} did not finish within the request's deadline of {cap:g} s "
                             f"(its time_limit, or PCW_SOLVE_TIME_LIMIT); the solve was abandoned", backend=backend)

    async def _wait(self, p: Pool, backend: str, deadline: float, cap: float, borrower: object) -> None:
        """Queue for one of the backend's threads, or be shed: at once when the queue is full or the expected
        wait is longer than what is left of the deadline (it would end in a 503 at the deadline), else when the
        deadline passes first."""
        if p.waiting >= self.settings.max_queued:
            p.shed += 1
            raise Overloaded(f"backend {backend!r} is busy ({p.waiting} requests waiting); retry later",
                             backend=backend, retry_after=self._retry_after(p))
        wait = p.expected_wait()
        if wait >= deadline - time.monotonic():
            p.shed += 1
            raise Overloaded(f"backend {backend!r} is busy: the expected wait for a solve thread or process "
                             f"({wait:.2g} s, {p.waiting} requests waiting) is longer than what is left of the "
                             f"request's deadline of {cap:g} s; retry later", backend=backend,
                             retry_after=self._retry_after(p))
        p.waiting += 1
        acquired = False
        try:
            with anyio.move_on_after(max(deadline - time.monotonic(), 0.0)):
                await p.limiter.acquire_on_behalf_of(borrower)
                acquired = True
        finally:
            p.waiting -= 1
        if not acquired:
            p.shed += 1
            raise Overloaded(f"backend {backend!r}: no solve thread or process free within the request's deadline "
                             f"of {cap:g} s", backend=backend, retry_after=self._retry_after(p))

    def _retry_after(self, p: Pool) -> int:
        """Seconds after which a retry may find a free thread: the expected wait, or before any solve has ended
        the cap, at most, divided among the threads."""
        per_solve = p.mean_solve_s or self.settings.solve_time_limit
        return max(1, math.ceil(per_solve * (p.waiting + 1) / p.size))
