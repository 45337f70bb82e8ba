"""Misbehaving backends for the error-path tests (in-process only; never registered in the real registry)."""

from __future__ import annotations

import time

import numpy as np

from allocator.problem import Solution


class Fake:
    def __init__(self, name: str):
        self.name = name

    def solve(self, problem):
        kind = self.name.split(":", 1)[1]
        tau = np.linalg.pinv(problem.C.T) @ problem.wrench
        if kind == "fail":
            return Solution(None, "failed", message="numerical trouble")
        if kind == "crash":
            raise RuntimeError("segfault avoided")
        if kind == "nan":
            return Solution(np.full(problem.m, np.nan), "optimal")
        if kind == "outside":
            return Solution(problem.upper * 10, "optimal")
        if kind == "shape":
            return Solution(np.zeros(problem.m + 1), "optimal")
        if kind == "hang":  # ignores every time limit
            time.sleep(3.0)
        if kind == "slow":
            time.sleep(0.05)
        if kind == "deadline":  # uses its whole time limit and 3 % more (within the documented + 10 %)
            time.sleep(1.03 * problem.options.time_limit)
        return Solution(tau, "optimal", iterations=1)


def create(name: str) -> Fake:
    return Fake(name)
