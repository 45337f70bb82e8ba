"""The `dual` backend: the three-unknown dual method for the separable convex criteria (min_norm, energy,
feasible_zone, energy_zone; smoothed, and exact at delta = 0) under C^T tau = F and per-joint boxes, and under
friction circles (each wheel's pair of torques answers its prices within box and circle together).

Whatever the number of casters, the unknown is the multiplier lambda in R^3 of C^T tau = F; each joint's torque
is a closed-form or one-dimensional function of (C lambda)_j (solvers.dual_kernel). The kernel is compiled by
numba (solvers.compiled). Each step starts from the previous step's multiplier of the same structure; a wrench
beyond reach ends with a Farkas certificate (Solution.info["certificate"]), and the interface's saturation
step follows. Derivation and convergence: docs/solvers.md, "The dual method".
"""

from __future__ import annotations

import numpy as np

from allocator.criteria import Criterion
from allocator.feasibility import POLISHED
from allocator.problem import AllocationProblem, Solution
from solvers import dual_kernel as K
from solvers.newton import newton_direction
from solvers.nullspace import descend
from solvers.qp import accept, check_convex, classify_failure, energy_coefficients

MAX_ITERATIONS = 100  # Newton steps (a warm step takes 0-2, a cold one 3-10 on the agreement corpus)
STALL_RTOL = 1e-9  # a stalled line search is accepted when max |F - C^T tau| <= STALL_RTOL (1 + max |F|)
# converged: max |F - C^T tau| within half the residual the shared polish leaves alone (feasibility.POLISHED), so
# that a converged answer is handed over as it is
RESIDUAL_RTOL = 0.5 * POLISHED


def joint_terms(crit: Criterion) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(q, c, lin, zw) of h_j(tau) = q_j tau^2 + c_j A_delta(tau) + lin_j tau + zw / g_j(tau) (+ a constant),
    the kernel's form of the criterion, from its parts (CriterionInfo: quadratic, energy, barrier)."""
    info = crit.info
    m = crit.lower.shape[0]
    q, c, lin = np.zeros(m), np.zeros(m), np.zeros(m)
    if info.quadratic and crit.weights is not None:
        q = q + crit.weights
    if info.energy:
        kb, ce, le = energy_coefficients(crit)
        q, c, lin = q + kb, c + ce, lin + le
    zw = crit.barrier_weight if info.barrier else 0.0
    return q, c, lin, float(zw)


def degenerate_joints(q: np.ndarray, c: np.ndarray, zw: float, delta: float) -> np.ndarray:
    """Joints whose term is not strictly convex (no kappa_b and, at delta = 0 or without c, no curvature
    anywhere): their tau(y) is set-valued and the dual gives no torque there."""
    if zw > 0.0:
        return np.zeros(np.shape(q), dtype=bool)
    return (q <= 0.0) & ((delta <= 0.0) | (c <= 0.0))


