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
from allocator.problem import AllocationProblem, Options, Solution
from allocator.robot import Robot
from allocator.separable import separable_form
from solvers import dual_kernel as K
from solvers.dual_step import MAX_NEWTON_STEPS, RESIDUAL_RTOL, STALL_RTOL, CompiledStep
from solvers.newton import newton_direction
from solvers.nullspace import descend
from solvers.qp import accept, check_convex, classify_failure

MAX_ITERATIONS = MAX_NEWTON_STEPS


def joint_terms(crit: Criterion) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(q, c, lin, zw) of the kernel's form of the criterion (allocator.separable.separable_form)."""
    return separable_form(crit)[:4]


def degenerate_joints(q: np.ndarray, c: np.ndarray, zw: float, delta: float) -> np.ndarray:
    """Joints whose term is not strictly convex (no kappa_b and, at delta = 0 or without c, no curvature
    anywhere): their tau(y) is set-valued and the dual gives no torque there."""
    if zw > 0.0:
        return np.zeros(np.shape(q), dtype=bool)
    return (q <= 0.0) & ((delta <= 0.0) | (c <= 0.0))


def circle_arrays(problem: AllocationProblem) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The kernel's friction circles (dual_kernel.respond): wheels (k, 2) joint indices, inv_lever (k, 2), bound
    (k,) and member (m,): the circle of each joint, -1 for a joint with its box alone (box traction: the kernel's
    empty NO_* arrays)."""
    contact = problem.contact
    if contact is None or not len(contact.bound):
        return K.NO_WHEELS, K.NO_LEVERS, K.NO_BOUNDS, K.NO_MEMBERS
    member = np.full(problem.m, -1, dtype=np.int64)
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
        self._steps: list[CompiledStep] = []  # the compiled steps made for Allocators (reset with the backend)

    def reset(self) -> None:
        """Forget the multipliers: the next solve starts cold, as a new backend's."""
        self._multipliers.clear()
        for step in self._steps:
            step.reset()

    def compiled_step(self, robot: Robot, crit: Criterion, options: Options,
                      failed: tuple[int, ...]) -> CompiledStep | None:
        """The compiled control step (solvers/dual_step.py) of an Allocator on this robot, criterion, options and
        failed joints, or None where the robot's step needs what it does not compute (friction circles,
        transmissions, torque-speed curves, joint friction, loads that move with the steering)."""
        if not crit.convex or robot.traction_model != "box" or robot.transmission is not None \
                or robot.motor_curves is not None or robot.has_friction or robot.limits_depend_on_steering:
            return None
        step = CompiledStep(robot, crit, options, failed, self.name)
        self._steps.append(step)
        return step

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
        tight = circles_without_room(problem.lower, problem.upper, wheels, inv_lever, bound)
        if tight.size:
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


def create(name: str = "dual") -> DualBackend:
    return DualBackend(name)
