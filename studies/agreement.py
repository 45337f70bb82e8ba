"""The solver-agreement suite (`pcw-allocator agree`): every backend against every other on a fixed corpus.

Corpus (fixed seeds, see `corpus()`): the paper robot along the paper trajectory (every 10th step as
computed, and every 20th step with the wrench scaled up 50x and 150x, towards and beyond the limits), and
random robots with n = 2..8 PCWs at random positions, radii, offsets and steering angles, traction or random
asymmetric explicit limits, joint velocities of mixed signs (C times a random twist, plus independent noise),
and wrenches along random directions at fractions of the largest feasible wrench in that direction (an LP):
1e-4, 1e-2, 0.3, 0.7, 0.95 (near the limits), 0.999 and beyond (1.05, 2).

Runner: for every strictly convex criterion (energy and energy_zone at the default delta and at delta = 0,
min_norm, feasible_zone) and every installed backend that solves it, each case goes through the shared
interface (build_problem + solve_with, the body of allocate(); backend instances are shared across robots of
the same size, their caches being keyed by structure). Checks, for every pair of backends on every case:

- both optimal: max |tau_a - tau_b| <= 1e-4 N m and |H_a - H_b| <= 1e-6 max(1, |H|);
- both saturated: the unallocated wrenches agree to 1e-6 (1 + |F|) (the saturated tau is not unique);
- a status mismatch (one optimal, the other saturated or failed) is a failure;
and for every result: C^T tau = F to 1e-6 (1 + |F|) when optimal, l <= tau <= u always.

The torques are unique wherever the criterion is strictly convex on the feasible set: energy is (kappa_b > 0,
also at delta = 0), min_norm (weights > 0) and the barriers (1/g strictly convex) are; only saturated
results are not, hence the unallocated wrench there.

`gpm` runs as the paper's plain method (options.preconditioner = "none") and again as `gpm-scaled` (the scaled
gradient projection, preconditioner "diagonal"): VARIANTS.

`paper` (non-convex) is run on the local backends (gpm, gpm-scaled, newton) that exist here, from the same start
(options.start = "pseudo_inverse"); their deviation is reported, and counted against the tolerance only as
information (local methods may legitimately reach different local minima).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import importlib.util
import math
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from studies import outputs

TORQUE_TOL = 1e-4
OBJECTIVE_TOL = 1e-6
WRENCH_TOL = 1e-6

# (criterion, delta) configurations; delta None means "not applicable" (default options)
CONFIGS = (("energy", 0.01), ("energy", 0.0), ("min_norm", None), ("feasible_zone", None),
           ("energy_zone", 0.01), ("energy_zone", 0.0))
PAPER_CONFIG = ("paper", 0.01)
FRACTIONS = (1e-4, 1e-2, 0.3, 0.7, 0.95, 0.999, 1.05, 2.0)
# backend variants run as their own column: name -> (backend, options). `gpm` is the paper's plain method,
# `gpm-scaled` the scaled gradient projection (issue 18); every other name is a backend at its defaults.
VARIANTS = {"gpm": ("gpm", {"preconditioner": "none"}), "gpm-scaled": ("gpm", {"preconditioner": "diagonal"})}
LOCAL = ("gpm", "gpm-scaled", "newton")  # the null-space methods (local on the non-convex paper criterion)


@dataclass
class Case:
    label: str
    robot: object  # allocator.robot.Robot
    steering: np.ndarray
    wrench: np.ndarray
    joint_velocity: np.ndarray
    failed_joints: tuple = ()  # motors that give no torque (docs/spec.md section 8)
    acceleration: np.ndarray | None = None  # circle traction's load transfer (None: the wrench's force / mass)


# --- corpus ------------------------------------------------------------------------------------------
def random_robot_description(rng: np.random.Generator, n: int) -> dict:
    """A random robot: n PCWs around a circle with jitter, random radii/offsets/masses, varied limits."""
    angles = np.sort(rng.uniform(0, 2 * np.pi, n)) + np.arange(n) * 1e-2
    size = rng.uniform(0.2, 0.6)
    wheels = []
    for k in range(n):
        rad = size * rng.uniform(0.5, 1.0)
        wheels.append({"x": float(rad * np.cos(angles[k]) + rng.uniform(-0.05, 0.05)),
                       "y": float(rad * np.sin(angles[k]) + rng.uniform(-0.05, 0.05)),
                       "radius": float(rng.uniform(0.03, 0.12)), "offset": float(rng.uniform(0.015, 0.09)),
                       "mass": float(rng.uniform(1, 6))})
    desc = {"name": f"random-{n}", "wheels": wheels,
            "platform": {"mass": float(rng.uniform(20, 80)), "inertia": float(rng.uniform(1, 5))}}
    if n == 2 or rng.uniform() < 0.5:
        # explicit, asymmetric limits containing zero (two wheels cannot carry a static load: no traction rule)
        m = 2 * n
        upper = rng.uniform(1.0, 8.0, m)
        lower = -rng.uniform(1.0, 8.0, m)
        desc["limits"] = {"lower": lower.tolist(), "upper": upper.tolist()}
    return desc


def max_wrench_scale(C, direction, lower, upper) -> float:
    """The largest s with C^T tau = s d for some l <= tau <= u (an LP); 0 when none."""
    from scipy.optimize import linprog
    m = C.shape[0]
    cost = np.zeros(m + 1)
    cost[-1] = -1.0
    A_eq = np.hstack([C.T, -direction[:, None]])
    bounds = [(lo, up) for lo, up in zip(lower, upper)] + [(0, None)]
    res = linprog(cost, A_eq=A_eq, b_eq=np.zeros(3), bounds=bounds, method="highs")
    return float(res.x[-1]) if res.status == 0 else 0.0


def corpus(seed: int = 20190101, n_random_robots: int = 42) -> list[Case]:
    """The fixed agreement corpus (>= 500 cases)."""
    from allocator.robot import RobotDescriptionError, build_robot, load_robot
    from allocator.trajectory import trajectory_states

    cases: list[Case] = []
    paper = load_robot("paper-4pcw")
    st = trajectory_states(paper)
    for k in range(0, len(st), 10):
        cases.append(Case(f"paper t={st.time[k]:.1f}", paper, st.steering[k], st.wrench[k], st.joint_velocity[k]))
    for k in range(5, len(st), 20):
        for scale in (50.0, 150.0):
            cases.append(Case(f"paper t={st.time[k]:.1f} x{scale:g}", paper, st.steering[k], scale * st.wrench[k],
                              st.joint_velocity[k]))
    rng = np.random.default_rng(seed)
    for i in range(n_random_robots):
        n = 2 + i % 7
        desc = random_robot_description(rng, n)
        try:
            robot = build_robot(desc)
        except RobotDescriptionError:  # a wheel carrying no static load: no traction limit, give limits
            m = 2 * n
            desc["limits"] = {"lower": (-rng.uniform(1.0, 8.0, m)).tolist(), "upper": rng.uniform(1.0, 8.0, m).tolist()}
            robot = build_robot(desc)
        for frac in FRACTIONS:
            phi = rng.uniform(-np.pi, np.pi, n)
            C = robot.constraint_matrix(phi)
            twist = rng.normal(0, [0.8, 0.8, 1.0])
            qd = C @ twist + rng.normal(0, 0.5, 2 * n) * (rng.uniform() < 0.5)
            # mixed signs guaranteed; a few exact zeros too
            if rng.uniform() < 0.2:
                qd[rng.integers(0, 2 * n)] = 0.0
            lower, upper = robot.torque_limits(qd)
            d = rng.normal(size=3)
            d /= np.linalg.norm(d)
            smax = max_wrench_scale(C, d, lower, upper)
            cases.append(Case(f"random#{i} n={n} frac={frac:g}", robot, phi, frac * smax * d, qd))
    cases += failed_motor_cases(np.random.default_rng(seed + 1))
    return cases


def transmission_corpus(seed: int = 20190103) -> list[Case]:
    """The transmission corpus (issue 30), run beside the main one (`pcw-allocator agree` reports it in its own
    section): the coupled (XR4000-style) and the differential caster robots (presets coupled-4pcw,
    differential-4pcw: motor torques through G, torque-speed limits), at the fractions of the largest wrench
    the motors reach in a random direction (C_m = G C and the motors' limits at the step's speeds), two states
    per fraction."""
    return transmission_cases(np.random.default_rng(seed))


def transmission_cases(rng: np.random.Generator) -> list[Case]:
    """transmission_corpus's cases from a generator."""
    from allocator.robot import load_robot

    cases = []
    for name in ("coupled-4pcw", "differential-4pcw"):
        robot = load_robot(name)
        for frac in FRACTIONS:
            for _ in range(2):
                phi = rng.uniform(-np.pi, np.pi, robot.n)
                C = robot.constraint_matrix(phi)
                qd = C @ rng.normal(0, [0.8, 0.8, 1.0])
                lower, upper = robot.torque_limits(qd)
                d = rng.normal(size=3)
                d /= np.linalg.norm(d)
                smax = max_wrench_scale(robot.transmission.motor_matrix(C), d, lower, upper)
                cases.append(Case(f"{name} frac={frac:g}", robot, phi, frac * smax * d, qd))
    return cases


