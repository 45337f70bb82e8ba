"""Deadlines and time limits, shared by every backend: options.time_limit as a perf_counter() deadline, and
each solver's own time-limit setting under the name its API takes."""

from __future__ import annotations

import time
from dataclasses import replace

from allocator.problem import AllocationProblem

# the time-limit setting of each solver, under the name its own API (and qpsolvers / cvxpy) takes, in seconds;
# solvers not listed have none through these interfaces (piqp, proxqp, quadprog, and daqp through qpsolvers; the daqp
# backend sets DAQP's own time_limit itself, solvers/daqp_.py): there the SQP still stops between subproblems
TIME_LIMIT_SETTING = {"osqp": "time_limit", "clarabel": "time_limit", "highs": "time_limit", "scs": "time_limit_secs"}
NO_TIME_LIMIT = {"osqp": 1e10, "clarabel": float("inf"), "highs": float("inf"), "scs": 0.0}  # each one's default


# solvers with neither a wall-clock limit nor a bounded method, but an iteration cap (ProxQP: proxsuite's Settings
# have max_iter, outer iterations, and no time limit; qpsolvers forwards max_iter): under a time limit the cap is
# what fits in the time left at the measured cost of one iteration (daqp, piqp and quadprog are bounded methods:
# an active set, and an interior point of at most 250 iterations)
ITERATION_CAP_SETTING = {"proxqp": "max_iter"}
FIRST_ITERATION_COST = 1e-5  # s per iteration and per variable, before any iteration has been timed (conservative:
# 2.4e-6 measured for ProxQP on a loaded 2-core machine, 186 variables)


# the solvers whose method is not bounded by a small iteration count (ADMM: osqp, scs; ProxQP; HiGHS' QP solver,
# seen to stall), through their own API or qpsolvers: without options.time_limit each backend solve runs under
# this budget instead (a safety net, as HiGHS' own 2 s per QP; a call is at most two backend solves: the first
# and the saturation step's). At the budget a QP has no answer (TimeLimitReached; in the saturation step the
# certified point stands), the SQP returns its iterate (converged = False). Measured before, default options,
# loaded 2-core machine: 2-8 casters, qpsolvers:scs 10.3 s, qpsolvers:osqp 7.7 s; 32 casters, the osqp backend
# 39 s (saturated: the second solve ran ADMM's 2e5 iterations and both retries; 2.3 s on a quiet machine, 1.1 s
# with a 1 s budget). 0.4 s was too short for a near-limit energy_zone SQP of qpsolvers:osqp (0.65 s, loaded).
UNBOUNDED_SOLVERS = frozenset({"osqp", "scs", "proxqp", "highs"})
DEFAULT_SOLVE_BUDGET = 0.9  # s (a call that needs both solves at their budget ends after 1 s)


# the iterative methods written in Python (gpm and newton's null-space descent and its interior path under friction
# circles, the SQP of the barrier criteria on every QP backend) get the same budget when the call has no time limit:
# measured before, default options, one call ran up to 20 s (gpm's or newton's 20,000 iterations, a joint's limits
# 5e-7 N m wide on energy_zone; 26-72 s on the fuzz corpus's saturated 31-caster robots). At the budget each returns
# its iterate, inside the limits and on C^T tau = F, with converged = False ("time limit reached").
def loop_deadline(problem: AllocationProblem) -> float:
    """perf_counter() time by which a Python iterative method must stop: options.time_limit from now, or
    DEFAULT_SOLVE_BUDGET when the call has none."""
    limit = problem.options.time_limit
    return time.perf_counter() + (DEFAULT_SOLVE_BUDGET if limit is None else limit)


def time_limit_of(problem: AllocationProblem, solver: str) -> float | None:
    """options.time_limit, or DEFAULT_SOLVE_BUDGET when it has none and the solver is unbounded."""
    limit = problem.options.time_limit
    if limit is None and solver in UNBOUNDED_SOLVERS:
        return DEFAULT_SOLVE_BUDGET
    return limit


def with_default_budget(problem: AllocationProblem, solver: str) -> AllocationProblem:
    """The problem with time_limit = DEFAULT_SOLVE_BUDGET when it has none and the solver is unbounded."""
    if problem.options.time_limit is not None or solver not in UNBOUNDED_SOLVERS:
        return problem
    return replace(problem, options=replace(problem.options, time_limit=DEFAULT_SOLVE_BUDGET))


def iteration_cap(seconds: float | None, seconds_per_iteration: float, cap: int) -> int:
    """The iterations that fit in `seconds` at `seconds_per_iteration` each, between 1 and the solver's own cap
    (the cap itself without a limit)."""
    if seconds is None:
        return cap
    return int(min(cap, max(1.0, seconds / max(seconds_per_iteration, 1e-12))))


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
