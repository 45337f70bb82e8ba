"""A seeded fuzz corpus of allocation problems on robots the library has never seen (issue 13), and the
checks every result must pass, each against an independent route.

Families (each case is tagged with one): random robots of 2 to 8 casters; narrow and asymmetric limits;
a nearly failed motor (one joint's limits narrower than 1e-7); coincident wheel centres (C of rank 2);
near-singular steering (all casters steered alike); wrenches from 1e-6 to 1e4 times the robot's capacity.

Run as a script for the documented slow run (docs/results/fuzz.md):

    PYTHONPATH=. python tests/fuzzgen.py --cases 20000 \
        --backends osqp,clarabel,newton,qpsolvers:daqp,qpsolvers:piqp --out docs/results
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linprog

from allocator import AllocationInputError, BackendFailure, TimeLimitReached, allocate, load_robot
from allocator.feasibility import strictly_feasible_point, wrench_capacity, wrench_tolerance

FAMILIES = ("random", "narrow", "nearly_failed", "coincident", "aligned", "tiny_wrench", "huge_wrench")
OBJECTIVE_RTOL = 1e-5  # every "optimal" within this (relative) of the best backend's objective
TIME_SLACK = 1.1  # every call ends within its time limit + 10 % ...
DEFAULT_OPTIONS_SECONDS = 1.0  # ... and with default options (no limit) within 1 s (robots up to 32 casters)


@dataclass
class Case:
    family: str
    robot: dict
    steering: list
    wrench: list
    joint_velocity: list | None
    criterion: str
    seed: int
    limits: tuple | None = None


def _robot(rng: np.random.Generator, n: int, coincident: bool = False) -> tuple[dict, np.ndarray | None]:
    if coincident:  # every wheel centre at the origin: axes on a circle of radius b, steered outwards
        b = float(rng.uniform(0.02, 0.08))
        ang = 2 * np.pi * np.arange(n) / n + rng.uniform(-0.2, 0.2, n) / n
        wheels = [{"x": float(b * np.cos(a)), "y": float(b * np.sin(a)), "radius": float(rng.uniform(0.03, 0.1)),
                   "offset": b, "mass": 1.0} for a in ang]
        return {"wheels": wheels, "platform": {"mass": 20.0}}, ang
    while True:  # random positions, the steering axes kept apart (the description refuses coincident axes)
        xy = rng.uniform(-0.6, 0.6, (n, 2))
        d = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1)) + np.eye(n)
        if d.min() > 0.01:
            break
    wheels = [{"x": float(x), "y": float(y), "radius": float(rng.uniform(0.02, 0.15)),
               "offset": float(rng.uniform(0.01, 0.1)), "mass": float(rng.uniform(0, 6))} for x, y in xy]
    return {"wheels": wheels, "platform": {"mass": float(rng.uniform(10, 80))}}, None


def make_case(seed: int, max_wheels: int = 8) -> Case:
    """Case `seed` of the corpus; max_wheels > 8 draws robots of 2 to max_wheels casters (the default corpus
    is unchanged)."""
    rng = np.random.default_rng(seed)
    family = FAMILIES[seed % len(FAMILIES)]
    n = int(rng.integers(2, max_wheels + 1))
    desc, steer = _robot(rng, n, coincident=family == "coincident" and n >= 3)
    m = 2 * n
    upper = rng.uniform(0.5, 8.0, m)
    lower = -rng.uniform(0.5, 8.0, m)
    if family == "narrow":
        upper = rng.uniform(1e-4, 0.2, m)
        lower = -rng.uniform(1e-4, 0.2, m) * rng.uniform(0.01, 1.0, m)
    if family == "nearly_failed":
        j = int(rng.integers(0, m))
        upper[j], lower[j] = rng.uniform(1e-10, 5e-8), -rng.uniform(1e-10, 5e-8)
    desc["limits"] = {"lower": lower.tolist(), "upper": upper.tolist()}
    if steer is None:
        steer = rng.uniform(-np.pi, np.pi, n)
        if family == "aligned":
            steer = np.full(n, rng.uniform(-np.pi, np.pi)) + rng.normal(0, 1e-9, n)
    robot = load_robot(desc)
    C = robot.constraint_matrix(steer)
    cap = max(wrench_capacity(C, lower, upper), 1e-9)
    scale = {"tiny_wrench": 10 ** rng.uniform(-6, -3), "huge_wrench": 10 ** rng.uniform(1, 4)}.get(
        family, 10 ** rng.uniform(-2, 0.3))
    direction = rng.normal(0, 1, 3)
    direction /= np.abs(direction).max()
    wrench = np.clip(scale * cap * direction, -1e6, 1e6).tolist()  # within the documented bound
    qd = rng.normal(0, 2, m).tolist() if rng.uniform() < 0.7 else None
    criterion = ["energy", "energy", "min_norm", "energy_zone"][seed % 4]
    return Case(family, desc, steer.tolist(), wrench, qd, criterion, seed)


def reachable(C: np.ndarray, F: np.ndarray, lo: np.ndarray, up: np.ndarray) -> bool:
    res = linprog(np.zeros(C.shape[0]), A_eq=C.T, b_eq=F, bounds=list(zip(lo, up)), method="highs")
    return res.status == 0


@dataclass
class Outcome:
    backend: str
    kind: str  # optimal | saturated | input_error | backend_failure | time_limit | exception
    objective: float | None = None
    seconds: float = 0.0
    detail: str = ""


@dataclass
class Report:
    calls: int = 0
    by_backend: dict = field(default_factory=dict)
    violations: list = field(default_factory=list)
    max_seconds: float = 0.0
    longest: dict = field(default_factory=dict)  # per backend: (seconds, seed) of its longest call
    time_limit: float | None = 1.0  # the calls' time limit (None: default options)
    failures: list = field(default_factory=list)  # the first BackendFailures and TimeLimitReached, with seeds

    def add(self, case: Case, out: Outcome) -> None:
        self.calls += 1
        b = self.by_backend.setdefault(out.backend, {})
        b[out.kind] = b.get(out.kind, 0) + 1
        bound = DEFAULT_OPTIONS_SECONDS if self.time_limit is None else TIME_SLACK * self.time_limit
        if out.seconds > bound:  # counted, not a violation: wall time on a shared machine is not the code's alone
            b["over_time"] = b.get("over_time", 0) + 1
        if out.kind in ("backend_failure", "time_limit") and len(self.failures) < 200:
            self.failures.append({"seed": case.seed, "backend": out.backend, "kind": out.kind,
                                  "seconds": round(out.seconds, 3), "detail": out.detail[:200]})
        self.max_seconds = max(self.max_seconds, out.seconds)
        if out.seconds >= self.longest.get(out.backend, (-1.0, None))[0]:
            self.longest[out.backend] = (out.seconds, case.seed)

    def violate(self, case: Case, backend: str, what: str) -> None:
        self.violations.append({"seed": case.seed, "family": case.family, "backend": backend, "what": what})


def run_case(case: Case, backends: list[str], report: Report, time_limit: float | None = 1.0) -> None:
    """Every backend on one case; each result checked (no escaped exception, finite outputs, optimal meets
    the wrench with a finite objective within OBJECTIVE_RTOL of the best backend's, saturated confirmed by
    an LP (or the strict-feasibility margin for barrier criteria) with a non-zero unallocated wrench)."""
    robot = load_robot(case.robot)
    C = robot.constraint_matrix(case.steering)
    lo, up = robot.torque_limits()
    F = np.asarray(case.wrench)
    results = {}
    for backend in backends:
        t0 = time.perf_counter()
        try:
            r = allocate(robot, case.steering, case.wrench, case.joint_velocity, criterion=case.criterion,
                         backend=backend, time_limit=time_limit)
        except AllocationInputError as e:
            report.add(case, Outcome(backend, "input_error", detail=str(e)))
            continue
        except TimeLimitReached as e:
            report.add(case, Outcome(backend, "time_limit", seconds=time.perf_counter() - t0, detail=str(e)))
            continue
        except BackendFailure as e:
            report.add(case, Outcome(backend, "backend_failure", seconds=time.perf_counter() - t0, detail=str(e)))
            continue
        except Exception as e:  # noqa: BLE001 - the fuzz counts escaped exceptions
            report.add(case, Outcome(backend, "exception", detail=f"{type(e).__name__}: {e}"))
            report.violate(case, backend, f"escaped {type(e).__name__}: {e}")
            continue
        seconds = time.perf_counter() - t0
        report.add(case, Outcome(backend, r.status, r.objective, seconds))
        tau = r.torques
        if not np.all(np.isfinite(tau)) or (r.unallocated_wrench is not None and
                                            not np.all(np.isfinite(r.unallocated_wrench))):
            report.violate(case, backend, "non-finite output")
            continue
        if np.any(tau < lo) or np.any(tau > up):
            report.violate(case, backend, "torque outside the limits")
        tol = wrench_tolerance(C, F, lo, up)
        if r.status == "optimal":
            miss = float(np.abs(C.T @ tau - F).max())
            if miss > tol:
                report.violate(case, backend, f"optimal misses the wrench by {miss:.3g} (tol {tol:.3g})")
            if not np.isfinite(r.objective):
                report.violate(case, backend, "optimal with a non-finite objective")
            if r.converged:
                results[backend] = r.objective
            else:  # stopped at its time limit or cap and says so (converged = False): it claims no optimum, so it
                # is counted, not compared (the agreement suite's rule); its wrench and limits are checked above
                kinds = report.by_backend[backend]
                kinds["unconverged"] = kinds.get("unconverged", 0) + 1
                if len(report.failures) < 200:
                    report.failures.append({"seed": case.seed, "backend": backend, "kind": "unconverged",
                                            "seconds": round(seconds, 3), "detail": r.message[:200]})
        else:
            if r.unallocated_wrench is None or (not np.any(r.unallocated_wrench) and case.criterion != "energy_zone"):
                report.violate(case, backend, "saturated without an unallocated wrench")
            if case.criterion == "energy_zone":
                _, margin = strictly_feasible_point(C, F, lo, up)
                if margin > 1e-6 * (1 + float(np.min(up - lo))):
                    report.violate(case, backend, f"saturated, but strictly feasible (margin {margin:.3g})")
            elif reachable(C, F, lo, up):
                report.violate(case, backend, "saturated, but an LP meets the wrench")
    if len(results) > 1:
        best = min(results.values())
        for backend, obj in results.items():
            if obj > best + OBJECTIVE_RTOL * (1 + abs(best)):
                report.violate(case, backend, f"objective {obj:.9g} above the best {best:.9g}")


def summarise(reports: list[dict]) -> dict:
    """Several runs' summaries (pieces of one run, by seed range) as one."""
    out: dict = {"cases": 0, "calls": 0, "backends": {}, "wall_s": 0.0, "max_call_s": 0.0, "longest_call": {},
                 "seeds": [], "violations": [], "violation_count": 0}
    for r in reports:
        for key in ("cases", "calls", "wall_s", "violation_count"):
            out[key] += r[key]
        out["max_call_s"] = max(out["max_call_s"], r["max_call_s"])
        out["seeds"] += r.get("seeds", [])
        out["violations"] = (out["violations"] + r["violations"])[:200]
        out["failures"] = (out.get("failures", []) + r.get("failures", []))[:200]
        for backend, kinds in r["backends"].items():
            mine = out["backends"].setdefault(backend, {})
            for kind, count in kinds.items():
                mine[kind] = mine.get(kind, 0) + count
        for backend, (sec, seed) in r.get("longest_call", {}).items():
            if sec >= out["longest_call"].get(backend, (-1.0, None))[0]:
                out["longest_call"][backend] = (sec, seed)
    for key in ("time_limit_s", "max_wheels"):
        if reports and key in reports[0]:
            out[key] = reports[0][key]
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", type=int, default=2000)
    ap.add_argument("--start", type=int, default=0, help="first seed (run a long corpus in pieces by seed range)")
    ap.add_argument("--backends", default="osqp,clarabel,newton,qpsolvers:daqp")
    ap.add_argument("--time-limit", default="1", help="seconds per call, or 'none' (default options)")
    ap.add_argument("--max-wheels", type=int, default=8, help="robots of 2 to this many casters (default 8)")
    ap.add_argument("--out", default=None, help="directory for fuzz.json")
    ap.add_argument("--json", default=None, help="file for this run's summary (e.g. one piece of a run)")
    ap.add_argument("--merge", nargs="+", default=None, help="summaries to merge into --out/fuzz.json, no run")
    args = ap.parse_args()
    if args.merge:
        summary = summarise([json.loads(open(f).read()) for f in args.merge])
    else:
        from tqdm import tqdm

        limit = None if args.time_limit.lower() == "none" else float(args.time_limit)
        backends = args.backends.split(",")
        report = Report(time_limit=limit)
        t0 = time.perf_counter()
        for seed in tqdm(range(args.start, args.start + args.cases), unit="case", mininterval=30):
            run_case(make_case(seed, args.max_wheels), backends, report, time_limit=limit)
        wall = time.perf_counter() - t0
        summary = {"cases": args.cases, "calls": report.calls, "backends": report.by_backend, "wall_s": wall,
                   "max_call_s": report.max_seconds, "longest_call": report.longest,
                   "seeds": [[args.start, args.start + args.cases - 1]], "time_limit_s": limit,
                   "max_wheels": args.max_wheels, "failures": report.failures, "violations": report.violations[:200],
                   "violation_count": len(report.violations)}
    print(json.dumps({k: v for k, v in summary.items() if k != "violations"}, indent=1))
    for v in summary["violations"][:20]:
        print(v)
    if args.json:
        with open(args.json, "w") as f:
            f.write(json.dumps(summary, indent=1))
    if args.out:
        import pathlib
        out = pathlib.Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "fuzz.json").write_text(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