def failed_motor_cases(rng: np.random.Generator) -> list[Case]:
    """Robots of 3, 4 (the paper's) and 6 casters with each single motor failed and with pairs of motors
    failed (six pairs per robot), at 0.5 of the largest wrench the remaining motors reach in a random
    direction, and at 1.5 of it (saturated; with rank-deficient statics where the pair takes a whole caster)."""
    from allocator.robot import build_robot, load_robot

    robots = [build_robot({**random_robot_description(rng, 3), "limits": {"lower": [-4.0] * 6, "upper": [4.0] * 6}}),
              load_robot("paper-4pcw"),
              build_robot({**random_robot_description(rng, 6), "limits": {"lower": [-4.0] * 12, "upper": [4.0] * 12}})]
    cases = []
    for robot in robots:
        m = robot.m
        failures = [(j,) for j in range(m)]
        pairs = [(int(a), int(b)) for a, b in (sorted(rng.choice(m, 2, replace=False)) for _ in range(5))]
        failures += sorted(set(pairs)) + [(0, 1)]  # (0, 1): a whole caster
        for failed in failures:
            phi = rng.uniform(-np.pi, np.pi, robot.n)
            C = robot.constraint_matrix(phi)
            qd = C @ rng.normal(0, [0.8, 0.8, 1.0])
            lower, upper = (np.array(v) for v in robot.torque_limits(qd))
            lower[list(failed)] = upper[list(failed)] = 0.0
            d = rng.normal(size=3)
            d /= np.linalg.norm(d)
            smax = max_wrench_scale(C, d, lower, upper)
            for frac in (0.5, 1.5):
                cases.append(Case(f"failed{list(failed)} n={robot.n} frac={frac:g}", robot, phi, frac * smax * d, qd,
                                  failed))
    return cases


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
                  r.converged)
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
    max_dH: float = 0.0  # |H_a - H_b| / max(1, |H|)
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
            if s["violations"]:
                return False
        return True


