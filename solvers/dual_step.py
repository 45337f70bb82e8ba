"""The compiled control step of the `dual` backend: one `Allocator.step` from the state to the result's fields in
one compiled call (issue 29, item 2), and the same step over a batch of states (`Allocator.step_batch`).

`control_step` runs the per-step path of every backend, written once in compiled form and called from here:
C from the steering (allocator.kinematics, Eq. 4), the box (allocator.robot's Eq. 33, failed joints at 0),
the criterion's separable terms (allocator.separable), the dual solve (solvers.dual_kernel), and the shared
checks of postprocess.finish: the wrench within the one tolerance, the torques inside their limits (by
construction), the objective, the certificate (allocator.certificate.separable_gap), the saturation flags and
the exact power. A step it does not certify (a wrench beyond reach, a residual the polish would correct, a
bound the fast fit cannot decide, non-finite input) returns FALLBACK: the Allocator then runs the Python path
(allocator.interface.run: the saturation step, numpy's exact fit, the fallbacks), so every result passes the
same checks whichever path answered it.
"""

from __future__ import annotations

import math
import time
from functools import partial

import numpy as np

from allocator.batch import BatchRows
from allocator.certificate import CERTIFICATE_ATOL, CERTIFICATE_RTOL, SMALL_COND, separable_gap
from allocator.criteria import Criterion
from allocator.energy import Power, exact_power
from allocator.feasibility import POLISHED, WRENCH_FLOOR, WRENCH_RTOL, capacity_of, kkt_residual
from allocator.fixed import fixed_mask, is_fixed
from allocator.kinematics import constraint_matrix_into
from allocator.problem import AllocationResult, Options, result_fields, saturation_flags
from allocator.robot import Robot, traction_limits_into
from allocator.separable import joint_value
from allocator.validation import MAX_MAGNITUDE
from solvers import dual_kernel as K
from solvers.compiled import inline_kernel, kernel

CERTIFIED = 0  # the result's fields are in the outputs
FALLBACK = 1  # the Python path decides this step

# rows of `model` (m columns): the robot's and the criterion's per-joint data, fixed for an Allocator
KAPPA_A, KAPPA_B, WEIGHTS, LOWER, UPPER, MOTOR, NORMAL, COULOMB, LEVER, FAILED, FIXED = range(11)
MODEL_ROWS = 11
# entries of `params`
ZONE_WEIGHT, DELTA, QUADRATIC, ENERGY, VISCOUS, VELOCITY_LIMITS, MAX_ITERATIONS, PARAMS = 0, 1, 2, 3, 4, 5, 6, 7
# rows of control_step's workspace (each max(m, 3) long): the criterion's separable terms q, c, lin, the box solved
# in, the Farkas certificate, the wrench residual; then the dual solve's (solvers.dual_kernel.dual_solve_in)
S_Q, S_C, S_LIN, S_LO, S_UP, S_CERTIFICATE, S_RESIDUAL = range(7)
STEP_ROWS = 7
# entries of `out`
ITERATIONS, RESIDUAL, R0, OBJECTIVE, GAP, POWER_OUT, POWER_LOSS, OUTCOME, OUT = 0, 1, 2, 5, 6, 7, 8, 9, 10
MAX_NEWTON_STEPS = 100  # a warm step takes 0-2, a cold one 3-10 on the agreement corpus
# converged: max |F - C^T tau| within half the residual the shared polish leaves alone (feasibility.POLISHED), so
# that a converged answer is handed over as it is
RESIDUAL_RTOL = 0.5 * POLISHED
STALL_RTOL = 1e-9  # a stalled ascent is accepted when max |F - C^T tau| <= STALL_RTOL (1 + max |F|)
# the fields of a certified result that are its own (CompiledStep.step), beside what all of them share
STEP_FIELDS = ("torques", "iterations", "wrench_residual", "solve_time_ms", "optimality_gap", "optimality_measure",
               "objective_measure", "power_measure", "lower", "upper")


@inline_kernel
def within_magnitude(v: np.ndarray) -> bool:
    """Every value finite and at most MAX_MAGNITUDE in magnitude (allocator.validation's bound)."""
    for k in range(v.shape[0]):
        if not abs(v[k]) <= MAX_MAGNITUDE:
            return False
    return True


