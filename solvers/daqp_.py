"""The `daqp` backend: DAQP (dual active-set QP solver) through its own API (daqp.Model, daqp >= 0.11).

One daqp.Model per problem structure (solvers.qp.Layout: m, criterion, delta > 0, the polygons' rows), set up on
first use; every later call hands it only the data that changed (Model.update with H, f, A or the bounds: the
bytes are compared with what it holds) and solves from the working set and iterate the previous solve left, so
a control loop never sets it up again. Barrier criteria: sequential QP (solvers.sqp) on the same Model.

DAQP's form: minimise 1/2 x'Hx + f'x subject to blower <= [x; A x] <= bupper, the first nx rows simple bounds
on x (here every variable's one-variable range of the layout: tau's limits, w's [-delta, delta], t's [0, T]), the
rest dense general rows: C^T tau = F (sense 5: an equality), the |.| lifting rows and the polygons' rows.

H is only positive semidefinite: the t_j of the |.| lifting have no curvature (and delta = 0 has no w either).
H is diagonal, so DAQP's semi-proximal method regularises those coordinates alone, with curvature eps_prox, and
iterates proximal points until two are within eta_prox / eps_prox of each other (a stationarity test of size
eta_prox on the gradient). Settings, measured against Clarabel and OSQP on the paper trajectory (every 2nd
step, as computed and 20x) and the agreement corpus (docs/solvers.md):
- eps_prox = -1e-2: DAQP's automatic policy (negative: proximal terms only on the coordinates without
  curvature, none when H is positive definite, as for min_norm) at magnitude 1e-2 instead of its 1e-6. With
  1e-6 the exact energy (delta = 0) came out up to 2e-9 (relative) above the references' criterion value
  (torques 1e-10 off the kinks, times slopes kappa_a + |qd|); with 1e-2, of the order of tau's curvature
  2 kappa_b and t's cost kappa_a + |qd|/2, it is never more than 5e-13 above OSQP's over the agreement corpus,
  for about one more iteration per step (a fraction of a microsecond; the step time did not change
  measurably). +1e-2 (forced on every coordinate) gave the same answers but 5 iterations instead of 1 for
  min_norm; 1e-3 left 3e-11; 1 took 53 iterations per step.
- eta_prox = 1e-10 instead of the automatic 1e-6: 1e-6 left torques 2.3e-7 N m from Clarabel's on the paper
  trajectory when warm-started (7e-10 from a new Model); 1e-10 keeps them within 4e-8 N m of the closer of
  OSQP and Clarabel.
- primal_tol = 1e-9 (DAQP's default 1e-6): the lifting rows t_j >= |tau_j - w_j|, and so the energy, hold to
  the tolerance the other backends meet.

Time limits: options.time_limit becomes DAQP's own wall-clock limit (daqp >= 0.11: the time_limit setting, in
seconds, 0 = none; exit flag -7), which DAQP reads every 32 iterations (measured, daqp 0.11.0): a solve that
needs fewer (a warm step needs about 5, a cold one up to ~80 on the agreement corpus, at well under a
microsecond each) ends regardless. Without options.time_limit there is none: daqp is not among
solvers.deadlines.UNBOUNDED_SOLVERS (an active-set method ends after finitely many working sets; DAQP's
iter_limit, 10000, and its cycling test are the safety net), so no default budget either.
"""

from __future__ import annotations

import daqp
import numpy as np

from allocator.problem import AllocationProblem, Solution
from solvers.deadlines import deadline_after, remaining
from solvers.qp import Layout, accept, check_convex, classify_failure, is_barrier, layout_for, non_finite
from solvers.sqp import solve_sqp

SETTINGS = dict(eps_prox=-1e-2, eta_prox=1e-10, primal_tol=1e-9)  # the rest DAQP's defaults (docstring)
DAQP_INF = 1e30  # DAQP's infinity: bounds are clipped to +-DAQP_INF
EQUALITY = 5  # DAQP's sense of an equality row (active and immutable)
# DAQP's exit flags (its include/constants.h): > 0 a solution, < 0 none
OPTIMAL, SOFT_OPTIMAL = 1, 2
INFEASIBLE, ITERATION_LIMIT, TIME_LIMIT = -1, -4, -7
FLAGS = {OPTIMAL: "optimal", SOFT_OPTIMAL: "soft optimal", INFEASIBLE: "infeasible", -2: "cycling",
         -3: "unbounded", ITERATION_LIMIT: "iteration limit", -5: "non-convex",
         -6: "overdetermined initial working set", TIME_LIMIT: "time limit", -8: "unsupported"}
if "time_limit" not in daqp.Model().settings:  # an older daqp silently ignores settings it does not know
    raise ImportError(f"the daqp backend needs daqp >= 0.11 (the time_limit setting); found {daqp.__file__}")


