"""The agreement suite's runner (studies/agreement.py): every backend on every case and configuration
through the shared interface, every pair compared, every answer compared with the outside reference
(studies/reference.py)."""

from __future__ import annotations

import dataclasses
import importlib.util
import math
import time
from dataclasses import dataclass, field

import numpy as np

from . import reference as R
from .agreement_corpus import Case, corpus

TORQUE_TOL = 1e-4
OBJECTIVE_TOL = 1e-6
WRENCH_TOL = 1e-6

# (criterion, delta) configurations; delta None means "not applicable" (default options)
CONFIGS = (("energy", 0.01), ("energy", 0.0), ("min_norm", None), ("feasible_zone", None),
           ("energy_zone", 0.01), ("energy_zone", 0.0))
PAPER_CONFIG = ("paper", 0.01)
# backend variants run as their own column: name -> (backend, options). `gpm` is the paper's plain method,
# `gpm-scaled` the scaled gradient projection (issue 18); every other name is a backend at its defaults.
VARIANTS = {"gpm": ("gpm", {"preconditioner": "none"}), "gpm-scaled": ("gpm", {"preconditioner": "diagonal"})}
LOCAL = ("gpm", "gpm-scaled", "newton")  # the null-space methods (local on the non-convex paper criterion)


# --- backends ----------------------------------------------------------------------------------------
def available_backends(criterion: str, delta) -> list[str]:
    """Installed backends that solve the criterion at this smoothing (and whose module exists)."""
    from allocator.backends import backend_specs
    names = []
    for name, spec in backend_specs(include_missing=False).items():
        if not spec.installed or criterion not in spec.criteria:
            continue
        if importlib.util.find_spec(spec.module) is None:
            continue
        if delta == 0 and not spec.exact and criterion in ("energy", "energy_zone", "paper"):
            continue
        names.append(name)
        names.extend(v for v, (base, _) in VARIANTS.items() if base == name and v != name)
    return sorted(names)


@dataclass
class Outcome:
    status: str  # optimal | saturated | error
    torques: np.ndarray | None = None
    objective: float = math.nan
    unallocated: np.ndarray | None = None
    residual: float = math.nan
    within_limits: bool = True
    message: str = ""
    ms: float = math.nan
    converged: bool = True  # False: the backend stopped at its iteration cap and says so
    traction: str = "box"  # circle traction: "circle" (exact cones) or "polygon", as the result states
    polygon_sides: int | None = None
    contact_excess: float = -math.inf  # circle traction: max (||f_i|| - mu N_i) / (mu N_i) (<= 1e-9 required)
    step: R.Step | None = None  # the outside reference's data (box traction, the reference's criteria)


def reference_step(problem) -> R.Step | None:
    """The data the outside reference shares with the pipeline (C, F, the limits, the joint velocities, the
    energy coefficients, the criterion's name and delta), where the reference writes the criterion: box traction,
    the default weights (min_norm's 1, energy_zone's zone weight 1)."""
    crit = problem.criterion
    if problem.contact is not None or crit.name not in R.CRITERIA:
        return None
    if crit.info.quadratic and crit.weights is not None and not np.all(np.asarray(crit.weights) == 1.0):
        return None
    if crit.info.barrier and crit.info.energy and crit.barrier_weight != R.ZONE_WEIGHT:
        return None
    return R.Step(problem.C, problem.wrench, problem.lower, problem.upper, problem.joint_velocity,
                  np.asarray(crit.kappa_a, dtype=float), np.asarray(crit.kappa_b, dtype=float), crit.name,
                  float(crit.delta))


def run_case(solver, name, case: Case, criterion, delta, start=None, bound_scale=None) -> Outcome:
    from allocator.interface import build_problem, make_options, solve_with
    opts = dict(VARIANTS.get(name, (name, {}))[1])
    if delta is not None:
        opts["delta"] = delta
    if start is not None:
        opts["start"] = start
    try:
        problem = build_problem(case.robot, case.steering, case.wrench, case.joint_velocity, criterion,
                                options=make_options(**opts), failed_joints=case.failed_joints,
                                acceleration=case.acceleration)
        if bound_scale is not None:  # the circles shrunk to bound_scale of their radius (the polygon's bound)
            problem = dataclasses.replace(problem, contact=dataclasses.replace(
                problem.contact, bound=bound_scale * problem.contact.bound))
        t0 = time.perf_counter()
        r = solve_with(solver, name, problem)
        ms = (time.perf_counter() - t0) * 1e3
    except Exception as exc:  # noqa: BLE001 - recorded as a failure of this backend on this case
        return Outcome("error", message=f"{type(exc).__name__}: {exc}")
    lo, up = problem.lower, problem.upper
    inside = bool(np.all(r.torques >= lo - 1e-12) and np.all(r.torques <= up + 1e-12))
    out = Outcome(r.status, r.torques, r.objective, r.unallocated_wrench, r.wrench_residual, inside, r.message, ms,
                  r.converged, step=reference_step(problem))
    if r.normal_forces is not None:
        out.traction = r.traction_model
        out.polygon_sides = r.polygon_sides
        out.contact_excess = contact_excess(case.robot, r.torques, r.normal_forces,
                                            bound_scale if bound_scale is not None else 1.0)
    return out