@inline_kernel
def control_step(geometry: np.ndarray, model: np.ndarray, params: np.ndarray, phi: np.ndarray, F: np.ndarray,
                 qd: np.ndarray, velocity_known: bool, warm: bool, lam: np.ndarray, guessed: bool, C: np.ndarray,
                 lower: np.ndarray, upper: np.ndarray, tau: np.ndarray, flags: np.ndarray,
                 out: np.ndarray, work: np.ndarray) -> int:
    """One control step (module docstring) into C, lower, upper, tau, flags (int8) and out (ITERATIONS ...
    OUTCOME); lam: the multiplier, read when warm and left at this step's; guessed: tau holds a warm start
    (the barrier joints' first guesses, clipped into the box); work: step_workspace(m), overwritten. Returns
    CERTIFIED or FALLBACK."""
    m = C.shape[0]
    if not (within_magnitude(phi) and within_magnitude(F) and (not velocity_known or within_magnitude(qd))):
        return FALLBACK  # the Python path names the field
    constraint_matrix_into(geometry, phi, C)
    zw, delta = params[ZONE_WEIGHT], params[DELTA]
    if params[VELOCITY_LIMITS] > 0.0 and velocity_known:
        traction_limits_into(model[MOTOR], model[NORMAL], model[COULOMB], model[LEVER], qd, params[VISCOUS],
                             lower, upper)
    else:
        lower[:] = model[LOWER]
        upper[:] = model[UPPER]
    q, c, lin = work[S_Q, :m], work[S_C, :m], work[S_LIN, :m]
    lo, up = work[S_LO, :m], work[S_UP, :m]  # the box solved in: a fixed joint at its midpoint (allocator.fixed)
    for j in range(m):
        if model[FAILED, j] > 0.0:
            lower[j] = upper[j] = 0.0
        fixed = is_fixed(lower[j], upper[j])
        if fixed != (model[FIXED, j] > 0.0) or (fixed and zw > 0.0):
            return FALLBACK  # another set of fixed joints than the Allocator's, or a barrier on one: Python's
        if fixed:
            lo[j] = up[j] = 0.5 * (lower[j] + upper[j])
        else:
            lo[j], up[j] = lower[j], upper[j]
        v = qd[j] if velocity_known else 0.0
        q[j] = params[QUADRATIC] * model[WEIGHTS, j] + params[ENERGY] * model[KAPPA_B, j]
        c[j] = params[ENERGY] * (model[KAPPA_A, j] + 0.5 * abs(v))
        lin[j] = params[ENERGY] * 0.5 * v
        if zw <= 0.0 and q[j] <= 0.0 and (delta <= 0.0 or c[j] <= 0.0):
            return FALLBACK  # no curvature: solvers.dual_ refuses it by name
        tau[j] = min(max(tau[j], lo[j]), up[j]) if guessed else 0.5 * (lo[j] + up[j])
    certificate, dual_work = work[S_CERTIFICATE, :3], work[STEP_ROWS:]
    cap = int(params[MAX_ITERATIONS])
    outcome, its, residual = K.dual_solve_in(C, F, q, c, lin, lo, up, zw, delta, K.NO_WHEELS, K.NO_LEVERS,
                                             K.NO_BOUNDS, K.NO_MEMBERS, lam, warm, tau, cap, RESIDUAL_RTOL, certificate,
                                             dual_work)
    if warm and (outcome == K.NOT_CONVERGED or outcome == K.STALLED):  # as solvers.dual_: once more, cold
        for j in range(m):
            tau[j] = 0.5 * (lo[j] + up[j])
        outcome, more, residual = K.dual_solve_in(C, F, q, c, lin, lo, up, zw, delta, K.NO_WHEELS, K.NO_LEVERS,
                                                  K.NO_BOUNDS, K.NO_MEMBERS, lam, False, tau, cap, RESIDUAL_RTOL,
                                                  certificate, dual_work)
        its += more
    out[ITERATIONS] = its
    out[OUTCOME] = outcome
    f_max = max(abs(F[0]), abs(F[1]), abs(F[2]))
    if outcome != K.OPTIMAL and not (outcome != K.INFEASIBLE and residual <= STALL_RTOL * (1.0 + f_max)):
        return FALLBACK
    # postprocess.finish's checks: the residual (no polish needed), the torques inside the limits
    r = work[S_RESIDUAL, :3]
    rmax = K.wrench_gap(C, F, tau, r)
    out[R0], out[R0 + 1], out[R0 + 2] = r[0], r[1], r[2]
    if not rmax <= POLISHED * (1.0 + f_max):
        return FALLBACK
    for j in range(m):
        if not lo[j] <= tau[j] <= up[j] or (zw > 0.0 and not lo[j] < tau[j] < up[j]):
            return FALLBACK
    capacity = capacity_of(C, lower, upper)
    if rmax > WRENCH_RTOL * f_max + WRENCH_FLOOR * (1.0 + capacity):
        return FALLBACK
    h = 0.0  # the objective on the joints left free (a fixed joint's term is no choice)
    for j in range(m):
        if lo[j] < up[j]:
            h += joint_value(tau[j], q[j], c[j], lin[j], lo[j], up[j], zw, delta)
    if not math.isfinite(h):
        return FALLBACK
    gap = separable_gap(C, lo, up, tau, r, q, c, lin, zw, delta, SMALL_COND)
    if not (gap >= 0.0 and gap <= CERTIFICATE_RTOL * abs(h) + CERTIFICATE_ATOL):
        return FALLBACK
    saturation_flags(tau, lower, upper, flags)
    out[RESIDUAL] = rmax
    out[OBJECTIVE] = h
    out[GAP] = gap
    if velocity_known:
        out[POWER_OUT], out[POWER_LOSS] = exact_power(tau, qd, model[KAPPA_A], model[KAPPA_B])
    return CERTIFIED