def config_label(criterion, delta):
    if delta is None:
        return criterion
    return f"{criterion} d={delta:g}"


def run(args_or_none=None, *, cases=None, configs=CONFIGS, backends=None, include_paper=True, log=None) -> Report:
    """Run the suite. With an argparse namespace (the CLI) prints and writes the report; returns the Report
    when called as a function (cases/configs/backends select a subset)."""
    if isinstance(args_or_none, argparse.Namespace):
        return _cli(args_or_none)
    return run_suite(cases=cases, configs=configs, backends=backends, include_paper=include_paper, log=log)


def run_suite(cases=None, configs=CONFIGS, backends=None, include_paper=True, log=None) -> Report:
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
            if log:
                log(f"{label:18s} {name:20s} {s['optimal']:4d} optimal {s['saturated']:4d} saturated "
                    f"{s['errors']:3d} errors  median {s['median_ms']:.2f} ms  ({s['seconds']:.1f} s)")
        for i, a in enumerate(names):
            for b in names[i + 1:]:
                pairs[(label, a, b)] = _compare(results[a], results[b], cases)
    return Report(pairs, singles, len(cases), time.perf_counter() - t_start, informational)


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
            dH = abs(oa.objective - ob.objective) / max(1.0, abs(oa.objective))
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


# --- friction circles (issue 15) -------------------------------------------------------------------------
CIRCLE_CONFIGS = (("energy", 0.01), ("energy", 0.0), ("min_norm", None))
CIRCLE_FRACTIONS = (0.01, 0.3, 0.7, 1.0, 2.0)  # of the box's reach in a random direction (an LP): the circles'
# reach is smaller, so 0.7 and 1.0 are near or beyond it and 2.0 always beyond
CONTACT_TOL = 1e-9  # relative: ||f_i|| <= (1 + 1e-9) mu N_i at every returned solution


