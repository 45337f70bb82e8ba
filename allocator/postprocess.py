"""The shared post-processing of every backend's answer (done once, here): `finish` turns a backend's
Solution into an AllocationResult (polish into the box and back onto C^T tau = F, the wrench residual, the
objective, the exact power, the (lazy) optimality measure; the fixed joints put back), and `saturate` is the
saturation step after a backend found no torques meeting the wrench (the closest wrench, what is left
unallocated). Torques never leave the limits."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from functools import partial
from typing import TypeVar

import numpy as np

from .backends import Backend
from .certificate import certificate_tolerance, certified
from .contact_certificate import active_normals, certified_under_contact
from .criteria import Criterion
from .errors import AllocationInputError, BackendFailure, TimeLimitReached
from .feasibility import (
    POLISHED,
    WRENCH_FLOOR,
    WRENCH_RTOL,
    closest_wrench,
    kkt_residual,
    lost_directions,
    polish_with_residual,
    reachable_scale,
    strictly_feasible_point,
    wrench_tolerance,
)
from .problem import DEFAULT_TOLERANCE, AllocationProblem, AllocationResult, Solution
from .traction import Contact, into_circles

_T = TypeVar("_T")


def finish(sol: Solution, name: str, problem: AllocationProblem, elapsed_ms: float,
           saturated: tuple | None = None, full: tuple | None = None, traction: str = "box") -> AllocationResult:
    """A backend's Solution as an AllocationResult, with the checks every backend shares (done once here).

    saturated: (tau, lost directions) when the wrench is beyond reach (Allocator.solve's saturation step).
    full: (problem, fixed mask, tau on the fixed joints) when `problem` is the free joints' part of it.
    traction: "box", "circle" (cones) or "polygon" (the backend's account of the friction circles).
    Under friction circles every wheel's contact force ends inside its circle (traction.into_circles)."""
    C, F, lo, up = problem.C, problem.wrench, problem.lower, problem.upper
    contact = problem.contact
    crit = problem.criterion
    unallocated = None
    lost = None
    residual = None  # max |r|, when already known
    if saturated is not None:
        tau, lost = saturated
        if contact is not None:
            tau = into_circles(tau, contact)
        r = F - C.T @ tau
        unallocated = r
        status = "saturated"
    elif sol.status in ("optimal", "max_iterations"):
        checked = sol.checked  # (torques, r, max |r|): torques the backend found finite and within the limits
        known = None
        if checked is not None and checked[0] is sol.torques:
            known = checked[1:]
        elif sol.torques is None or np.shape(sol.torques) != lo.shape or not np.isfinite(sol.torques).all():
            raise BackendFailure(name, "returned no finite torque vector of the right length")
        # within the limits, r = F - C^T tau
        if known is not None and known[1] <= POLISHED * (1.0 + problem.wrench_magnitude):
            tau, (r, residual) = sol.torques, known  # polish_with_residual would leave them as they are
        else:
            tau, r, residual = polish_with_residual(C, F, lo, up, sol.torques, problem.wrench_magnitude,
                                                    residual=known)
        if crit.barrier and not np.isfinite(crit.values(tau).sum()):
            # polishing put a joint on a limit, where the barrier is infinite: keep the solver's interior answer
            tau = np.minimum(np.maximum(np.asarray(sol.torques, dtype=float), lo), up)
            r, residual = F - C.T @ tau, None
        if contact is not None:
            tau = into_circles(tau, contact)
            r, residual = F - C.T @ tau, None
        elif tau is not sol.torques:  # the polish moved the answer: never above the raw answer's criterion
            tau, r, residual = _not_above_raw(crit, C, F, lo, up, sol.torques, tau, r, residual)
        status = "optimal"
    elif sol.status == "time_limit":
        raise TimeLimitReached(name, sol.message or "time limit reached")
    else:
        raise BackendFailure(name, sol.message or sol.status)
    # every branch returns torques within the limits (polish and the saturation step clip): never outside
    if residual is None:
        residual = float(np.abs(r).max()) if r.size else 0.0
    # the tolerance is at least its wrench-relative part: only a residual above that needs the capacity term
    if status == "optimal" and residual > WRENCH_RTOL * problem.wrench_magnitude + WRENCH_FLOOR:
        tol = wrench_tolerance(C, F, lo, up)
        if residual > tol:
            raise BackendFailure(name, f"returned torques that miss the wrench by {residual:.3g} (tolerance "
                                 f"{tol:.3g})")
    # H(tau) on the joints left free; only a barrier criterion can be infinite at torques within the limits (on
    # a limit): an "optimal" answer there is refused
    objective = _objective(crit, tau)
    if crit.barrier and status == "optimal" and not np.isfinite(objective):
        raise BackendFailure(name, f"returned torques where the {crit.name} criterion is not finite")
    # the optimality measure is computed on first access (AllocationResult.optimality): a control loop that
    # does not read it does not pay for the gradient and the multiplier fit
    optimality = partial(kkt_residual, crit, C, lo, up, tau) if status == "optimal" else None
    sub_crit, sub_C, sub_lo, sub_up = crit, C, lo, up
    fixed_joints: tuple = ()
    if contact is not None and optimality is not None:
        optimality = partial(_circle_kkt, crit, C, lo, up, tau, contact)
    if full is not None:  # put the fixed joints back
        problem, fixed, tau_x = full
        whole = np.empty(problem.m)
        whole[~fixed], whole[fixed] = tau, tau_x
        tau = whole
        r = problem.wrench - problem.C.T @ tau
        residual = float(np.abs(r).max())
        if unallocated is not None:
            unallocated = r
        fixed_joints = tuple(int(j) for j in np.flatnonzero(fixed))
        lo, up, crit = problem.lower, problem.upper, problem.criterion
    # the certificate (allocator/certificate.py), on the whole problem: the limits of every joint exactly and
    # the wrench (above); the bound on H(tau) - H* of the free joints' part (a fixed joint has no room to move)
    gap = float("nan")
    certified_ok = False
    message = sol.message
    if status == "optimal":
        inside = bool((tau >= lo).all() and (tau <= up).all())
        sub_tau = tau if full is None else tau[~full[1]]
        if inside and contact is None:
            certified_ok, gap = certified(sub_crit, sub_C, sub_lo, sub_up, sub_tau, r, objective)
        elif inside and contact is not None:  # the circles (or the backend's polygons): contact_certificate.py
            certified_ok, gap = certified_under_contact(sub_crit, sub_C, sub_lo, sub_up, sub_tau, r, contact,
                                                        objective)
        if not certified_ok:
            message = (message + "; " if message else "") + (
                f"not certified optimal: the bound on H - H* is {gap:.3g} (tolerance "
                f"{certificate_tolerance(objective):.3g})" if inside else "torques outside the limits")
    power = crit.exact_power(tau) if problem.velocity_known else None
    traction_fields: dict = {}
    whole_contact = problem.contact
    if whole_contact is not None:
        traction_fields = dict(traction_model=traction, normal_forces=whole_contact.normal_forces,
                               lifted_wheels=whole_contact.lifted,
                               contact_utilisation=whole_contact.wheel_utilisation(tau),
                               polygon_sides=problem.options.polygon_sides if traction == "polygon" else None)
    if sol.status == "max_iterations":
        message = (message + "; " if message else "") + "iteration cap reached"
    # a looser options.tolerance than the default asks for a looser answer: the certificate is reported, and
    # only decides `converged` (and the recovery) at the default tolerance or a tighter one
    strict = problem.options.tolerance <= DEFAULT_TOLERANCE
    converged = sol.status != "max_iterations" and (status != "optimal" or certified_ok or not strict)
    return AllocationResult(
        torques=tau, status=status, criterion=crit.name, backend=name, iterations=sol.iterations,
        wrench_residual=residual, solve_time_ms=elapsed_ms, unallocated_wrench=unallocated, message=message,
        converged=converged, certified=certified_ok, optimality_gap=gap, optimality_measure=optimality,
        lower=lo, upper=up,
        fixed_joints=fixed_joints, lost_directions=lost, objective_measure=objective, power_measure=power,
        **traction_fields)


def _not_above_raw(crit: Criterion, C: np.ndarray, F: np.ndarray, lo: np.ndarray, up: np.ndarray, raw: np.ndarray,
                   tau: np.ndarray, r: np.ndarray,
                   residual: float | None) -> tuple[np.ndarray, np.ndarray, float | None]:
    """The polished torques, or the backend's raw answer (clipped into the box) where that one meets the wrench
    within its tolerance and the polish raised the criterion above it by more than the certificate's tolerance
    (on nearly rank-deficient statics the polish's minimum-norm correction of a 1e-9 residual moves the torques
    along the weak direction: 9.4 times the optimum's energy, issue 26)."""
    clipped = np.minimum(np.maximum(np.asarray(raw, dtype=float), lo), up)
    r_raw = F - C.T @ clipped
    res_raw = float(np.abs(r_raw).max())
    if res_raw > wrench_tolerance(C, F, lo, up):
        return tau, r, residual
    h_raw = _objective(crit, clipped)
    if _objective(crit, tau) > h_raw + certificate_tolerance(h_raw):
        return clipped, r_raw, res_raw
    return tau, r, residual


def _objective(crit: Criterion, tau: np.ndarray) -> float:
    """H(tau) of a result."""
    return float(crit.values(tau).sum())


def _circle_kkt(crit: Criterion, C: np.ndarray, lo: np.ndarray, up: np.ndarray, tau: np.ndarray,
                contact: Contact) -> float:
    """kkt_residual with the normals of the circles (or polygon facets) that are active at tau
    (contact_certificate.active_normals, the certificate's own) added to C's columns: the gradient may also lean
    on an active circle (the multipliers' signs are not checked for the circles' columns)."""
    normals = active_normals(tau, contact)
    if not normals:
        return kkt_residual(crit, C, lo, up, tau)
    return kkt_residual(crit, np.hstack([C, np.column_stack(normals)]), lo, up, tau)


def saturate(backend: Backend, name: str, problem: AllocationProblem, sol: Solution,
             deadline: float | None = None) -> tuple[Solution, tuple | None]:
    """After a backend found no torques meeting the wrench: what the result is (docs/spec.md sections 4 and 8).

    The reachable target is computed independently of the backend and certified: the closest wrench (a
    bounded least squares, options.wrench_weights) or, with options.saturation = "preserve_direction", alpha F
    for the largest reachable alpha (an LP). If the target is the wrench itself, the backend was wrong (or, for
    a barrier criterion, the wrench is met only on the boundary of the limits): it is asked once more, started
    from the certified point, and fails honestly if it still finds nothing. Otherwise the backend allocates the
    reached wrench at least criterion cost (its answer is kept where it meets the target), so the saturated
    torques are also the energy-optimal way of producing what can be produced.

    Returns (solution, None) when the wrench is met after all, else (solution, (tau, lost directions))."""
    C, F, lo, up = problem.C, problem.wrench, problem.lower, problem.upper
    tol = wrench_tolerance(C, F, lo, up)
    opts = problem.options
    contact = problem.contact  # the circles (or the polygons) the backend solved with, if any
    if opts.saturation == "preserve_direction":
        alpha, tau_t = reachable_scale(C, F, lo, up, contact=contact)
        target = alpha * F
    else:
        tau_t, missed = closest_wrench(C, F, lo, up, opts.wrench_weights, contact=contact)
        target = F - missed
    lost = lost_directions(C)
    if float(np.abs(F - target).max()) <= tol:
        crit = problem.criterion
        if crit.barrier:
            _, margin = strictly_feasible_point(C, F, lo, up)
            if margin <= 1e-9 * (1.0 + float(np.min(up - lo))):  # met only on the boundary: no interior
                return sol, (tau_t, lost if len(lost) else None)
        left = _left(deadline)
        if left == 0.0:
            raise TimeLimitReached(name, "time limit reached: the backend found no torques meeting a wrench that "
                                   "is reachable, and no time is left to ask it again")
        retry = backend.solve(_with_time(_replace(problem, warm_start=tau_t), left))
        if retry.status in ("optimal", "max_iterations"):
            return retry, None
        # F is within the wrench tolerance of the certified target, but not strictly inside the reach (a wrench
        # at the edge of the reachable set): allocate the target itself, which is reachable (issue 26: every
        # backend raised "found no torques ... but the wrench is reachable" there)
        left = _left(deadline)
        if not np.array_equal(target, F) and left != 0.0:
            inner = backend.solve(_with_time(_replace(problem, wrench=target, warm_start=tau_t), left))
            if inner.status in ("optimal", "max_iterations"):
                return inner, None
        # the certified point itself: within the limits and on the wrench within tolerance; the certificate
        # (finish) says whether it is optimal
        return Solution(tau_t, "max_iterations", retry.iterations,
                        message=f"found no torques meeting the wrench ({sol.message or sol.status}), which is "
                        f"reachable: the certified closest point"), None
    left = _left(deadline)
    if left == 0.0:  # no time for the least-cost allocation of the reached wrench: the certified point stands
        return sol, (tau_t, lost if len(lost) else None)
    second = backend.solve(_with_time(_replace(problem, wrench=target, warm_start=tau_t), left))
    if second.status in ("optimal", "max_iterations") and second.torques is not None \
            and np.shape(second.torques) == lo.shape and np.isfinite(second.torques).all():
        tau2 = np.minimum(np.maximum(np.asarray(second.torques, dtype=float), lo), up)
        if contact is not None:
            tau2 = into_circles(tau2, contact)
        if float(np.abs(C.T @ tau2 - target).max()) <= tol:
            tau_t = tau2
    return sol, (tau_t, lost if len(lost) else None)


def _left(deadline: float | None) -> float | None:
    """Seconds left before a perf_counter() deadline (None: no limit), 0 when it has passed."""
    return None if deadline is None else max(deadline - time.perf_counter(), 0.0)


def _with_time(problem: AllocationProblem, left: float | None) -> AllocationProblem:
    if left is None:
        return problem
    return _replace(problem, options=_replace(problem.options, time_limit=max(left, 1e-9)))


def _replace(obj: _T, **changes: object) -> _T:
    return dataclasses.replace(obj, **changes)  # type: ignore[type-var]


# the methods asked, in turn, when a backend fails or its answer fails the certificate: an interior-point
# method (conic, no shared code with the QP layouts but the problem), the null-space Newton method, ADMM
FALLBACKS = ("clarabel", "newton", "osqp")


def _same_traction(result: AllocationResult | None, answer: AllocationResult) -> bool:
    """Whether a fallback's answer solved the friction circles as exactly as the original backend: a polygon
    answer (certified on its polygons, or saturated at the polygons' reach) does not stand in for an exact one."""
    polygon = answer.traction_model == "polygon"
    return not polygon or (result is not None and result.traction_model == "polygon")


def _rank(result: AllocationResult | None, answer: AllocationResult) -> tuple[int, float]:
    """The order of the uncertified answers recovered() may fall back on: optimal answers of the original's own
    traction by their objective, then the others (a polygon's answer under circles, conservative: a saturated
    answer misses the wrench, and its objective is not comparable with an optimal one's; circle seed 633, at the
    edge of the circles' reach, came back osqp's polygon saturation where clarabel's optimal answer stood)."""
    same = answer.status == "optimal" and (answer is result or _same_traction(result, answer))
    return (0 if same else 1, answer.objective)


def recovered(name: str, problem: AllocationProblem, t0: float, run_one: Callable[..., AllocationResult],
              result: AllocationResult | None, failure: BackendFailure | None) -> AllocationResult:
    """After backend `name` failed (failure) or returned an uncertified "optimal" (result): the first fallback
    whose answer is certified (or saturated), labelled with `name` and a message saying who answered; else the
    best uncertified answer, converged = False; else the original failure is raised again, as TimeLimitReached
    when options.time_limit ran out before the fallbacks could answer (the caller's limit decided, not the
    backend's failure alone)."""
    from .backends import backend_spec, check_supports  # the registry: backends are loaded by name

    deadline = None if problem.options.time_limit is None else t0 + problem.options.time_limit
    crit = problem.criterion
    why = f"{name} failed ({failure})" if failure is not None else f"{name}'s answer was {result.message}" \
        if result is not None else name
    best = result
    out_of_time = False
    for fb in FALLBACKS:
        if fb == name:
            continue
        left = _left(deadline)
        if left == 0.0:
            out_of_time = True
            break
        try:
            spec = backend_spec(fb)
            check_supports(spec, crit.name, crit.delta)
            if not spec.installed:
                continue
            answer = run_one(spec.create(), fb, _with_time(problem, left))
        except (BackendFailure, AllocationInputError):
            continue
        if (answer.status == "saturated" or answer.certified) and _same_traction(result, answer):
            note = f"{why}; answered by {fb}" + (" (certified)" if answer.certified else "")
            return _replace(answer, backend=name, message=note, solve_time_ms=(time.perf_counter() - t0) * 1e3)
        if best is None or _rank(result, answer) < _rank(result, best):
            best = answer
    if best is None:
        assert failure is not None
        if out_of_time and not isinstance(failure, TimeLimitReached):
            raise TimeLimitReached(name, f"{failure.message}; options.time_limit ({problem.options.time_limit:g} s) "
                                   "ran out before a fallback could answer") from failure
        raise failure
    note = f"{why}; no fallback ({', '.join(f for f in FALLBACKS if f != name)}) certified an answer"
    return _replace(best, backend=name, converged=False, message=note,
                    solve_time_ms=(time.perf_counter() - t0) * 1e3)