@kernel
def control_steps(geometry: np.ndarray, model: np.ndarray, params: np.ndarray, states: np.ndarray,
                  velocity_known: bool, warm: bool, lam: np.ndarray, guessed: bool, C: np.ndarray,
                  lower: np.ndarray, upper: np.ndarray, tau: np.ndarray, flags: np.ndarray, out: np.ndarray,
                  codes: np.ndarray) -> int:
    """control_step for N states (the rows of states (N, n + 3 + m): steering, wrench, joint velocities (zeros when
    not known); lam (N, 3)) on one core, into C (N, m, 3),
    lower, upper, tau, flags (N, m), out (N, OUT) and codes (N). The one entry point from Python: a single step
    is a batch of one (each entry point compiles the whole step again: one is the cheapest first use). One
    workspace serves every state. Returns how many states are certified."""
    n = geometry.shape[1]
    work = step_workspace(C.shape[1])
    certified = 0
    for k in range(states.shape[0]):
        phi, F, qd = states[k, :n], states[k, n:n + 3], states[k, n + 3:]
        codes[k] = control_step(geometry, model, params, phi, F, qd, velocity_known, warm, lam[k], guessed, C[k],
                                lower[k], upper[k], tau[k], flags[k], out[k], work)
        certified += codes[k] == CERTIFIED
    return certified


@kernel
def step_workspace(m: int) -> np.ndarray:
    """A workspace of control_step for m joints: its own rows, then the dual solve's."""
    return np.empty((STEP_ROWS + K.WORK_ROWS, max(m, 3)))