def circle_description(desc: dict, mu: float, com_height: float) -> dict:
    d = dict(desc)
    d["traction"] = dict(d.get("traction") or {}, model="circle", mu=mu)
    d["platform"] = dict(d["platform"], com_height=com_height)
    d.pop("limits", None)
    return d


def _lifting_acceleration(robot, rng: np.random.Generator):
    """An acceleration (body frame) under which some wheel lifts off and the robot does not tip: along random
    directions, the largest magnitude <= mu g that does not tip, if a wheel is lifted there; None if none."""
    from allocator.traction import TippingError

    for _ in range(40):
        d = rng.normal(size=2)
        d /= np.linalg.norm(d)
        lo, hi = 0.0, robot.mu * 9.81
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            try:
                robot.normal_forces(np.append(mid * d, 0.0))
                lo = mid
            except TippingError:
                hi = mid
        acc = np.append(0.98 * lo * d, rng.normal(0, 1.0))
        if robot.normal_forces(acc)[1]:
            return acc
    return None


def circle_corpus(seed: int = 20190615) -> list[Case]:
    """The circle-traction corpus: the paper robot (mu 0.6) with its mass centre at 0 and 0.5 m, and random
    robots of 3, 5 and 6 PCWs (mu 0.5-0.9, com_height 0-0.25 m); per robot, states with no acceleration (the
    wrench's force over the mass), with a random acceleration, and with one that lifts a wheel off; wrenches
    at CIRCLE_FRACTIONS of the box's reach along random directions."""
    from allocator.presets import preset
    from allocator.robot import build_robot
    from allocator.traction import TippingError

    rng = np.random.default_rng(seed)
    paper = preset("paper-4pcw")
    robots = [("paper h=0", build_robot(circle_description(paper, 0.6, 0.0))),
              ("paper h=0.5", build_robot(circle_description(paper, 0.6, 0.5)))]
    for n, h in ((3, 0.2), (5, 0.25), (6, 0.0)):
        for _ in range(20):  # a random robot whose wheels carry load at rest
            desc = random_robot_description(rng, n)
            try:
                robot = build_robot(circle_description(desc, float(rng.uniform(0.5, 0.9)), h))
            except ValueError:
                continue
            if robot.normal_force.min() > 0.05 * robot.normal_force.mean():
                break
        robots.append((f"random n={n} h={h:g}", robot))
    cases: list[Case] = []
    for label, robot in robots:
        states = [("no acc", None), ("acc", None), ("lift", None)]
        for kind, _ in states:
            acc = None
            if kind == "acc":
                acc = np.append(rng.normal(0, 0.25 * robot.mu * 9.81, 2), rng.normal(0, 1.0))
                try:
                    robot.normal_forces(acc)
                except TippingError:
                    acc = 0.3 * acc
            elif kind == "lift":
                if robot.com_height == 0:
                    continue
                acc = _lifting_acceleration(robot, rng)
                if acc is None:
                    continue
            for frac in CIRCLE_FRACTIONS:
                phi = rng.uniform(-np.pi, np.pi, robot.n)
                C = robot.constraint_matrix(phi)
                qd = C @ rng.normal(0, [0.8, 0.8, 1.0])
                lower, upper = robot.torque_limits(qd)
                d = rng.normal(size=3)
                d /= np.linalg.norm(d)
                smax = max_wrench_scale(C, d, lower, upper)
                cases.append(Case(f"circle {label} {kind} frac={frac:g}", robot, phi, frac * smax * d, qd,
                                  acceleration=acc))
    return cases


def circle_backends(criterion: str, delta) -> dict[str, str]:
    """The installed backends (and variants) that solve this criterion under friction circles, from the
    registry's data: name -> "exact" (circle = cone or any other exact method) or "polygon"."""
    from allocator.backends import backend_specs

    specs = backend_specs(include_missing=False)
    out = {}
    for name in available_backends(criterion, delta):
        spec = specs.get(VARIANTS.get(name, (name, {}))[0])
        if spec is not None and spec.circle:
            out[name] = "polygon" if spec.circle == "polygon" else "exact"
    return out


