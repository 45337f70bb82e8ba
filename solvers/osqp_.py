"""The `osqp` backend: OSQP through its own API (osqp >= 1.0).

One OSQP workspace per problem structure (solvers.qp.Layout: m, criterion, delta > 0), set up on first use
and afterwards updated in place (update(q=, l=, u=, Px=, Ax=)) and warm-started from the previous solution, so
a control loop never rebuilds it. Tight tolerances plus polishing, so that results agree with the interior
point and active-set solvers to well under 1e-4 N m. Barrier criteria: sequential QP (solvers.sqp) on the
same workspace.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import NamedTuple

import numpy as np
import osqp

from allocator.feasibility import wrench_tolerance
from allocator.problem import AllocationProblem, Solution
from solvers.deadlines import NO_TIME_LIMIT, deadline_after, remaining, time_limit_of, with_default_budget
from solvers.qp import Layout, accept, check_convex, classify_failure, is_barrier, layout_for, non_finite
from solvers.sqp import solve_sqp

SETTINGS = dict(eps_abs=1e-9, eps_rel=1e-9, eps_prim_inf=1e-9, eps_dual_inf=1e-9, max_iter=200000,
                polishing=True, polish_refine_iter=5, verbose=False, warm_starting=True)
# when ADMM hits max_iter: (label, settings, accept only a successful polish). Unscaled: OSQP's Ruiz scaling
# stalls ADMM on nearly-LP problems (the exact energy at tiny wrenches). Loose: on slivers of a feasible set
# (wrenches at 0.999 of the limit) ADMM crawls, but stops early at 1e-4 and polishing then recovers the exact
# active-set solution; accepted only when the polish succeeded.
FALLBACKS = (("unscaled", dict(scaling=0), False),
             ("loose+polish", dict(eps_abs=1e-4, eps_rel=1e-4), True))
_SOLVED = (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE)
_TIME_LIMIT = osqp.SolverStatus.OSQP_TIME_LIMIT_REACHED
_INFEASIBLE = (osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE, osqp.SolverStatus.OSQP_PRIMAL_INFEASIBLE_INACCURATE)
_EXT_CALLS = ("update_data_vec", "update_data_mat", "solve", "info", "solution")
OSQP_INFTY = float(osqp.constant("OSQP_INFTY"))  # OSQP's infinity: row bounds are clipped to +-OSQP_INFTY


def _limit_changed(old, new) -> bool:
    """Whether OSQP's time_limit needs an update: on and off, or a change of more than 1 % (a deadline's
    remaining time differs on every call; the settings update is not free)."""
    if old is None or new is None:
        return old is not new
    return abs(new - old) > 0.01 * old


class _Result(NamedTuple):
    """What a solve returns (the fields of osqp's solve() result that the backend reads)."""

    x: np.ndarray
    info: SimpleNamespace  # status_val, status, iter, status_polish


def _result(ext) -> _Result:
    """The solve's result, read off osqp's extension solver (what OSQP.solve() copies, minus the fields and
    the derivative cache this backend never reads). The info is the solver's own, valid until its next solve."""
    return _Result(ext.solution.x, ext.info)


def _relabelled(res: _Result, status: str) -> _Result:
    """res with its info's status replaced (a retry's), leaving the solver's own info object alone."""
    info = res.info
    return _Result(res.x, SimpleNamespace(status_val=info.status_val, status=status, iter=info.iter,
                                          status_polish=info.status_polish))


class _Workspace:
    """An OSQP solver set up for one layout; update() with new data, solve() warm-started.

    Per step it calls osqp's extension solver (OSQP._solver) directly: update_data_vec / update_data_mat /
    solve are exactly what OSQP.update() and OSQP.solve() call, without their per-call Python work (two
    importlib look-ups of OSQP_INFTY, the derivative cache, a namespace of every info field): about a third of
    a warm step's time outside the solver (docs/benchmarks.md). The public API is used when the extension
    object is not there (another osqp version); tests check both give the same torques bit for bit."""

    def __init__(self, layout: Layout, Px: np.ndarray, q: np.ndarray, Ax: np.ndarray, l: np.ndarray, u: np.ndarray,
                 settings: dict, direct: bool = True) -> None:
        self.layout = layout
        self.solver = osqp.OSQP()
        self.solver.setup(layout.P_matrix(Px), q, layout.A_matrix(Ax), l, u, **settings)
        ext = getattr(self.solver, "_solver", None)
        self.ext = ext if direct and all(hasattr(ext, f) for f in _EXT_CALLS) else None
        self.fresh = True
        self.cold = False  # the next solve starts from zero iterates and the set-up's rho (reset())
        self.rho = settings.get("rho", 0.1)
        self.time_limit = None

    def run(self, Px, q, Ax, l, u, x0=None, time_limit=None):
        s = self.solver
        ext = self.ext
        if not self.fresh:
            if ext is None:
                s.update(q=q, l=l, u=u, Px=Px, Ax=Ax)
            else:
                ext.update_data_vec(q=q, l=np.maximum(l, -OSQP_INFTY), u=np.minimum(u, OSQP_INFTY))
                ext.update_data_mat(P_x=Px, P_i=None, A_x=Ax, A_i=None)
        self.fresh = False
        if _limit_changed(self.time_limit, time_limit):  # options.time_limit (s), or the time a deadline leaves
            s.update_settings(time_limit=NO_TIME_LIMIT["osqp"] if time_limit is None else max(time_limit, 1e-9))
            self.time_limit = time_limit
        if self.cold:  # answer as from a new set-up: zero iterates, the initial rho (scaling is the set-up's)
            s.update_settings(rho=self.rho)
            s.warm_start(x=np.zeros(self.layout.nx) if x0 is None else x0, y=np.zeros(self.layout.n_lin))
            self.cold = False
        elif x0 is not None:
            s.warm_start(x=x0)
        if ext is None:
            return s.solve(raise_error=False)
        ext.solve()
        return _result(ext)


class OSQPBackend:
    circle = "polygon"  # friction circles: the inscribed polygon (options.polygon_sides)

    def __init__(self, name: str = "osqp", settings: dict | None = None, direct: bool = True) -> None:
        self.name = name
        self.settings = dict(SETTINGS, **(settings or {}))
        self.direct = direct  # per-step calls on osqp's extension solver (_Workspace); False: the public API
        self._workspaces: dict = {}

    def reset(self) -> None:
        """Start every workspace cold: zero iterates and the set-up's rho, as a new set-up would (the set-up
        itself is kept: it is most of a one-shot call's cost). What is left of the history is the problem
        scaling OSQP computed at set-up, which moves the answer by far less than its tolerance (eps 1e-9,
        polished): tests compare a reset workspace's answers with a new one's to 1e-7 N m."""
        for ws in self._workspaces.values():
            ws.cold = True

    def _discard(self, key) -> None:
        """Forget every workspace of a structure after a failed or non-finite solve (no trace left)."""
        for k in [k for k in self._workspaces if k[0] == key]:
            del self._workspaces[k]

    def _workspace(self, key, layout, Px, q, Ax, l, u, variant=0):
        ws = self._workspaces.get((key, variant))
        if ws is None:
            settings = dict(self.settings, **FALLBACKS[variant - 1][1]) if variant else self.settings
            ws = self._workspaces[(key, variant)] = _Workspace(layout, Px, q, Ax, l, u, settings,
                                                                 self.direct)
        return ws

    def _run(self, key, layout, Px, q, Ax, l, u, x0, deadline=None):
        """Solve on the structure's workspace; when ADMM stalls (max_iter) retry on the FALLBACKS
        workspaces (each set up once, on first need), all within the deadline (perf_counter time)."""
        ws = self._workspace(key, layout, Px, q, Ax, l, u)
        res = ws.run(Px, q, Ax, l, u, x0, remaining(deadline))
        if res.info.status_val != osqp.SolverStatus.OSQP_MAX_ITER_REACHED:
            return res
        for k, (label, _, need_polish) in enumerate(FALLBACKS, start=1):
            if remaining(deadline) == 0.0:
                break
            fb = self._workspace(key, layout, Px, q, Ax, l, u, variant=k)
            res2 = fb.run(Px, q, Ax, l, u, x0, remaining(deadline))
            if res2.info.status_val in _SOLVED and (not need_polish or res2.info.status_polish == 1):
                return _relabelled(res2, f"{res2.info.status} ({label} retry)")
        return res

    def _qp(self, key):
        def qp_solve(layout, Px, q, Ax, l, u, x0, time_limit=None):
            bad = non_finite(Px, q, Ax, l, u)
            if bad:
                return None, bad, 0
            deadline = deadline_after(time_limit)
            res = self._run(key, layout, Px, q, Ax, l, u, x0, deadline)
            st = res.info.status_val
            if st in _SOLVED:
                return res.x, res.info.status, res.info.iter
            return None, res.info.status, res.info.iter
        return qp_solve

    def solve(self, problem: AllocationProblem) -> Solution:
        refused = check_convex(problem, self.name)
        if refused is not None:
            return refused
        deadline = deadline_after(time_limit_of(problem, "osqp"))  # (no dataclass copy per control step)
        key = (problem.structure_key, problem.criterion.name, problem.criterion.delta > 0, "qp")
        try:
            if is_barrier(problem.criterion.name):
                sol = solve_sqp(with_default_budget(problem, "osqp"), self._qp(key), self.name)
                if sol.status != "optimal":
                    self._discard(key)
                return sol
            ws0 = self._workspaces.get((key, 0))  # the key determines the layout: the workspace's, once there
            layout = layout_for(problem) if ws0 is None else ws0.layout
            Px, q, Ax, l, u = layout.fill(problem)
            x0 = None
            if problem.warm_start is not None and (ws0 is None or ws0.cold):
                x0 = np.zeros(layout.nx)
                x0[:problem.m] = problem.warm_start
            res = self._run(key, layout, Px, q, Ax, l, u, x0, deadline)
        except osqp.OSQPException as exc:  # OSQP's own failure (set-up or solve): a status, never a crash
            self._discard(key)
            return Solution(None, "failed", message=f"{self.name}: {type(exc).__name__}: {exc}")
        st = res.info.status_val
        info = {"status": res.info.status, "polish": res.info.status_polish}
        if st in _SOLVED:
            sol = accept(problem, res.x[:problem.m].copy(), self.name, iterations=res.info.iter, info=info)
            if sol.status != "optimal" and not np.isfinite(res.x).all():
                self._discard(key)  # a non-finite iterate leaves no trace: the next call starts anew
            return sol
        self._discard(key)  # a failed solve leaves no trace: the next call starts from a new workspace
        if st == _TIME_LIMIT or (st == osqp.SolverStatus.OSQP_MAX_ITER_REACHED and remaining(deadline) == 0.0):
            iterate = _usable_iterate(problem, res.x)
            if iterate is not None:  # stopped, but on the wrench within the limits: the iterate, said so (issue 26);
                # the shared certificate decides whether it is optimal
                return Solution(iterate, "max_iterations", res.info.iter,
                                message=f"osqp: {res.info.status} after {res.info.iter} ADMM iterations")
            return Solution(None, "time_limit", res.info.iter,
                            message=f"osqp: {res.info.status} after {res.info.iter} ADMM iterations")
        if st in _INFEASIBLE:
            return Solution(None, "infeasible", res.info.iter, message=res.info.status)
        return classify_failure(problem, self.name, res.info.status)


def _usable_iterate(problem: AllocationProblem, x: np.ndarray | None) -> np.ndarray | None:
    """ADMM's last iterate clipped into the box, if finite and meeting the wrench within its tolerance."""
    if x is None or not np.isfinite(x[:problem.m]).all():
        return None
    tau = np.minimum(np.maximum(x[:problem.m], problem.lower), problem.upper)
    miss = float(np.abs(problem.C.T @ tau - problem.wrench).max())
    return tau if miss <= wrench_tolerance(problem.C, problem.wrench, problem.lower, problem.upper) else None


def create(name: str = "osqp") -> OSQPBackend:
    return OSQPBackend(name)