class CompiledStep:
    """The compiled step of one Allocator (its robot, criterion, options and failed joints), with its workspace:
    `step` returns the AllocationResult of a certified step, or None where the Python path decides."""

    def __init__(self, robot: Robot, crit: Criterion, options: Options, failed: tuple[int, ...], name: str) -> None:
        m = robot.m
        info = crit.info
        self.robot, self.criterion, self.name = robot, crit, name
        model = np.zeros((MODEL_ROWS, m))
        model[KAPPA_A], model[KAPPA_B] = robot.kappa_a, robot.kappa_b
        model[WEIGHTS] = crit.weights
        model[LOWER], model[UPPER] = robot.static_limits
        model[MOTOR], model[NORMAL] = robot.motor_limit, np.repeat(robot.normal_force, 2)
        model[COULOMB], model[LEVER] = robot.traction_coulomb, robot.lever
        model[FAILED, list(failed)] = 1.0
        self.model = model
        params = np.zeros(PARAMS)
        params[ZONE_WEIGHT] = crit.barrier_weight if info.barrier else 0.0
        params[DELTA] = crit.delta if info.energy else 0.0
        params[QUADRATIC], params[ENERGY] = float(info.quadratic), float(info.energy)
        params[VISCOUS], params[VELOCITY_LIMITS] = robot.traction_viscous, float(robot.limits_depend_on_velocity)
        params[MAX_ITERATIONS] = min(MAX_NEWTON_STEPS, options.max_iterations)
        self.params = params
        self.static = not robot.limits_depend_on_velocity
        lower, upper = (v.copy() for v in robot.static_limits)
        lower[list(failed)] = upper[list(failed)] = 0.0
        for v in (lower, upper):
            v.flags.writeable = False
        self.static_limits = (lower, upper)  # what the results of static limits carry (shared, read-only)
        fixed = fixed_mask(lower, upper)
        model[FIXED] = fixed
        self.fixed_joints = tuple(int(j) for j in np.flatnonzero(fixed))
        self.lam = np.zeros((1, 3))  # the last step's multiplier
        self.warm = False
        self._zeros = np.zeros(m)
        self.at_rest = self._zeros  # the joint velocities of a state that gives none (unknown: not used)
        # step's workspace, a batch of one: what no result keeps (the limits a result keeps are the shared static
        # ones or copies, its torques and C fresh arrays of each step)
        self._C, self._lower, self._upper = np.empty((1, m, 3)), np.empty((1, m)), np.empty((1, m))
        self._flags, self._out = np.empty((1, m), dtype=np.int8), np.empty((1, OUT))
        self._outputs = self._out[0]
        self._codes = np.empty(1, dtype=np.int64)
        labels = {k: v for k, v in (("joint_names", robot.joint_names), ("warnings", robot.warnings)) if v}
        # what every certified result of this step shares (AllocationResult.of)
        self._fields = result_fields(*STEP_FIELDS, status="optimal", criterion=crit.name, backend=name,
                                     certified=True, fixed_joints=self.fixed_joints, **labels)
        if self.static:
            self._fields["lower"], self._fields["upper"] = self.static_limits

    def reset(self) -> None:
        """Forget the multiplier: the next step starts cold."""
        self.warm = False

    def step(self, state: np.ndarray, known: bool, t0: float,
             warm_start: np.ndarray | None = None) -> AllocationResult | None:
        """The certified result of this state (steering, wrench, joint velocities: state_row's, this step's own
        array), or None (the Python path decides: module docstring); known: the joint velocities were given;
        warm_start: torques to start the barrier joints' one-dimensional solves from."""
        m = self.robot.m
        tau = np.empty((1, m)) if warm_start is None else np.array(warm_start, dtype=float).reshape(1, m)
        certified = control_steps(self.robot.geometry, self.model, self.params, state.reshape(1, -1), known,
                                  self.warm, self.lam, warm_start is not None, self._C, self._lower, self._upper, tau,
                                  self._flags, self._out, self._codes)
        if not certified:
            self.warm = False
            return None
        self.warm = True
        out = self._outputs.tolist()
        power = None
        if known:
            power = Power(out[POWER_OUT], out[POWER_LOSS], out[POWER_OUT] + out[POWER_LOSS])
        tau = tau[0]
        if self.static:
            lower, upper = self.static_limits
            limits = {}
        else:
            lower, upper = self._lower[0].copy(), self._upper[0].copy()
            limits = {"lower": lower, "upper": upper}
        return AllocationResult.of(
            self._fields, torques=tau, iterations=int(out[ITERATIONS]), wrench_residual=out[RESIDUAL],
            solve_time_ms=(time.perf_counter() - t0) * 1e3, optimality_gap=out[GAP],
            optimality_measure=partial(self._optimality, state, known, lower, upper, tau),
            objective_measure=out[OBJECTIVE], power_measure=power, **limits)

    def _optimality(self, state: np.ndarray, known: bool, lower: np.ndarray, upper: np.ndarray,
                    tau: np.ndarray) -> float:
        """The KKT residual (feasibility.kkt_residual, on the free joints) of the result of this state (its own
        array): C computed again from its steering, as the step computed it."""
        n = self.robot.n
        crit = self.criterion.on(lower, upper, state[n + 3:] if known else self._zeros)
        return kkt_residual(crit, self.robot.constraint_matrix_of(state[:n]), lower, upper, tau)

    def steps(self, phi: np.ndarray, F: np.ndarray, qd: np.ndarray | None) -> BatchRows:
        """control_steps over N states, each cold: the rows it certified whole (torques, limits, objective, Newton
        steps, the certificate's gap, the residual, the saturation flags and, with joint velocities, the power);
        the others are for the caller to fill (allocator.batch.assemble_batch)."""
        N, m = F.shape[0], self.robot.m
        known = qd is not None
        C, lower, upper, tau = np.empty((N, m, 3)), np.empty((N, m)), np.empty((N, m)), np.empty((N, m))
        flags, out, codes = np.empty((N, m), dtype=np.int8), np.empty((N, OUT)), np.empty(N, dtype=np.int64)
        states = np.hstack((phi, F, np.zeros((N, m)) if qd is None else qd), dtype=np.float64)
        control_steps(self.robot.geometry, self.model, self.params, states, known, False, np.zeros((N, 3)),
                      False, C, lower, upper, tau, flags, out, codes)
        power = None
        if known:
            power = np.empty((N, 3))
            power[:, 0], power[:, 1] = out[:, POWER_OUT], out[:, POWER_LOSS]
            power[:, 2] = power[:, 0] + power[:, 1]
        return BatchRows(codes == CERTIFIED, tau, lower, upper, out[:, OBJECTIVE].copy(),
                         out[:, ITERATIONS].astype(np.int64), out[:, GAP].copy(), out[:, RESIDUAL].copy(), flags,
                         power)