@dataclass
class PolygonStats:
    """A polygon backend against the exact reference on the same cases: E_exact(mu) <= E_polygon <=
    E_exact(mu cos(pi/k)) (the k-gon holds the circle of radius cos(pi/k) mu N), and the statuses in that
    order (saturated under the circles => saturated under the polygon => ...)."""

    reference: str
    sides: int | None = None
    cases: int = 0
    both_optimal: int = 0
    max_gap: float = 0.0  # (H_polygon - H_exact) / max(1, |H_exact|)
    max_gap_bound: float = 0.0  # (H_exact(mu cos(pi/k)) - H_exact) / max(1, |H_exact|) where both optimal
    violations: int = 0
    failures: list = field(default_factory=list)


@dataclass
class CircleReport:
    pairs: dict  # (criterion label, a, b) -> PairStats, among the exact backends
    singles: dict  # (criterion label, backend) -> dict of counts, times and violations
    kinds: dict  # backend -> "exact" | "polygon"
    polygons: dict  # (criterion label, backend) -> PolygonStats
    n_cases: int
    seconds: float

    @property
    def ok(self) -> bool:
        return (all(not (ps.deviations or ps.mismatches or ps.errors) for ps in self.pairs.values())
                and all(not s["violations"] and not s["errors"] for s in self.singles.values())
                and all(not p.violations for p in self.polygons.values()))


def run_circle_suite(cases=None, configs=CIRCLE_CONFIGS, backends=None, log=None) -> CircleReport:
    """The circle corpus through every backend that solves circles: exact backends pairwise (the usual
    tolerances), polygon backends against the first exact one (clarabel if installed) within their bound,
    and every returned solution inside mu N_i (CONTACT_TOL) and its claim (exact / polygon) as the registry's."""
    from allocator.backends import backend_spec

    t_start = time.perf_counter()
    cases = circle_corpus() if cases is None else cases
    instances: dict = {}
    pairs, singles, polygons, kinds = {}, {}, {}, {}

    def solve_all(name, criterion, delta, bound_scale=None):
        out = []
        for case in cases:
            key = (name, case.robot.m)
            if key not in instances:
                instances[key] = backend_spec(VARIANTS.get(name, (name, {}))[0]).create()
            out.append(run_case(instances[key], name, case, criterion, delta, bound_scale=bound_scale))
        return out

    for criterion, delta in configs:
        label = config_label(criterion, delta)
        able = circle_backends(criterion, 0.01 if delta is None else delta)
        if backends is not None:
            able = {n: k for n, k in able.items() if n in backends}
        kinds.update(able)
        results = {}
        for name, kind in able.items():
            t0 = time.perf_counter()
            out = solve_all(name, criterion, delta)
            results[name] = out
            s = _single_stats(out, cases)
            expected = "polygon" if kind == "polygon" else "circle"
            for o, c in zip(out, cases):
                if o.status == "error":
                    continue
                if o.traction != expected:
                    s["violations"].append((c.label, f"result says traction {o.traction!r}, registry {kind!r}"))
                if o.contact_excess > CONTACT_TOL:
                    s["violations"].append((c.label, f"contact force beyond mu N by {o.contact_excess:.2e}"))
            s["max_contact_excess"] = max((o.contact_excess for o in out if o.status != "error"), default=-math.inf)
            s["seconds"] = time.perf_counter() - t0
            singles[(label, name)] = s
            if log:
                log(f"circle {label:14s} {name:20s} {s['optimal']:4d} optimal {s['saturated']:4d} saturated "
                    f"{s['errors']:3d} errors {len(s['violations'])} violations ({s['seconds']:.1f} s)")
        exact = sorted((n for n, k in able.items() if k == "exact"), key=lambda n: (n != "clarabel", n))
        for i, a in enumerate(exact):
            for b in exact[i + 1:]:
                pairs[(label, a, b)] = _compare(results[a], results[b], cases)
        if not exact:
            continue
        ref = exact[0]
        for name in (n for n, k in able.items() if k == "polygon"):
            polygons[(label, name)] = _polygon_stats(results[name], results[ref], cases, ref,
                                                     functools.partial(solve_all, ref, criterion, delta))
    return CircleReport(pairs, singles, kinds, polygons, len(cases), time.perf_counter() - t_start)