def circle_arrays(problem: AllocationProblem) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The kernel's friction circles (dual_kernel.respond): wheels (k, 2) joint indices, inv_lever (k, 2), bound
    (k,) and member (m,): the circle of each joint, -1 for a joint with its box alone (box traction: k = 0)."""
    member = np.full(problem.m, -1, dtype=np.int64)
    contact = problem.contact
    if contact is None or not len(contact.bound):
        return np.zeros((0, 2), dtype=np.int64), np.zeros((0, 2)), np.zeros(0), member
    wheels = np.ascontiguousarray(contact.joints, dtype=np.int64)
    member[wheels[:, 0]] = member[wheels[:, 1]] = np.arange(len(wheels))
    return wheels, np.ascontiguousarray(contact.inv_lever, dtype=float), \
        np.ascontiguousarray(contact.bound, dtype=float), member


def circles_without_room(lower: np.ndarray, upper: np.ndarray, wheels: np.ndarray, inv_lever: np.ndarray,
                         bound: np.ndarray) -> np.ndarray:
    """The wheels whose box and circle share no point strictly inside the circle (the box's point nearest 0 is
    on or beyond it: a limits override away from 0, or a circle of radius 0): no Slater point, so no multiplier
    of the circle need exist and the secular equation has no root to bracket."""
    nearest = np.minimum(np.maximum(0.0, lower[wheels]), upper[wheels])  # (k, 2)
    return np.flatnonzero(np.hypot(*(nearest * inv_lever).T) >= bound)


class DualBackend:
    circle = "projection"  # friction circles exactly: each wheel's response within box and circle (docs/solvers.md)

    def __init__(self, name: str = "dual") -> None:
        self.name = name
        self._multipliers: dict = {}  # structure -> the last optimal step's lambda

    def reset(self) -> None:
        """Forget the multipliers: the next solve starts cold, as a new backend's."""
        self._multipliers.clear()

    def solve(self, problem: AllocationProblem) -> Solution:
        refused = check_convex(problem, self.name)
        if refused is not None:
            return refused
        crit = problem.criterion
        q, c, lin, zw = joint_terms(crit)
        delta = float(crit.delta) if crit.info.energy else 0.0
        bad = np.flatnonzero(degenerate_joints(q, c, zw, delta))
        if bad.size:
            return Solution(None, "failed", message=f"{self.name}: joint {int(bad[0])}'s criterion term is not "
                            "strictly convex (kappa_b = 0 and, at delta = 0 or with kappa_a = qd = 0, no "
                            "curvature): the dual method needs one; use daqp, osqp or clarabel")
        wheels, inv_lever, bound, member = circle_arrays(problem)
        tight = circles_without_room(problem.lower, problem.upper, wheels, inv_lever, bound) if len(bound) else ()
        if len(tight):
            return Solution(None, "failed", message=f"{self.name}: the circle of contact wheel {int(tight[0])} leaves "
                            "its joints' limits no point strictly inside it; use clarabel")
        key = (problem.structure_key, crit.name)
        previous = self._multipliers.get(key)
        lam = np.zeros(3) if previous is None else previous.copy()
        lo, up = problem.lower, problem.upper
        tau = np.minimum(np.maximum(problem.warm_start, lo), up) if problem.warm_start is not None \
            else 0.5 * (lo + up)
        certificate = np.zeros(3)
        cap = min(MAX_ITERATIONS, problem.options.max_iterations)
        C = np.ascontiguousarray(problem.C)
        start = tau.copy()
        circles = (wheels, inv_lever, bound, member)
        outcome, its, residual = K.dual_solve(C, problem.wrench, q, c, lin, lo, up, zw, delta, *circles, lam,
                                              previous is not None, tau, cap, RESIDUAL_RTOL, certificate)
        if previous is not None and outcome in (K.NOT_CONVERGED, K.STALLED):
            # a multiplier far from this step's (after a saturated step's boundary target, say) can leave the
            # barrier joints pinned at their limits, where the Newton matrix is tiny: start again cold
            tau = start
            outcome, more, residual = K.dual_solve(C, problem.wrench, q, c, lin, lo, up, zw, delta, *circles, lam,
                                                   False, tau, cap, RESIDUAL_RTOL, certificate)
            its += more
        info = {"outcome": K.OUTCOMES[outcome], "multiplier": lam}
        if outcome == K.INFEASIBLE:
            self._multipliers.pop(key, None)
            return Solution(None, "infeasible", its, message=f"{self.name}: Farkas certificate "
                            f"{certificate.tolist()}", info=dict(info, certificate=certificate))
        if outcome == K.OPTIMAL or residual <= STALL_RTOL * (1.0 + problem.wrench_magnitude):
            # (a stalled or capped ascent at floating-point resolution of the wrench: the shared polish ends it)
            sol = accept(problem, tau, self.name, iterations=its, info=info)
            if sol.status == "optimal":
                self._multipliers[key] = lam
            return sol
        self._multipliers.pop(key, None)
        message = f"{K.OUTCOMES[outcome]} after {its} Newton steps (max |F - C^T tau| = {residual:.3g})"
        if crit.barrier and crit.smooth and problem.contact is None:
            # a barrier optimum in a sliver of the box (wrenches at 0.999 of reach): tau_j - l_j ~ y_j^(-1/2) makes
            # the dual's Newton steps undershoot, by a constant amount of lambda each; the primal Newton method
            # in the null space (solvers.newton) converges there (docs/solvers.md)
            sol = descend(problem, newton_direction, self.name)
            if sol.status == "optimal":
                sol.message = f"{message}; finished by Newton's method in the null space"
                return sol
        return classify_failure(problem, self.name, message)


    def solve_batch(self, C: np.ndarray, F: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                    crit: Criterion) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """N independent problems (C: N x m x 3, F: N x 3) on one box (lower, upper: m) under crit (its joint
        velocities N x m), each from a cold start, in one compiled loop (Allocator.step_batch): (torques N x m,
        which states the dual method solved (the others, beyond reach or not converged, go through solve),
        Newton steps N)."""
        N, m = C.shape[0], C.shape[1]
        if check_convex_criterion(crit) is not None:
            return np.zeros((N, m)), np.zeros(N, dtype=bool), np.full(N, -1)
        q, c, lin, zw = joint_terms(crit)
        delta = float(crit.delta) if crit.info.energy else 0.0
        qs, cs, lins, los, ups = (np.ascontiguousarray(np.broadcast_to(v, (N, m))) for v in (q, c, lin, lower, upper))
        tau, lam = np.empty((N, m)), np.empty((N, 3))
        outcome, iterations, residual = np.empty(N, dtype=np.int64), np.empty(N, dtype=np.int64), np.empty(N)
        K.dual_solve_batch(np.ascontiguousarray(C), np.ascontiguousarray(F), qs, cs, lins, los, ups, zw, delta,
                           MAX_ITERATIONS, RESIDUAL_RTOL, tau, lam, outcome, iterations, residual)
        solved = outcome == K.OPTIMAL
        degenerate = degenerate_joints(qs, cs, zw, delta).any(axis=1)
        return tau, solved & ~degenerate, iterations


def check_convex_criterion(crit: Criterion) -> str | None:
    """A reason the dual method cannot take this criterion (non-convex), or None."""
    return None if crit.convex else f"{crit.name!r} is non-convex"


def create(name: str = "dual") -> DualBackend:
    return DualBackend(name)
