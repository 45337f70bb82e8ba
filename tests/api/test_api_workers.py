"""api/workers.py: jobs go to the most recently idle thread; every job runs, in order of arrival when they
wait; never more threads than the pool's size."""

from __future__ import annotations

import threading
import time

from api.workers import Workers


def _wait(event: threading.Event) -> None:
    assert event.wait(10)


def test_sequential_jobs_run_in_one_thread():
    pool = Workers(8, "t")
    names = []
    for _ in range(50):
        done = threading.Event()
        pool.submit(lambda d=done: (names.append(threading.current_thread().name), d.set()))
        _wait(done)
    assert len(set(names)) == 1  # a shared queue handed them round the threads
    assert len(pool._threads) == 1


def test_busy_threads_start_new_ones_up_to_the_size_then_jobs_wait_in_order():
    pool = Workers(3, "t")
    release = threading.Event()
    started = threading.Barrier(4)
    for _ in range(3):
        pool.submit(lambda: (started.wait(10), release.wait(10)))
    started.wait(10)  # three threads, all busy
    order: list[int] = []
    done = threading.Event()
    for k in range(20):
        pool.submit(lambda k=k: (order.append(k), k == 19 and done.set()))
    time.sleep(0.05)
    assert order == [] and len(pool._threads) == 3  # waiting in the backlog, no fourth thread
    release.set()
    _wait(done)
    time.sleep(0.05)
    assert sorted(order) == list(range(20)) and len(pool._threads) == 3
    # with a single free thread the backlog runs first in, first out
    pool1 = Workers(1, "u")
    gate = threading.Event()
    pool1.submit(lambda: gate.wait(10))
    seq: list[int] = []
    end = threading.Event()
    for k in range(10):
        pool1.submit(lambda k=k: (seq.append(k), k == 9 and end.set()))
    gate.set()
    _wait(end)
    assert seq == list(range(10))


def test_many_submitters_every_job_runs_once():
    pool = Workers(4, "t")
    count = [0]
    lock = threading.Lock()
    n = 2000
    done = threading.Event()

    def job():
        with lock:
            count[0] += 1
            if count[0] == n:
                done.set()

    def submitter():
        for _ in range(n // 8):
            pool.submit(job)

    threads = [threading.Thread(target=submitter) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    _wait(done)
    time.sleep(0.05)
    assert count[0] == n and len(pool._threads) <= 4