def describe(flag: int) -> str:
    """DAQP's exit flag as words, with the number (messages and Solution.info)."""
    return DESCRIPTIONS.get(flag) or f"{FLAGS.get(flag, 'unknown exit flag')} (exit flag {flag})"


DESCRIPTIONS = {flag: f"{words} (exit flag {flag})" for flag, words in FLAGS.items()}  # formatted once


class _Form:
    """A layout's rows in DAQP's order: each variable's range as a simple bound (x[0..nx-1]), then the other
    rows as dense general rows; index maps from the layout's data to DAQP's arrays, built once per layout."""

    def __init__(self, layout: Layout) -> None:
        box = np.flatnonzero(layout.kinds == "box")
        by_var = np.argsort(layout.box_var[box], kind="stable")
        if not np.array_equal(layout.box_var[box][by_var], np.arange(layout.nx)):
            raise ValueError("the DAQP form needs exactly one range row per variable of the layout")
        general = np.flatnonzero(layout.kinds != "box")
        self.rows = np.concatenate([box[by_var], general])  # layout row of each DAQP row
        self.shape = (len(general), layout.nx)
        where = np.full(layout.n_lin, -1)
        where[general] = np.arange(len(general))
        in_general = where[layout.A_rows] >= 0
        self.src = np.flatnonzero(in_general)  # positions in the layout's A data (CSC)
        self.dst = where[layout.A_rows[in_general]] * layout.nx + layout.A_cols[in_general]  # in dense A
        self.sense = np.zeros(len(self.rows), dtype=np.intc)
        self.sense[layout.nx + np.flatnonzero(layout.kinds[general] == "eq")] = EQUALITY
        # the control step's direct path (no polygon rows): the dense rows' constant coefficients, where C's
        # entries go in them, and where the wrench's three rows are among DAQP's rows
        self.layout = layout
        self.direct = not layout.K
        self.A_template = self.A(layout.A_template)
        dense = np.full(layout.nnz, -1)
        dense[self.src] = self.dst
        self.dst_CT = dense[layout.pos_CT]  # (m, 3): C[j, i]'s place in the dense rows
        self.eq_rows = np.array([np.flatnonzero(self.rows == k)[0] for k in range(3)])  # layout rows 0-2
        self._kept: tuple | None = None  # data's last (l, u, bupper, blower): the layout's row bounds in DAQP's order

    def H(self, Px: np.ndarray) -> np.ndarray:
        """diag(Px), a new array (np.diag's work without its Python-level checks: half its time)."""
        H = np.zeros((len(Px), len(Px)))
        H.ravel()[::len(Px) + 1] = Px
        return H

    def A(self, Ax: np.ndarray) -> np.ndarray:
        A = np.zeros(self.shape)
        A.flat[self.dst] = Ax[self.src]
        return A

    def bounds(self, l: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(bupper, blower)."""
        return np.minimum(u[self.rows], DAQP_INF), np.maximum(l[self.rows], -DAQP_INF)

    def data(self, problem: AllocationProblem) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                                         np.ndarray]:
        """(Px, f, A, bupper, blower) of a problem in DAQP's form, new arrays: what form.A and form.bounds make
        of the layout's fill, built directly when there are no polygon rows (C into the dense rows' template;
        the rows' bounds but the wrench's kept in DAQP's order while the layout keeps them, Layout.row_bounds)."""
        layout = self.layout
        Px, f = layout.cost(problem)
        if not self.direct:
            _, _, Ax, l, u = layout.fill(problem)
            return (Px, f, self.A(Ax)) + self.bounds(l, u)
        A = self.A_template.copy()
        A.flat[self.dst_CT] = problem.C
        l, u = layout.row_bounds(problem)
        kept = self._kept
        if kept is None or kept[0] is not l or kept[1] is not u:
            kept = self._kept = (l, u) + self.bounds(l, u)  # (a new entry replaces the old one whole)
        bu, bl = kept[2].copy(), kept[3].copy()
        bu[self.eq_rows] = bl[self.eq_rows] = problem.wrench
        return Px, f, A, bu, bl


class _Workspace:
    """A daqp.Model for one layout: set up on the first run, afterwards updated with what changed.

    Every array handed to DAQP is a new one: the Model keeps pointers to them (it reads H and f again in its
    proximal iterations), so they must never change after the hand-over."""

    def __init__(self, layout: Layout, settings: dict) -> None:
        self.form = _Form(layout)  # (its layout: form.layout)
        self.settings = settings
        self.model: daqp.Model | None = None
        self.sent: tuple = ()  # the bytes of the Px, f, A and (bupper, blower) the model holds
        self.time_limit = 0.0  # the model's time_limit setting (0: none)

    def run(self, Px: np.ndarray, f: np.ndarray, A: np.ndarray, bu: np.ndarray, bl: np.ndarray,
            time_limit: float | None = None) -> tuple[int, np.ndarray | None, int]:
        """(DAQP's exit flag, x or None, iterations) of one solve of the data in DAQP's form (_Form.data; the
        diagonal of H as Px), arrays that are the caller's no longer (a negative flag from the set-up or the
        update: that flag, no x)."""
        form = self.form
        data = (Px.tobytes(), f.tobytes(), A.tobytes(), bu.tobytes() + bl.tobytes())
        limit = 0.0 if time_limit is None else max(time_limit, 1e-9)
        if self.model is None:
            model = daqp.Model()
            model.settings = dict(self.settings, time_limit=limit)
            flag, _ = model.setup(form.H(Px), f, A, bu, bl, form.sense.copy())
            if flag < 0:
                return flag, None, 0
            self.model, self.time_limit = model, limit
        else:
            model = self.model
            changed: dict = {}
            old = self.sent
            if data[0] != old[0]:
                changed["H"] = form.H(Px)
            if data[1] != old[1]:
                changed["f"] = f
            if data[2] != old[2]:
                changed["A"] = A
            if data[3] != old[3]:
                changed["bupper"], changed["blower"] = bu, bl
            if changed:
                flag = model.update(**changed)
                if flag < 0:
                    return flag, None, 0
            if limit != self.time_limit:
                model.settings = {"time_limit": limit}
                self.time_limit = limit
        self.sent = data
        x, _, flag, info = model.solve()
        return flag, x, info["iterations"]


class DAQPBackend:
    circle = "polygon"  # friction circles: the inscribed polygon (options.polygon_sides)

    def __init__(self, name: str = "daqp", settings: dict | None = None) -> None:
        self.name = name
        self.settings = dict(SETTINGS, **(settings or {}))
        self._workspaces: dict = {}

    def reset(self) -> None:
        """Drop every Model: the next solve sets DAQP up afresh, as a new backend would (a set-up is about
        20 us here, so nothing is kept)."""
        self._workspaces.clear()

    def _discard(self, key) -> None:
        """Forget a structure's Model after a solve without an answer (its working set is not reliable)."""
        self._workspaces.pop(key, None)

    def _workspace(self, key, layout: Layout) -> _Workspace:
        ws = self._workspaces.get(key)
        if ws is None:
            ws = self._workspaces[key] = _Workspace(layout, self.settings)
        return ws

    def _run(self, key, ws: _Workspace, Px, f, A, bu, bl, time_limit=None) -> tuple[int, np.ndarray | None, int]:
        flag, x, its = ws.run(Px, f, A, bu, bl, time_limit)
        if flag <= 0 or x is None:
            self._discard(key)  # a failed solve leaves no trace: the next call starts from a new Model
        return flag, x, its

    def _qp(self, key):
        def qp_solve(layout, Px, q, Ax, l, u, x0, time_limit=None):
            # x0 is not used: the Model starts from the working set of the previous subproblem
            bad = non_finite(Px, q, Ax, l, u)
            if bad:
                return None, bad, 0
            ws = self._workspace(key, layout)
            form = ws.form
            flag, x, its = self._run(key, ws, Px, q.copy(), form.A(Ax), *form.bounds(l, u), time_limit)
            if flag > 0 and x is not None and np.isfinite(x).all():
                return x, describe(flag), its
            if flag > 0:
                self._discard(key)  # a non-finite iterate leaves no trace
            return None, describe(flag), its
        return qp_solve

    def solve(self, problem: AllocationProblem) -> Solution:
        refused = check_convex(problem, self.name)
        if refused is not None:
            return refused
        key = (problem.structure_key, problem.criterion.name, problem.criterion.delta > 0, "qp")
        if is_barrier(problem.criterion.name):
            sol = solve_sqp(problem, self._qp(key), self.name)
            if sol.status != "optimal":
                self._discard(key)
            return sol
        deadline = deadline_after(problem.options.time_limit)
        ws = self._workspaces.get(key)  # the key determines the layout: the workspace's, once there is one
        if ws is None:
            ws = self._workspace(key, layout_for(problem))
        Px, f, A, bu, bl = ws.form.data(problem)
        flag, x, its = self._run(key, ws, Px, f, A, bu, bl, remaining(deadline))
        if flag > 0 and x is not None:
            sol = accept(problem, x[:problem.m].copy(), self.name, iterations=its,
                         info={"status": describe(flag), "exitflag": flag})
            if sol.status != "optimal" and not np.isfinite(x).all():
                self._discard(key)  # a non-finite iterate leaves no trace: the next call starts anew
            return sol
        if flag == TIME_LIMIT:
            return Solution(None, "time_limit", its, message=f"daqp: {describe(flag)} after {its} iterations")
        if flag == INFEASIBLE:
            return Solution(None, "infeasible", its, message=f"daqp: {describe(flag)}")
        return classify_failure(problem, self.name, f"{describe(flag)} after {its} iterations")


def create(name: str = "daqp") -> DAQPBackend:
    return DAQPBackend(name)
