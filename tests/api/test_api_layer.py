"""The service's pool of built Allocators is bounded and lends each Allocator to one request at a time (that api/
imports no solver library is import-linter's contract in CI)."""

from __future__ import annotations

import threading

import pytest

from allocator import Allocator
from api.service import AllocatorPool


def test_pool_lends_one_allocator_per_request_and_reuses_it():
    pool = AllocatorPool(capacity=4)
    built = []

    def build():
        built.append(Allocator("paper-4pcw", backend="newton"))
        return built[-1]

    with pool.lend(("k",), build) as a:
        with pool.lend(("k",), build) as b:  # concurrent request of the same kind: its own Allocator
            assert a is not b
    assert len(built) == 2 and len(pool) == 2
    with pool.lend(("k",), build) as c:
        assert c in built  # reused, not rebuilt
    assert len(built) == 2


def test_pool_is_bounded_least_recently_used_first():
    pool = AllocatorPool(capacity=3)
    for k in range(10):
        with pool.lend((k,), lambda: Allocator("paper-4pcw", backend="gpm")):
            pass
    assert len(pool) == 3
    assert list(pool._idle) == [(7,), (8,), (9,)]


def test_pool_evicts_while_the_oldest_kind_is_all_lent_out():
    """Regression (the load test, once a 14th backend made its kinds outnumber the capacity): a kind whose only
    Allocator was lent out left an empty list as the oldest entry, and the eviction's pop(0) raised IndexError
    on the next give-back beyond the capacity."""
    pool = AllocatorPool(capacity=1)

    def build():
        return Allocator("paper-4pcw", backend="gpm")

    with pool.lend(("a",), build):
        pass
    with pool.lend(("a",), build) as a:  # the kind's one idle Allocator, lent out
        for kind in ("b", "c"):
            with pool.lend((kind,), build):
                pass
        assert len(pool) == 1 and list(pool._idle) == [("c",)]
    assert len(pool) == 1 and list(pool._idle) == [("a",)] and pool._idle[("a",)] == [a]


def test_pool_resets_what_it_lends():
    """A borrowed Allocator carries no warm start of the request before it."""
    pool = AllocatorPool()
    with pool.lend(("k",), lambda: Allocator("paper-4pcw", backend="gpm")) as a:
        a.step([0.1, 0.2, 0.3, 0.4], [20.0, -10.0, 3.0])
        assert a._previous is not None
    with pool.lend(("k",), lambda: pytest.fail("rebuilt")) as b:
        assert b is a and b._previous is None


def test_pool_from_many_threads_never_lends_one_allocator_twice():
    pool = AllocatorPool(capacity=8)
    in_use: set[int] = set()
    clash = []
    lock = threading.Lock()

    def run():
        for _ in range(30):
            with pool.lend(("k",), lambda: Allocator("paper-4pcw", backend="newton")) as a:
                with lock:
                    if id(a) in in_use:
                        clash.append(id(a))
                    in_use.add(id(a))
                a.step([0.1, 0.2, 0.3, 0.4], [20.0, -10.0, 3.0])
                with lock:
                    in_use.discard(id(a))

    threads = [threading.Thread(target=run) for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert clash == [] and len(pool) <= 8
