"""The fuzz against the outside reference (issue 26): every backend's result on the corpora of
studies/fuzz_classes.py (the classes that broke) and studies/fuzz_targeted.py (the issue's two reports)
compared with studies/reference.py, per backend and class. The command is `pcw-allocator fuzz-reference`
(studies/fuzz_reference_cli.py: resumable JSON lines, the report, --update-docs).

A result counts as
- a **false optimal**: status "optimal", converged, and H(tau) (the reference's own evaluation) above the
  reference's optimum by more than OBJECTIVE_RTOL |H*| + OBJECTIVE_ATOL plus the reference's resolution
  (studies/reference.py: |lam|^T (|r| + rho), what the rounding of its own wrench residual is worth; ~1e-12
  of H but on nearly rank-deficient statics), or "optimal" where the reference finds the wrench out of reach;
- **polygon above** (informational): under circle traction, a backend that takes the circles as their inscribed
  polygon (daqp, osqp, the qpsolvers backends) above the circles' optimum: the polygon's optimum, as documented;
- **at the tolerance** (informational): "optimal" where the reference finds the wrench out of reach, but by less
  than the library's stated wrench tolerance, and the answer meets it within that;
- a **false saturated**: "saturated" where the reference meets the wrench (informational: a barrier
  criterion saturates a wrench met only on the boundary);
- **misses the wrench**: "optimal" torques whose max |C^T tau - F| is above the library's stated wrench tolerance;
- **out of limits**: any torque outside [lower, upper] (failed joints: exactly 0), or under circle traction a
  contact force beyond its friction circle by more than CIRCLE_ATOL;
- a **failure**: BackendFailure (TimeLimitReached included) on a case the reference decides; an **escaped**
  exception: anything outside the library's error tree.

Lines are keyed by (corpus, seed); a line without "corpus" is of the class corpus ("classes").
"""

from __future__ import annotations

import json
import time
import warnings
from collections import defaultdict

import numpy as np

from . import reference as R
from .fuzz_circle import CIRCLE_CLASSES, make_circle_case
from .fuzz_classes import CLASSES, Case, make_case
from .fuzz_targeted import TARGETED, barrier_nearly_failed_case, failed_220_case

OBJECTIVE_RTOL = 1e-6  # the certificate's tolerance (docs/solvers.md): H(tau) - H* <= 1e-6 |H*| + 1e-9
OBJECTIVE_ATOL = 1e-9
CIRCLE_ATOL = 1e-9  # N: a contact force beyond mu N_i by more is out of its limits
DEFAULT_BACKENDS = "osqp,clarabel,daqp,newton,gpm,qpsolvers:piqp"
# corpus name -> case maker (seed -> Case); the classes' rows first, then the targeted corpora's
CORPORA = {"classes": make_case, "failed_220": failed_220_case, "barrier_nearly_failed": barrier_nearly_failed_case,
           "circle": make_circle_case}
KINDS = CLASSES + TARGETED + CIRCLE_CLASSES


def case_of(corpus: str, seed: int) -> Case:
    return CORPORA[corpus](seed)


def key_of(line: dict) -> tuple[str, int]:
    """A line's case: (corpus, seed)."""
    return line.get("corpus", "classes"), int(line["seed"])


def step_of(case: Case) -> R.Step:
    """The reference's data for a case: C and the energy coefficients from the robot, the limits with the
    failed joints at 0; under circle traction also each wheel's circle (mu N_i with the step's loads), and the
    limits within the circles' box |tau_j| <= mu N_i lever_j (the limits the barrier criteria are taken on)."""
    from allocator import load_robot

    robot = load_robot(case.robot)
    lo, up = np.array(case.lower), np.array(case.upper)
    lo[case.failed_joints] = up[case.failed_joints] = 0.0
    circles: tuple = ()
    traction = case.robot.get("traction") or {}
    if traction.get("model") == "circle":
        N = np.asarray(robot.normal_forces(None, case.wrench, case.steering)[0], dtype=float)
        wheels = case.robot["wheels"]
        reach = traction["mu"] * np.repeat(N, 2) * np.ravel([[w["radius"], w["offset"]] for w in wheels])
        lo, up = np.maximum(lo, -reach), np.minimum(up, reach)
        circles = tuple((2 * i, 2 * i + 1, w["radius"], w["offset"], traction["mu"] * N[i])
                        for i, w in enumerate(wheels))
    return R.Step(robot.constraint_matrix(case.steering), np.array(case.wrench), lo, up,
                  np.array(case.joint_velocity), np.asarray(robot.kappa_a, float), np.asarray(robot.kappa_b, float),
                  case.criterion, case.delta, circles)