def _polygon_stats(poly, exact, cases, ref, solve_scaled) -> PolygonStats:
    ps = PolygonStats(ref)
    sides = {o.polygon_sides for o in poly if o.polygon_sides}
    if len(sides) != 1:
        ps.violations += 1
        ps.failures.append(("all", f"polygon sides reported: {sorted(sides)}"))
        return ps
    (k,) = sides
    ps.sides = k
    small = solve_scaled(math.cos(math.pi / k))  # the exact optimum in the circles of radius cos(pi/k) mu N
    for p, e, s, c in zip(poly, exact, small, cases):
        ps.cases += 1
        if "error" in (p.status, e.status, s.status):
            ps.violations += 1
            ps.failures.append((c.label, f"error: {p.message or e.message or s.message}"))
            continue
        wtol = WRENCH_TOL * (1 + float(np.max(np.abs(c.wrench))))
        bad = []
        if e.status == "saturated" and p.status != "saturated":
            bad.append("optimal in the polygon but saturated in the circles")
        if s.status == "optimal" and p.status != "optimal":
            bad.append(f"saturated in the polygon but optimal in the circles of radius cos(pi/{k})")
        if p.status == e.status == "optimal":
            ps.both_optimal += 1
            scale = max(1.0, abs(e.objective))
            gap = (p.objective - e.objective) / scale
            ps.max_gap = max(ps.max_gap, gap)
            if gap < -OBJECTIVE_TOL:
                bad.append(f"polygon below the exact optimum by {-gap:.2e}")
            if s.status == "optimal":
                ps.max_gap_bound = max(ps.max_gap_bound, (s.objective - e.objective) / scale)
                if p.objective > s.objective + OBJECTIVE_TOL * scale:
                    bad.append(f"polygon above the cos(pi/k) bound by {(p.objective - s.objective) / scale:.2e}")
        if p.status == "saturated":
            miss_p = float(np.linalg.norm(p.unallocated))
            if e.status == "saturated" and miss_p < float(np.linalg.norm(e.unallocated)) - wtol:
                bad.append("polygon misses less of the wrench than the circles")
            if s.status == "saturated" and miss_p > float(np.linalg.norm(s.unallocated)) + wtol:
                bad.append(f"polygon misses more of the wrench than the circles of radius cos(pi/{k})")
        if bad:
            ps.violations += 1
            ps.failures.append((c.label, "; ".join(bad)))
    return ps


