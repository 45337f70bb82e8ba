"""Deadlines and time limits, shared by every backend: options.time_limit as a perf_counter() deadline, and
each solver's own time-limit setting under the name its API takes."""

from __future__ import annotations

import time

from allocator.problem import AllocationProblem

# the time-limit setting of each solver, under the name its own API (and qpsolvers / cvxpy) takes, in seconds;
# solvers not listed have none (daqp, piqp, proxqp, quadprog): there the SQP still stops between subproblems
TIME_LIMIT_SETTING = {"osqp": "time_limit", "clarabel": "time_limit", "highs": "time_limit", "scs": "time_limit_secs"}
NO_TIME_LIMIT = {"osqp": 1e10, "clarabel": float("inf"), "highs": float("inf"), "scs": 0.0}  # each one's default


def time_limit_settings(solver: str, seconds: float | None, explicit_default: bool = False) -> dict:
    """{setting: seconds} for the solver (any case), or {} when the solver has none. Without a limit: {}, or
    the solver's own default when explicit_default (for interfaces that keep a solver's settings from one
    call to the next, as cvxpy's warm start does)."""
    name = solver.lower()
    key = TIME_LIMIT_SETTING.get(name)
    if key is None:
        return {}
    if seconds is None:
        return {key: NO_TIME_LIMIT[name]} if explicit_default else {}
    return {key: max(float(seconds), 1e-9)}


def deadline_after(seconds: float | None) -> float | None:
    """perf_counter() time `seconds` from now, or None (no limit) for None."""
    return None if seconds is None else time.perf_counter() + seconds


def deadline_of(problem: AllocationProblem) -> float | None:
    """perf_counter() time by which the call must end (options.time_limit), or None."""
    return deadline_after(problem.options.time_limit)


def remaining(deadline: float | None) -> float | None:
    """Seconds left before the deadline (None: no limit), at least 0."""
    return None if deadline is None else max(deadline - time.perf_counter(), 0.0)