def reference_line(case: Case, corpus: str = "classes") -> dict:
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = R.solve(step_of(case))
    return {"corpus": corpus, "seed": case.seed, "kind": case.kind, "criterion": case.criterion, "delta": case.delta,
            "reachable": ref.reachable, "objective": ref.objective, "miss": ref.miss, "solvers": ref.solvers,
            "resolution": ref.resolution,
            "torques": None if ref.torques is None else ref.torques.tolist(), "seconds": time.perf_counter() - t0}


def run_line(case: Case, backend: str, time_limit: float | None = None, corpus: str = "classes") -> dict:
    """One allocation of a case on a backend, through the public one-shot call (allocate), with the outcome's
    class: optimal / saturated / unsupported / input_error / failure / time_limit / escaped."""
    from allocator import AllocationInputError, BackendFailure, TimeLimitReached, allocate
    from allocator.errors import UnsupportedCriterionError

    out: dict = {"corpus": corpus, "seed": case.seed, "backend": backend}
    t0 = time.perf_counter()
    try:
        r = allocate(case.robot, case.steering, case.wrench, case.joint_velocity, criterion=case.criterion,
                     backend=backend, limits=(case.lower, case.upper), failed_joints=case.failed_joints or None,
                     delta=case.delta, time_limit=time_limit)
    except UnsupportedCriterionError as e:
        return {**out, "outcome": "unsupported", "detail": str(e)[:200]}
    except AllocationInputError as e:
        return {**out, "outcome": "input_error", "detail": str(e)[:300]}
    except TimeLimitReached as e:
        return {**out, "outcome": "time_limit", "detail": str(e)[:300], "seconds": time.perf_counter() - t0}
    except BackendFailure as e:
        return {**out, "outcome": "failure", "detail": str(e)[:300], "seconds": time.perf_counter() - t0}
    except Exception as e:  # noqa: BLE001 - the fuzz counts what escapes the error tree
        return {**out, "outcome": "escaped", "detail": f"{type(e).__name__}: {e}"[:300]}
    return {**out, "outcome": r.status, "converged": bool(r.converged), "torques": r.torques.tolist(),
            "message": (r.message or "")[:200], "seconds": time.perf_counter() - t0}


def read_lines(paths: list) -> list[dict]:
    """Every JSON line of the files (a last line cut by an interrupted run is skipped)."""
    out = []
    for p in paths:
        with open(p) as f:
            for text in f:
                try:
                    out.append(json.loads(text))
                except json.JSONDecodeError:
                    continue
    return out


def judge(case: Case, step: R.Step, ref: dict, line: dict) -> list[str]:
    """The verdicts of one result against the reference (module docstring); [] when it passes."""
    kind = line["outcome"]
    if kind in ("unsupported", "input_error"):
        return [kind]
    if kind == "escaped":
        return ["escaped"]
    decided = ref["reachable"] is not None
    if kind in ("failure", "time_limit"):
        return [kind + ("_on_decided" if decided else "_undecided")]
    tau = np.array(line["torques"])
    verdicts = []
    if np.any(tau < step.lower) or np.any(tau > step.upper) or R.circle_excess(step, tau) > CIRCLE_ATOL:
        verdicts.append("out_of_limits")
    if kind == "optimal":
        if _wrench_miss(step, tau) > _wrench_tolerance(step):
            verdicts.append("misses_wrench")
        if not line.get("converged", True):
            verdicts.append("unconverged")
        elif ref["reachable"] is False:
            verdicts.append("at_tolerance" if _within_wrench_tolerance(step, ref, tau) else "false_optimal")
        elif ref["reachable"]:
            h, best = R.objective(step, tau), ref["objective"]
            if not (h <= best + OBJECTIVE_RTOL * abs(best) + OBJECTIVE_ATOL + ref.get("resolution", 0.0)):
                verdicts.append("polygon_above" if step.circles and _polygon(line["backend"]) else "false_optimal")
    elif kind == "saturated" and ref["reachable"]:  # a polygon reaches less than its circle: by design there
        verdicts.append("polygon_saturated" if step.circles and _polygon(line["backend"]) else "false_saturated")
    return verdicts