def contact_excess(robot, tau, normal_forces, scale: float = 1.0) -> float:
    """max over wheels of (||f_i|| - mu N_i) / (mu N_i), relative; for a lifted wheel (N_i = 0) relative to the
    mean load mu M g / n (any force on it is an excess)."""
    f = np.linalg.norm(np.asarray(tau).reshape(-1, 2) / np.column_stack([robot.radius, robot.offset]), axis=1)
    cap = scale * robot.mu * np.asarray(normal_forces)
    ref = np.where(cap > 0, cap, scale * robot.mu * robot.total_mass * 9.81 / robot.n)
    return float(np.max((f - cap) / ref))


@dataclass
class PairStats:
    cases: int = 0
    both_optimal: int = 0
    both_saturated: int = 0
    max_dtau: float = 0.0
    max_dH: float = 0.0  # (|H_a - H_b| - what the two wrench residuals buy) / max(1, |H|)
    max_dwrench: float = 0.0
    worst: str = ""
    deviations: int = 0  # both answered, beyond the tolerances
    unconverged: int = 0  # beyond the tolerances, but one side stopped at its iteration cap and said so
    mismatches: int = 0  # one optimal, the other saturated
    errors: int = 0  # one of the two raised (BackendFailure: the solver failed on this case)
    failures: list = field(default_factory=list)


@dataclass
class Report:
    pairs: dict  # (criterion label, a, b) -> PairStats
    singles: dict  # (criterion label, backend) -> dict of counts, times and violations
    n_cases: int
    seconds: float
    informational: set = field(default_factory=set)  # criterion labels whose pairs are not pass/fail

    @property
    def ok(self) -> bool:
        for key, ps in self.pairs.items():
            if key[0] in self.informational:
                continue
            # a backend that stopped at its iteration cap and said so (converged = False) is reported apart:
            # it claims no optimum, so it is not a disagreement
            if ps.deviations or ps.mismatches or ps.errors:
                return False
        for key, s in self.singles.items():
            if key[0] in self.informational:
                continue
            if s["violations"] or s.get("above_reference"):
                return False
        return True


def config_label(criterion, delta):
    if delta is None:
        return criterion
    return f"{criterion} d={delta:g}"


def run_suite(cases=None, configs=CONFIGS, backends=None, include_paper=True, log=None,
              reference_every: int = 1) -> Report:
    """Every backend on every case and configuration, every pair compared, and every reference_every-th case
    (0: none) solved by the outside reference and every backend's answer compared with it (_against_reference)."""
    from allocator.backends import backend_spec
    t_start = time.perf_counter()
    cases = corpus() if cases is None else cases
    instances: dict = {}
    pairs: dict = {}
    singles: dict = {}
    informational = set()
    todo = [(c, d, None) for c, d in configs]
    if include_paper:
        todo.append((*PAPER_CONFIG, "pseudo_inverse"))
    for criterion, delta, start in todo:
        label = config_label(criterion, delta)
        if criterion == "paper":
            informational.add(label)
        names = available_backends(criterion, 0.01 if delta is None else delta)
        if backends is not None:
            names = [n for n in names if n in backends]
        if criterion == "paper":
            names = [n for n in names if n in LOCAL]
        if not names:
            continue
        results = {}
        for name in names:
            t0 = time.perf_counter()
            out = []
            for case in cases:
                key = (name, case.robot.m)
                if key not in instances:
                    instances[key] = backend_spec(VARIANTS.get(name, (name, {}))[0]).create()
                out.append(run_case(instances[key], name, case, criterion, delta, start))
            results[name] = out
            s = _single_stats(out, cases)
            s["seconds"] = time.perf_counter() - t0
            singles[(label, name)] = s
        if reference_every and criterion != "paper":
            _against_reference(results, cases, reference_every, {n: singles[(label, n)] for n in names})
        for name in names:
            s = singles[(label, name)]
            if log:
                log(f"{label:18s} {name:20s} {s['optimal']:4d} optimal {s['saturated']:4d} saturated "
                    f"{s['errors']:3d} errors  median {s['median_ms']:.2f} ms  ({s['seconds']:.1f} s)")
        for i, a in enumerate(names):
            for b in names[i + 1:]:
                pairs[(label, a, b)] = _compare(results[a], results[b], cases)
    return Report(pairs, singles, len(cases), time.perf_counter() - t_start, informational)


REFERENCE_RTOL = 1e-6  # the certificate's tolerance: H(tau) <= H_ref + 1e-6 |H_ref| + 1e-9 + its resolution
REFERENCE_ATOL = 1e-9


