"""The solve processes (api/processes.py): real worker processes, forked by multiprocessing's forkserver, each with
its own presets and Allocators. A job's answer equals the same call in this process; the service's errors come
back by class with their fields; a bug is an error with its traceback; a job abandoned at its deadline, or whose
process dies, costs that process (killed, replaced) and the next job is answered."""

from __future__ import annotations

import asyncio
import os
import signal
import time

import numpy as np
import pytest

from api import service
from api.errors import InputError
from api.models import AllocateRequest
from api.processes import SolveProcesses, WorkerDied
from api.settings import Settings
from studies.bench_contention import FAST, SLOW

GPM = {**FAST, "backend": "gpm"}


def _run(coro_fn):
    async def main():
        procs = SolveProcesses(1, Settings(solve_processes=1))
        try:
            assert await procs.wait_ready(120.0)
            return await coro_fn(procs)
        finally:
            procs.close()
    return asyncio.run(main())


def _in(seconds: float) -> float:
    return time.monotonic() + seconds


def test_a_job_is_answered_as_in_this_process():
    req = AllocateRequest.model_validate(GPM)
    here = service.allocate_one(req, service.RobotCache(), service.AllocatorPool(), Settings(), 10.0)

    async def go(procs):
        return await procs.run("one", req, _in(10.0))

    resp, text = _run(go)
    assert resp["status"] == here["status"] == "optimal" and resp["backend"] == "gpm"
    assert np.max(np.abs(np.subtract(resp["torques"], here["torques"]))) <= 1e-12
    assert text == service.dumps(resp)


def test_the_services_errors_come_back_by_class_and_a_bug_with_its_traceback():
    bad = AllocateRequest.model_validate({**GPM, "warm_start": [0.0, 1.0, 2.0]})

    async def go(procs):
        with pytest.raises(InputError) as err:
            await procs.run("one", bad, _in(10.0))
        with pytest.raises(RuntimeError, match="Traceback") as bug:
            await procs.run("no-such-kind", bad, _in(10.0))
        resp, _ = await procs.run("one", AllocateRequest.model_validate(GPM), _in(10.0))  # and it goes on
        return err.value, bug.value, resp

    err, bug, resp = _run(go)
    assert err.field == "warm_start" and err.status_code == 422 and "3" in err.message
    assert "KeyError" in str(bug) and resp["status"] == "optimal"


def test_a_job_abandoned_at_its_deadline_costs_its_process_which_is_replaced():
    slow = AllocateRequest.model_validate({**SLOW, "options": {"time_limit": 30.0}})

    async def go(procs):
        worker = procs._idle[0]
        pid = worker.proc.pid
        with pytest.raises(asyncio.TimeoutError):
            await asyncio.wait_for(procs.run("one", slow, _in(30.0)), 1.0)
        assert procs.replaced == 1 and procs._idle[0] is not worker
        for _ in range(100):  # the killed process is gone (the forkserver reaps it)
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                break
            await asyncio.sleep(0.05)
        else:
            raise AssertionError(f"process {pid} still runs")
        resp, _ = await procs.run("one", AllocateRequest.model_validate(GPM), _in(30.0))
        return resp

    assert _run(go)["status"] == "optimal"


def test_a_process_that_dies_during_a_job_is_replaced():
    slow = AllocateRequest.model_validate({**SLOW, "options": {"time_limit": 30.0}})

    async def go(procs):
        pid = procs._idle[0].proc.pid
        job = asyncio.ensure_future(procs.run("one", slow, _in(30.0)))
        await asyncio.sleep(0.5)
        os.kill(pid, signal.SIGKILL)
        with pytest.raises(WorkerDied):
            await asyncio.wait_for(job, 20.0)
        assert procs.replaced == 1
        resp, _ = await procs.run("one", AllocateRequest.model_validate(GPM), _in(30.0))
        return resp

    assert _run(go)["status"] == "optimal"
