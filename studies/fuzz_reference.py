"""The fuzz against the outside reference (issue 26): every backend's result on the corpus of
studies/fuzz_classes.py compared with studies/reference.py, per backend and class.

Three steps, each writing JSON lines so that a long run goes in pieces (seed ranges) and the same corpus runs
on two versions of the library (before and after a fix):

    python -m studies.fuzz_reference reference --start 0 --count 20000 --out ref.jsonl
    python -m studies.fuzz_reference run --start 0 --count 20000 --backends osqp,clarabel,... --out run.jsonl
    python -m studies.fuzz_reference report --reference ref*.jsonl --runs run*.jsonl [--runs-before ...]

`--corpus circle` (reference and run) takes studies/fuzz_circle.py's circle-traction cases instead (run them
into files of their own: the report tells the corpora apart by the cases' class).

A result counts as
- a **false optimal**: status "optimal", converged, and H(tau) (the reference's own evaluation) above the
  reference's optimum by more than OBJECTIVE_RTOL |H*| + OBJECTIVE_ATOL, or "optimal" where the reference finds
  the wrench out of reach;
- a **false saturated**: "saturated" where the reference meets the wrench (informational: a barrier
  criterion saturates a wrench met only on the boundary);
- **out of limits**: any torque outside [lower, upper] (failed joints: exactly 0), or under circle traction a
  contact force beyond its friction circle by more than CIRCLE_ATOL;
- a **failure**: BackendFailure (TimeLimitReached included) on a case the reference decides; an **escaped**
  exception: anything outside the library's error tree.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from collections import defaultdict

import numpy as np

from . import reference as R
from .fuzz_circle import CIRCLE_CLASSES, make_circle_case
from .fuzz_classes import CLASSES, Case, make_case

OBJECTIVE_RTOL = 1e-6  # the certificate's tolerance (docs/solvers.md): H(tau) - H* <= 1e-6 |H*| + 1e-9
OBJECTIVE_ATOL = 1e-9
CIRCLE_ATOL = 1e-9  # N: a contact force beyond mu N_i by more is out of its limits
DEFAULT_BACKENDS = "osqp,clarabel,daqp,newton,gpm,qpsolvers:piqp"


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


CORPORA = {"issue26": make_case, "circle": make_circle_case}  # --corpus: the seeded case of each seed


def reference_line(case: Case) -> dict:
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = R.solve(step_of(case))
    return {"seed": case.seed, "kind": case.kind, "criterion": case.criterion, "delta": case.delta,
            "reachable": ref.reachable, "objective": ref.objective, "miss": ref.miss, "solvers": ref.solvers,
            "torques": None if ref.torques is None else ref.torques.tolist(), "seconds": time.perf_counter() - t0}


def run_line(case: Case, backend: str, time_limit: float = 1.0) -> dict:
    """One allocation of a case on a backend, through the public one-shot call (allocate), with the outcome's
    class: optimal / saturated / unsupported / input_error / failure / time_limit / escaped."""
    from allocator import AllocationInputError, BackendFailure, TimeLimitReached, allocate
    from allocator.errors import UnsupportedCriterionError

    out: dict = {"seed": case.seed, "backend": backend}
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


def _write_lines(path: str, lines) -> None:
    with open(path, "w") as f:
        for line in lines:
            f.write(json.dumps(line) + "\n")
            f.flush()


def _read(paths: list[str]) -> list[dict]:
    out = []
    for p in paths:
        with open(p) as f:
            out += [json.loads(line) for line in f if line.strip()]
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
        if not line.get("converged", True):
            verdicts.append("unconverged")
        elif ref["reachable"] is False:
            verdicts.append("false_optimal")
        elif ref["reachable"]:
            h, best = R.objective(step, tau), ref["objective"]
            if not (h <= best + OBJECTIVE_RTOL * abs(best) + OBJECTIVE_ATOL):
                verdicts.append("false_optimal")
    elif kind == "saturated" and ref["reachable"]:
        verdicts.append("false_saturated")
    return verdicts


COLUMNS = ("allocations", "optimal", "saturated", "false_optimal", "unconverged", "false_saturated",
           "failure_on_decided", "time_limit_on_decided", "out_of_limits", "escaped")


def tally(cases: dict, refs: dict, lines: list[dict]) -> tuple[dict, list[dict]]:
    """Counts per (backend, class) and the list of bad results (with their seeds)."""
    table: dict = defaultdict(lambda: defaultdict(int))
    bad = []
    steps: dict = {}
    for line in lines:
        seed = line["seed"]
        if seed not in refs:
            continue
        make = make_circle_case if str(refs[seed].get("kind", "")).startswith("circle") else make_case
        case = cases.setdefault(seed, make(seed))
        if seed not in steps:
            steps[seed] = step_of(case)
        verdicts = judge(case, steps[seed], refs[seed], line)
        if "unsupported" in verdicts or "input_error" in verdicts:
            continue
        row = table[(line["backend"], case.kind)]
        row["allocations"] += 1
        if line["outcome"] in ("optimal", "saturated"):
            row[line["outcome"]] += 1
        for v in verdicts:
            row[v] += 1
        if set(verdicts) - {"unconverged", "false_saturated"}:
            bad.append({"seed": seed, "kind": case.kind, "backend": line["backend"], "criterion": case.criterion,
                        "delta": case.delta, "verdicts": verdicts,
                        "detail": line.get("detail") or line.get("message", "")})
    return table, bad


def format_table(table: dict, title: str) -> str:
    lines = [f"**{title}**", "", "| backend | class | " + " | ".join(COLUMNS) + " |",
             "|---|---|" + "---:|" * len(COLUMNS)]
    for backend in sorted({b for b, _ in table}):
        total: dict = defaultdict(int)
        for kind in CLASSES + CIRCLE_CLASSES:
            row = table.get((backend, kind))
            if row is None:
                continue
            for c in COLUMNS:
                total[c] += row[c]
            lines.append(f"| {backend} | {kind} | " + " | ".join(str(row[c]) for c in COLUMNS) + " |")
        lines.append(f"| **{backend}** | **all** | " + " | ".join(f"**{total[c]}**" for c in COLUMNS) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="command", required=True)
    for name in ("reference", "run"):
        p = sub.add_parser(name)
        p.add_argument("--start", type=int, default=0)
        p.add_argument("--count", type=int, default=1000)
        p.add_argument("--out", required=True, help="JSON-lines file to write")
        p.add_argument("--corpus", choices=sorted(CORPORA), default="issue26",
                       help="issue26: studies/fuzz_classes.py (box traction); circle: studies/fuzz_circle.py")
        if name == "run":
            p.add_argument("--backends", default=DEFAULT_BACKENDS)
            p.add_argument("--time-limit", type=float, default=1.0)
    p = sub.add_parser("report")
    p.add_argument("--reference", nargs="+", required=True)
    p.add_argument("--runs", nargs="+", required=True)
    p.add_argument("--runs-before", nargs="*", default=None)
    p.add_argument("--out", default=None, help="file for the markdown report and the list of bad results (JSON)")
    args = ap.parse_args(argv)
    from tqdm import tqdm

    if args.command == "reference":
        seeds = range(args.start, args.start + args.count)
        make = CORPORA[args.corpus]
        _write_lines(args.out, (reference_line(make(s)) for s in tqdm(seeds, unit="case", mininterval=30)))
        return 0
    if args.command == "run":
        backends = args.backends.split(",")
        seeds = range(args.start, args.start + args.count)

        def lines():
            for s in tqdm(seeds, unit="case", mininterval=30):
                case = CORPORA[args.corpus](s)
                for b in backends:
                    yield run_line(case, b, args.time_limit)
        _write_lines(args.out, lines())
        return 0
    refs = {r["seed"]: r for r in _read(args.reference)}
    cases: dict = {}
    text = []
    undecided = sum(r["reachable"] is None for r in refs.values())
    text.append(f"Reference: {len(refs)} cases, {undecided} undecided (both solvers failed: left out of the "
                f"failure counts).")
    bad_all = {}
    runs = {label: _read(paths) for label, paths in (("before", args.runs_before), ("after", args.runs)) if paths}
    common = set(refs)
    for lines in runs.values():  # the same cases before and after: those every run (and the reference) has
        common &= {line["seed"] for line in lines}
    text.append(f"Cases compared: {len(common)} (seeds run by every run given and by the reference).")
    for label, lines in runs.items():
        table, bad = tally(cases, {s: refs[s] for s in common}, lines)
        allocations = sum(row["allocations"] for row in table.values())
        text += ["", format_table(table, f"{label}: {allocations} allocations")]
        bad_all[label] = bad
    report = "\n".join(text)
    print(report)
    if args.out:
        with open(args.out + ".md", "w") as f:
            f.write(report + "\n")
        with open(args.out + ".bad.json", "w") as f:
            json.dump(bad_all, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