def _against_reference(results: dict, cases: list, every: int, singles: dict) -> None:
    """Every backend's answers against the outside reference on every `every`-th case: an "optimal", converged
    answer above the reference's optimum by more than the tolerance plus the reference's resolution is counted in
    `above_reference` (a failure of the suite), and "optimal" where the reference finds the wrench beyond reach
    too; the largest (H - H_ref) / max(1, |H_ref|) is reported."""
    import warnings

    for s in singles.values():
        s.update(reference_cases=0, above_reference=[], max_above_reference=-math.inf)
    for i in range(0, len(cases), every):
        step = next((out[i].step for out in results.values() if out[i].step is not None), None)
        if step is None:
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            ref = R.solve(step)
        if ref.reachable is None:
            continue
        for name, out in results.items():
            o, s = out[i], singles[name]
            s["reference_cases"] += 1
            if o.status != "optimal" or not o.converged:
                continue
            if not ref.reachable:
                s["above_reference"].append((cases[i].label, "optimal where the reference finds it beyond reach"))
                continue
            h = R.objective(step, o.torques)
            excess = h - ref.objective
            s["max_above_reference"] = max(s["max_above_reference"], excess / max(1.0, abs(ref.objective)))
            if excess > REFERENCE_RTOL * abs(ref.objective) + REFERENCE_ATOL + ref.resolution:
                s["above_reference"].append((cases[i].label, f"H {h:.9g} above the reference's {ref.objective:.9g}"))


def _residual_allowance(oa: Outcome, ob: Outcome) -> float:
    """What the two answers' wrench residuals can buy of the criterion: |lam|^T (|r_a| + |r_b|), lam = dH*/dF
    fitted by the reference's formulas (an answer may go below the optimum by using the wrench tolerance:
    daqp's feasible_zone answer at 0.999 of the reach, 5.7e-4 below on an H of 355, with a residual of 4e-7)."""
    step = oa.step
    if step is None:
        return 0.0
    lam = np.abs(R.multiplier(step, oa.torques))
    ra = np.abs(step.wrench - step.C.T @ oa.torques)
    rb = np.abs(step.wrench - step.C.T @ ob.torques)
    return float(lam @ (ra + rb))


def _single_stats(out, cases):
    ms = [o.ms for o in out if o.status != "error"]
    violations = []
    for o, c in zip(out, cases):
        if o.status == "error":
            continue
        if not o.within_limits:
            violations.append((c.label, "torques outside the limits"))
        if o.status == "optimal" and o.residual > WRENCH_TOL * (1 + float(np.max(np.abs(c.wrench)))):
            violations.append((c.label, f"C^T tau - F = {o.residual:.2e}"))
    errors = [(c.label, o.message) for o, c in zip(out, cases) if o.status == "error"]
    return {"optimal": sum(o.status == "optimal" for o in out), "saturated": sum(o.status == "saturated" for o in out),
            "errors": len(errors), "error_examples": errors[:3], "violations": violations,
            "median_ms": float(np.median(ms)) if ms else math.nan,
            "p99_ms": float(np.percentile(ms, 99)) if ms else math.nan}


def _compare(ra, rb, cases) -> PairStats:
    ps = PairStats()
    for oa, ob, c in zip(ra, rb, cases):
        ps.cases += 1
        if oa.status == "error" or ob.status == "error":
            ps.errors += 1
            ps.failures.append((c.label, f"error: {oa.message or ob.message}"))
            continue
        if oa.status != ob.status:
            ps.mismatches += 1
            ps.failures.append((c.label, f"status {oa.status} vs {ob.status}"))
            continue
        if oa.status == "optimal":
            ps.both_optimal += 1
            dtau = float(np.max(np.abs(oa.torques - ob.torques)))
            dH = max(abs(oa.objective - ob.objective) - _residual_allowance(oa, ob), 0.0) / max(1.0,
                                                                                                abs(oa.objective))
            if (dtau > TORQUE_TOL or dH > OBJECTIVE_TOL) and not (oa.converged and ob.converged):
                # one side stopped at its iteration cap and says so: counted apart from a wrong answer
                # (and left out of the max deviations, which are those of the answers claimed optimal)
                ps.unconverged += 1
                ps.failures.append((c.label, f"unconverged (dtau {dtau:.2e}): "
                                             f"{oa.message if not oa.converged else ob.message}"))
                continue
            if dtau > ps.max_dtau:
                ps.max_dtau, ps.worst = dtau, c.label
            ps.max_dH = max(ps.max_dH, dH)
            if dtau > TORQUE_TOL or dH > OBJECTIVE_TOL:
                ps.deviations += 1
                ps.failures.append((c.label, f"dtau {dtau:.2e} dH {dH:.2e}"))
        else:
            ps.both_saturated += 1
            dw = float(np.max(np.abs(oa.unallocated - ob.unallocated)))
            ps.max_dwrench = max(ps.max_dwrench, dw)
            if dw > WRENCH_TOL * (1 + float(np.max(np.abs(c.wrench)))):
                ps.deviations += 1
                ps.failures.append((c.label, f"unallocated wrench differs by {dw:.2e}"))
    return ps
