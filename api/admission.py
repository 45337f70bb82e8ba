"""Admission and deadlines: no request may starve, poison or outlast the others.

- A request's deadline starts when it arrives (PCW_SOLVE_TIME_LIMIT later); waiting counts against it.
- Solves run in bounded thread pools, one per backend (PCW_SOLVE_THREADS each, api/workers.py), so a slow backend's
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

from .errors import Overloaded, TimeLimitError
from .settings import Settings
from .workers import Workers, run_in

T = TypeVar("T")


@dataclass
class Pool:
    """One backend's solve threads and the requests waiting for them (a request holds a limiter token from
    admission until its solve has ended, so at most `threads.size` solves run at once)."""

    limiter: anyio.CapacityLimiter
    threads: Workers
    waiting: int = 0
    shed: int = 0


@dataclass
class Admission:
    settings: Settings
    pools: dict[str, Pool] = field(default_factory=dict)

    def pool(self, backend: str) -> Pool:
        p = self.pools.get(backend)
        if p is None:
            n = self.settings.solve_threads
            p = self.pools[backend] = Pool(anyio.CapacityLimiter(n), Workers(n, f"solve-{backend}"))
        return p

    def stats(self) -> dict:
        return {name: {"running": p.limiter.borrowed_tokens, "waiting": p.waiting, "shed": p.shed}
                for name, p in self.pools.items()}

    async def run(self, backend: str, arrived: float, solve: Callable[[float], T]) -> T:
        """solve(seconds left) in the backend's pool, within the request's deadline (arrived: monotonic)."""
        cap = self.settings.solve_time_limit
        deadline = arrived + cap
        p = self.pool(backend)
        borrower = object()  # the token is the request's until its solve has really ended (even if abandoned)
        try:
            p.limiter.acquire_on_behalf_of_nowait(borrower)
        except anyio.WouldBlock:
            await self._wait(p, backend, deadline, cap, borrower)
        left = deadline - time.monotonic()
        if left <= 0:
            p.limiter.release_on_behalf_of(borrower)
            raise TimeLimitError(f"the solve-time cap of {cap} s passed while the request waited", backend=backend)

        # the token goes back (on the event loop) when the solve has really ended, even if abandoned
        with anyio.move_on_after(left + self.settings.deadline_grace):
            return await run_in(p.threads, lambda: solve(left),
                                after=lambda: p.limiter.release_on_behalf_of(borrower))
        raise TimeLimitError(f"backend {backend!r} did not finish within the solve-time cap of {cap} s "
                             f"(PCW_SOLVE_TIME_LIMIT); the solve was abandoned", backend=backend)

    async def _wait(self, p: Pool, backend: str, deadline: float, cap: float, borrower: object) -> None:
        """Queue for one of the backend's threads, or be shed (queue full, or the deadline passes first)."""
        if p.waiting >= self.settings.max_queued:
            p.shed += 1
            raise Overloaded(f"backend {backend!r} is busy ({p.waiting} requests waiting); retry later",
                             backend=backend, retry_after=self._retry_after(p))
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
            raise Overloaded(f"backend {backend!r}: no solve thread free within the solve-time cap of {cap} s "
                             f"(PCW_SOLVE_TIME_LIMIT)", backend=backend, retry_after=self._retry_after(p))

    def _retry_after(self, p: Pool) -> int:
        """Seconds after which a retry may find a free thread (the cap, at most, divided among the threads)."""
        return max(1, math.ceil(self.settings.solve_time_limit * (p.waiting + 1) / self.settings.solve_threads))