def _within_wrench_tolerance(step: R.Step, ref: dict, tau: np.ndarray) -> bool:
    """An "optimal" answer to a wrench the reference finds out of reach by less than the library's stated wrench
    tolerance (allocator.feasibility.wrench_tolerance, docs/solvers.md, a max-norm bound), the answer meeting it
    within that: both "optimal" and "saturated" are right there (the reference's own threshold is 1e-6 (1 + |F|)).
    The reference's miss is a 2-norm, so it is compared with sqrt(3) times the tolerance; the answer, within
    its limits (judged apart), is the witness that the max-norm miss is within the tolerance."""
    tol = _wrench_tolerance(step)
    return bool(ref.get("miss", np.inf) <= np.sqrt(3.0) * tol and _wrench_miss(step, tau) <= tol)


def _wrench_tolerance(step: R.Step) -> float:
    from allocator.feasibility import wrench_tolerance

    return wrench_tolerance(step.C, step.wrench, step.lower, step.upper)


def _wrench_miss(step: R.Step, tau: np.ndarray) -> float:
    """max |C^T tau - F| (the library's tolerance is a max-norm bound)."""
    return float(np.abs(step.C.T @ tau - step.wrench).max())


def _polygon(backend: str) -> bool:
    """Whether the backend takes friction circles as their inscribed polygon (BackendSpec.circle): its optimum
    is the polygon's, above the circles' by up to the polygon's approximation, by design (docs/traction.md)."""
    from allocator.backends import backend_spec

    return backend_spec(backend).circle == "polygon"


COLUMNS = ("allocations", "optimal", "saturated", "false_optimal", "unconverged", "false_saturated",
           "failure_on_decided", "time_limit_on_decided", "out_of_limits", "escaped", "polygon_above",
           "polygon_saturated", "at_tolerance", "misses_wrench")


def tally(cases: dict, refs: dict, lines: list[dict]) -> tuple[dict, list[dict]]:
    """Counts per (backend, class) and the list of bad results (with their seeds); refs and cases keyed by
    (corpus, seed)."""
    table: dict = defaultdict(lambda: defaultdict(int))
    bad = []
    steps: dict = {}
    for line in lines:
        key = key_of(line)
        if key not in refs:
            continue
        if key not in cases:
            cases[key] = case_of(*key)
        case = cases[key]
        if key not in steps:
            steps[key] = step_of(case)
        seed = key[1]
        verdicts = judge(case, steps[key], refs[key], line)
        if "unsupported" in verdicts or "input_error" in verdicts:
            continue
        row = table[(line["backend"], case.kind)]
        row["allocations"] += 1
        if line["outcome"] in ("optimal", "saturated"):
            row[line["outcome"]] += 1
        for v in verdicts:
            row[v] += 1
        if set(verdicts) - {"unconverged", "false_saturated", "polygon_above", "at_tolerance"}:
            bad.append({"corpus": key[0], "seed": seed, "kind": case.kind, "backend": line["backend"],
                        "criterion": case.criterion, "delta": case.delta, "verdicts": verdicts,
                        "detail": line.get("detail") or line.get("message", "")})
    return table, bad


def format_table(table: dict, title: str) -> str:
    lines = [f"**{title}**", "", "| backend | class | " + " | ".join(COLUMNS) + " |",
             "|---|---|" + "---:|" * len(COLUMNS)]
    for backend in sorted({b for b, _ in table}):
        total: dict = defaultdict(int)
        for kind in KINDS:
            row = table.get((backend, kind))
            if row is None:
                continue
            for c in COLUMNS:
                total[c] += row[c]
            lines.append(f"| {backend} | {kind} | " + " | ".join(str(row[c]) for c in COLUMNS) + " |")
        lines.append(f"| **{backend}** | **all** | " + " | ".join(f"**{total[c]}**" for c in COLUMNS) + " |")
    return "\n".join(lines)