def format_circle_report(rep: CircleReport) -> str:
    lines = [f"Friction circles (traction.model = \"circle\"): {rep.n_cases} cases, {rep.seconds:.0f} s; exact "
             f"backends pairwise to |dtau| <= {TORQUE_TOL:g} N m, |dH| <= {OBJECTIVE_TOL:g} max(1,|H|); polygon "
             f"backends between the exact optimum at mu and at mu cos(pi/k); every solution "
             f"||f_i|| <= (1 + {CONTACT_TOL:g}) mu N_i.", "",
             "| criterion | backend | solves circles | optimal | saturated | errors | violations | max (‖f‖ − μN)/μN "
             "| median ms |", "|---|---|---|---:|---:|---:|---:|---:|---:|"]
    for (label, name), s in rep.singles.items():
        lines.append(f"| {label} | {name} | {rep.kinds.get(name, '?')} | {s['optimal']} | {s['saturated']} | "
                     f"{s['errors']} | {len(s['violations'])} | {s['max_contact_excess']:.1e} | {s['median_ms']:.2f} |")
    if rep.pairs:
        lines += ["", "| criterion | exact pair | opt/sat | max dtau | max dH | max dwrench | beyond tol | status "
                      "mismatch | errors |", "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
        for (label, a, b), ps in rep.pairs.items():
            lines.append(f"| {label} | {a} / {b} | {ps.both_optimal}/{ps.both_saturated} | {ps.max_dtau:.1e} | "
                         f"{ps.max_dH:.1e} | {ps.max_dwrench:.1e} | {ps.deviations} | {ps.mismatches} | {ps.errors} |")
    if rep.polygons:
        lines += ["", "| criterion | polygon backend | reference | k | both optimal | max gap | max gap allowed "
                      "(exact at μ cos(π/k)) | violations |", "|---|---|---|---:|---:|---:|---:|---:|"]
        for (label, name), p in rep.polygons.items():
            lines.append(f"| {label} | {name} | {p.reference} | {p.sides} | {p.both_optimal} | {p.max_gap:.1e} | "
                         f"{p.max_gap_bound:.1e} | {p.violations} |")
    fails = [((k, a, b), f) for (k, a, b), ps in rep.pairs.items() for f in ps.failures[:1]]
    fails += [(k, v) for k, s in rep.singles.items() for v in s["violations"][:3]]
    fails += [(k, f) for k, p in rep.polygons.items() for f in p.failures[:3]]
    if fails:
        lines += ["", "Failures:"] + [f"- {' '.join(key)} on {case}: {msg}" for key, (case, msg) in fails[:60]]
    lines += ["", "Result (circles): " + ("all agree, every solution inside its circles." if rep.ok
                                          else "DISAGREEMENTS (see above).")]
    return "\n".join(lines)


# --- report ------------------------------------------------------------------------------------------
def format_report(rep: Report, full: bool = True) -> str:
    lines = [f"Solver agreement: {rep.n_cases} cases, {rep.seconds:.0f} s; tolerances |dtau| <= {TORQUE_TOL:g} N m, "
             f"|dH| <= {OBJECTIVE_TOL:g} max(1,|H|), unallocated wrench <= {WRENCH_TOL:g} (1+|F|).", ""]
    lines.append("Per backend (status counts, limit and wrench violations, per-call time in the suite):")
    lines.append("")
    lines.append("| criterion | backend | optimal | saturated | errors | violations | median ms | p99 ms |")
    lines.append("|---|---|---:|---:|---:|---:|---:|---:|")
    for (label, name), s in rep.singles.items():
        lines.append(f"| {label} | {name} | {s['optimal']} | {s['saturated']} | {s['errors']} | "
                     f"{len(s['violations'])} | {s['median_ms']:.2f} | {s['p99_ms']:.2f} |")
    lines.append("")
    lines.append("Pairs (criterion x backend pair): cases, both optimal / both saturated, max torque deviation "
                 "(N m), max objective deviation (relative to max(1,|H|)), max unallocated-wrench deviation, "
                 "failures, unconverged (beyond tolerance where one side stopped at its iteration cap and said so), "
                 "worst case:")
    lines.append("")
    lines.append("| criterion | pair | cases | opt/sat | max dtau | max dH | max dwrench | beyond tol "
                 "| status mismatch | errors | unconverged | worst case |")
    lines.append("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    for (label, a, b), ps in rep.pairs.items():
        if not full and not ps.failures and ps.max_dtau < 1e-6:
            continue
        note = " (local, info)" if label in rep.informational else ""
        lines.append(f"| {label}{note} | {a} / {b} | {ps.cases} | {ps.both_optimal}/{ps.both_saturated} | "
                     f"{ps.max_dtau:.1e} | {ps.max_dH:.1e} | {ps.max_dwrench:.1e} | {ps.deviations} | "
                     f"{ps.mismatches} | {ps.errors} | {ps.unconverged} | {ps.worst} |")
    fails = [(k, f) for k, ps in rep.pairs.items() for f in ps.failures[:1]]
    viol = [(k, v) for k, s in rep.singles.items() for v in s["violations"][:3]]
    errs = [(k, e) for k, s in rep.singles.items() for e in s["error_examples"]]
    if fails or viol or errs:
        lines.append("")
        lines.append("Failures (the first per pair, at most 60 pairs; then the first few per backend):")
        for (label, a, b), (case, msg) in fails[:60]:
            lines.append(f"- {label} {a}/{b} on {case}: {msg}")
        if len(fails) > 60:
            lines.append(f"- ... and {len(fails) - 60} more pairs with failures (see the table)")
        for (label, name), (case, msg) in viol:
            lines.append(f"- {label} {name} on {case}: {msg}")
        for (label, name), (case, msg) in errs:
            lines.append(f"- {label} {name} on {case}: error {msg[:200]}")
    lines.append("")
    local = set(LOCAL)

    def verdict(select):
        sel = {k: ps for k, ps in rep.pairs.items() if select(k)}
        dev = sum(ps.deviations for ps in sel.values())
        mis = sum(ps.mismatches for ps in sel.values())
        err = sum(ps.errors for ps in sel.values())
        unc = sum(ps.unconverged for ps in sel.values())
        worst = max((ps.max_dtau for ps in sel.values()), default=0.0)
        return f"{len(sel)} pairs, max |dtau| {worst:.1e} N m, {dev} beyond tolerance, {mis} status mismatches, " \
               f"{err} pair-cases with a failed solve, {unc} pair-cases unconverged (iteration cap)"

    lines.append("Summary: convex backends among themselves: " + verdict(
        lambda k: k[0] not in rep.informational and not ({k[1], k[2]} & local)) + ".")
    lines.append("Local backends (gpm, gpm-scaled, newton) against the rest on the convex criteria: " + verdict(
        lambda k: k[0] not in rep.informational and bool({k[1], k[2]} & local)) + ".")
    lines.append("paper (local backends, same start; informational): " + verdict(
        lambda k: k[0] in rep.informational) + ".")
    unconverged = sum(ps.unconverged for k, ps in rep.pairs.items() if k[0] not in rep.informational)
    if not rep.ok:
        verdict_line = "DISAGREEMENTS (see above)."
    elif unconverged:
        verdict_line = (f"every pair agrees wherever both converged; {unconverged} pair-cases where a backend "
                        "stopped at its iteration cap and said so (converged = False) are listed above.")
    else:
        verdict_line = "all pairs agree."
    lines.append("Result: " + verdict_line)
    return "\n".join(lines)


REPORT_BEGIN = "<!-- agreement-report:begin -->"
REPORT_END = "<!-- agreement-report:end -->"
CIRCLE_BEGIN = "<!-- circle-agreement-report:begin -->"
CIRCLE_END = "<!-- circle-agreement-report:end -->"


def write_into_docs(text: str, path="docs/solvers.md", begin=REPORT_BEGIN, end=REPORT_END):
    """Replace the report block of docs/solvers.md (between the markers) with text."""
    from .docblocks import write_block
    return write_block(path, begin, end, text)


# --- CLI ---------------------------------------------------------------------------------------------
def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--subset", type=int, default=1, help="use every Nth corpus case (default 1: all)")
    parser.add_argument("--backends", default=None, help="comma-separated backend names (default: all installed)")
    parser.add_argument("--no-paper", action="store_true", help="skip the local-backend comparison on 'paper'")
    parser.add_argument("--brief", action="store_true", help="only pairs with deviations >= 1e-6 or failures")
    g = parser.add_mutually_exclusive_group()
    g.add_argument("--no-circle", action="store_true", help="skip the friction-circle corpus")
    g.add_argument("--circle-only", action="store_true", help="only the friction-circle corpus")
    outputs.add_arguments(parser, "agree", "the agreement blocks of docs/solvers.md (full corpus, all backends)")


def _cli(args) -> int:
    backends = None if not args.backends else [b.strip() for b in args.backends.split(",")]
    outputs.refuse_partial(args, (f"--subset {args.subset}" if args.subset > 1 else None)
                           or ("--backends" if backends else None) or ("--no-paper" if args.no_paper else None))
    out = outputs.out_dir(args, "agree")
    docs = str(outputs.docs_path("solvers.md")) if outputs.updating_docs(args) else None
    log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    ok = True
    if not args.circle_only:
        cases = corpus()[:: max(args.subset, 1)]
        rep = run_suite(cases=cases, backends=backends, include_paper=not args.no_paper, log=log)
        text = format_report(rep, full=not args.brief)
        print(text)
        ok = rep.ok
        (out / "agreement.md").write_text(text + "\n")
        if docs and write_into_docs(text, docs):
            print(f"(report written into {docs})", file=sys.stderr)
    if not args.circle_only:  # the transmission corpus (issue 30): the same suite, its own report
        trep = run_suite(cases=transmission_corpus()[:: max(args.subset, 1)], backends=backends,
                         include_paper=not args.no_paper, log=log)
        text = "Transmission corpus (coupled-4pcw, differential-4pcw):\n\n" + format_report(trep, full=not args.brief)
        print(text)
        ok = ok and trep.ok
        (out / "transmission_agreement.md").write_text(text + "\n")
    if not args.no_circle:
        crep = run_circle_suite(cases=circle_corpus()[:: max(args.subset, 1)], backends=backends, log=log)
        text = format_circle_report(crep)
        print(text)
        ok = ok and crep.ok
        (out / "circle_agreement.md").write_text(text + "\n")
        if docs and write_into_docs(text, docs, CIRCLE_BEGIN, CIRCLE_END):
            print(f"(circle report written into {docs})", file=sys.stderr)
    return 0 if ok else 1
