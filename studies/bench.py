"""`pcw-allocator bench`: allocation latency, service throughput and scaling, side by side in one run.

Sections (``--section``, comma-separated):

- ``inprocess``: every installed backend x criterion over the paper trajectory (1,257 steps, warm-started
  from the previous step's torques), median and p99 per allocate() call; and the ratios of issue 7: our
  ``osqp`` call against a bare osqp solve on the same prebuilt matrices, our fastest ``energy`` backend
  against a cvxpy problem rebuilt at every step, ``newton`` against ``gpm``.
- ``http``: a real uvicorn server on 127.0.0.1 (a subprocess on a free port, stopped afterwards):
  ``/v1/allocate`` latency and throughput at concurrency 1 and 16, against ``/healthz`` of the same server;
  ``/v1/allocate/batch`` amortised per allocation against the same allocations in process.
- ``scaling``: cost per allocation against the number of wheels (regular-polygon robots), per backend.

Timings on a shared machine are noisy: everything that is compared is measured in the same run, side by
side (interleaved where it can be), and reported as medians, p99 and ratios. Nothing here is a test: the
test suite only checks the structure of the JSON this writes.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import platform
import signal
import socket
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np

SECTIONS = ("inprocess", "http", "scaling")
TARGETS = {
    "osqp_overhead": ("our osqp call / bare osqp solve (median)", "<=", 1.5),
    "naive_cvxpy_speedup": ("cvxpy rebuilt per step / our fastest energy backend (median)", ">=", 50.0),
    "http_vs_healthz_p50": ("/v1/allocate p50 / /healthz p50 (concurrency 1)", "<=", 1.5),
    "batch_vs_inprocess": ("/v1/allocate/batch per allocation / in-process allocate() (median)", "<=", 2.0),
}
DEFAULT_WHEELS = (2, 4, 8, 16, 32)
PAPER_ROBOT = "paper-4pcw"
perf = time.perf_counter


# ------------------------------------------------------------------------------------------------------
# command line
# ------------------------------------------------------------------------------------------------------
def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true",
                        help="short run: fewer steps, requests and time per backend (about a minute)")
    parser.add_argument("--json", metavar="PATH", help="write the results as JSON to PATH")
    parser.add_argument("--markdown", metavar="PATH", help="write the results as a markdown report to PATH")
    parser.add_argument("--section", default=",".join(SECTIONS),
                        help=f"comma-separated sections to run (default: all of {','.join(SECTIONS)})")
    parser.add_argument("--backends", help="comma-separated backends (default: every installed backend)")
    parser.add_argument("--criteria", help="comma-separated criteria (default: every criterion a backend solves)")
    parser.add_argument("--steps", type=int, help="trajectory steps per backend x criterion (default 1257; quick 120)")
    parser.add_argument("--budget", type=float,
                        help="seconds per backend x criterion before the run moves on (default 20; quick 1.5)")
    parser.add_argument("--requests", type=int, help="HTTP requests per measurement (default 2000; quick 200)")
    parser.add_argument("--http-backend", default="osqp", help="backend used over HTTP (default osqp)")
    parser.add_argument("--wheels", default=",".join(map(str, DEFAULT_WHEELS)),
                        help="wheel counts for the scaling section (default 2,4,8,16,32)")
    parser.add_argument("--plot", metavar="PATH", help="scaling plot (PNG) path (default: none)")
    parser.add_argument("--profile", choices=("auto", "always", "never"), default="auto",
                        help="profile (pyinstrument) where a target is missed (auto), always, or never")
    parser.add_argument("--profile-dir", metavar="DIR", help="write the full pyinstrument reports to DIR")
    parser.add_argument("--render", metavar="JSON",
                        help="measure nothing: print and write (--markdown, --plot) the results of an earlier --json")


class Config:
    """Resolved settings of one run."""

    def __init__(self, args):
        self.quick = bool(getattr(args, "quick", False))
        sections = [s.strip() for s in (getattr(args, "section", None) or ",".join(SECTIONS)).split(",") if s.strip()]
        bad = [s for s in sections if s not in SECTIONS]
        if bad:
            raise ValueError(f"--section: unknown {bad[0]!r}; sections: {list(SECTIONS)}")
        self.sections = sections
        self.backends = _split(getattr(args, "backends", None))
        self.criteria = _split(getattr(args, "criteria", None))
        self.steps = getattr(args, "steps", None) or (120 if self.quick else 1257)
        self.budget = getattr(args, "budget", None) or (1.5 if self.quick else 20.0)
        self.requests = getattr(args, "requests", None) or (200 if self.quick else 2000)
        self.http_backend = getattr(args, "http_backend", None) or "osqp"
        self.wheels = [int(w) for w in _split(getattr(args, "wheels", None)) or DEFAULT_WHEELS]
        if any(w < 2 for w in self.wheels):
            raise ValueError("--wheels: every wheel count must be >= 2")
        self.plot = getattr(args, "plot", None)
        self.profile = getattr(args, "profile", "auto") or "auto"
        self.profile_dir = getattr(args, "profile_dir", None)
        if self.steps < 2:
            raise ValueError("--steps must be >= 2")
        # derived sizes
        self.compare_steps = min(self.steps, 40 if self.quick else 300)  # interleaved ratio runs
        self.naive_steps = min(self.steps, 15 if self.quick else 120)  # cvxpy rebuilt per step is slow
        self.scaling_steps = min(self.steps, 30 if self.quick else 200)
        self.batch_size = min(self.steps, 50 if self.quick else 200)
        self.batch_repeats = 3 if self.quick else 10


def _split(text):
    if not text:
        return None
    return [t.strip() for t in str(text).split(",") if t.strip()]


# ------------------------------------------------------------------------------------------------------
# statistics and machine
# ------------------------------------------------------------------------------------------------------
def summarize(seconds) -> dict:
    """Median, p99, mean, min and count of a list of durations given in seconds, reported in ms."""
    a = np.asarray(seconds, dtype=float) * 1e3
    if a.size == 0:
        return {"n": 0, "median_ms": None, "p99_ms": None, "mean_ms": None, "min_ms": None}
    return {"n": int(a.size), "median_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)),
            "mean_ms": float(a.mean()), "min_ms": float(a.min())}


def machine_info() -> dict:
    """Where the numbers came from: cores, CPU model, load, Python and library versions."""
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    versions = {}
    for mod in ("numpy", "scipy", "osqp", "clarabel", "cvxpy", "qpsolvers", "fastapi", "uvicorn", "httpx",
                "pydantic"):
        try:
            versions[mod] = __import__(mod).__version__
        except Exception:  # noqa: BLE001 - a missing package is just not listed
            pass
    try:
        load = os.getloadavg()
    except OSError:
        load = (float("nan"),) * 3
    return {"nproc": os.cpu_count(), "cpu_model": cpu, "python": platform.python_version(),
            "implementation": platform.python_implementation(), "platform": platform.platform(),
            "versions": versions, "loadavg_start": [round(x, 2) for x in load],
            "time_start": time.strftime("%Y-%m-%d %H:%M:%S %Z")}


# ------------------------------------------------------------------------------------------------------
# profiling
# ------------------------------------------------------------------------------------------------------
def profile_call(fn, label: str, cfg: Config, top: int = 12) -> dict:
    """Run fn() under pyinstrument; the functions with the most self time and the slowest call path."""
    try:
        from pyinstrument import Profiler
    except ImportError:
        return {"label": label, "error": "pyinstrument not installed"}
    profiler = Profiler(interval=0.0002)
    profiler.start()
    try:
        fn()
    finally:
        profiler.stop()
    session = profiler.last_session
    root = session.root_frame()
    selftime: dict[str, float] = {}
    cumulative: dict[str, float] = {}
    total = root.time if root is not None else 0.0

    def walk(frame, stack):
        if frame.is_synthetic:
            return
        key = f"{frame.function} ({frame.file_path_short}:{frame.line_no})"
        children = list(frame.children)
        own = frame.time - sum(c.time for c in children) + sum(c.time for c in children if c.is_synthetic)
        selftime[key] = selftime.get(key, 0.0) + own
        if frame.is_application_code and key not in stack and not frame.file_path_short.endswith("bench.py"):
            cumulative[key] = cumulative.get(key, 0.0) + frame.time
        for child in children:
            walk(child, stack | {key})

    if root is not None:
        walk(root, frozenset())
    ranked = sorted(selftime.items(), key=lambda kv: -kv[1])[:top]
    text = profiler.output_text(unicode=False, color=False, show_all=False)
    if cfg.profile_dir:
        out = Path(cfg.profile_dir)
        out.mkdir(parents=True, exist_ok=True)
        (out / f"{label}.txt").write_text(text)
    return {"label": label, "total_s": total,
            "self_time": [{"function": k, "seconds": v, "share": (v / total if total else 0.0)} for k, v in ranked],
            "cumulative": [{"function": k, "seconds": v, "share": (v / total if total else 0.0)}
                           for k, v in sorted(cumulative.items(), key=lambda kv: -kv[1])[:top]],
            "tree": _trim_tree(text)}


def _trim_tree(text: str, lines: int = 45) -> str:
    rows = [r for r in text.splitlines() if r.strip()]
    return "\n".join(rows[:lines])


# ------------------------------------------------------------------------------------------------------
# backends and criteria
# ------------------------------------------------------------------------------------------------------
def installed_backends() -> dict:
    """name -> BackendSpec for every backend whose packages and module are present."""
    import importlib.util

    from allocator.backends import backend_spec, backend_specs
    out = {}
    for name, spec in backend_specs(include_missing=False).items():
        try:
            backend_spec(name)
        except ValueError:
            continue
        if importlib.util.find_spec(spec.module) is None:
            continue  # registered but its module is not written (yet)
        out[name] = spec
    return out


def combos(cfg: Config, specs: dict):
    """(backend, criterion) pairs to run, in a stable order."""
    from allocator.criteria import CRITERIA
    order = ["energy", "min_norm", "feasible_zone", "energy_zone", "paper"]
    crits = cfg.criteria or order
    bad = [c for c in crits if c not in CRITERIA]
    if bad:
        raise ValueError(f"--criteria: unknown {bad[0]!r}; criteria: {sorted(CRITERIA)}")
    names = cfg.backends or list(specs)
    missing = [b for b in names if b not in specs]
    if missing:
        raise ValueError(f"--backends: {missing[0]!r} is not available here; available: {sorted(specs)}")
    return [(b, c) for b in names for c in crits if c in specs[b].criteria]


# ------------------------------------------------------------------------------------------------------
# in process
# ------------------------------------------------------------------------------------------------------
class Trajectory:
    """The paper robot and its trajectory states, computed once per run."""

    def __init__(self, robot_name=PAPER_ROBOT):
        from allocator.robot import load_robot
        from allocator.trajectory import trajectory_states
        self.robot = load_robot(robot_name)
        self.states = trajectory_states(self.robot)

    def kwargs(self, k):
        s = self.states
        return {"steering": s.steering[k], "wrench": s.wrench[k], "joint_velocity": s.joint_velocity[k]}


def run_trajectory(robot, states, backend, criterion, steps, budget, warm=True, keep=False):
    """allocate() along the states, warm-started from the previous torques; per-call wall times.

    The first call (backend set-up, imports, compilation) is timed separately and not counted.
    """
    from allocator.interface import allocate
    s = states
    times, solve_ms, iters, objectives, torques = [], [], [], {}, {}
    statuses: dict[str, int] = {}
    errors: list[str] = []
    prev = None
    steps = list(steps)

    def call(k):
        return allocate(robot, steering=s.steering[k], wrench=s.wrench[k], joint_velocity=s.joint_velocity[k],
                        criterion=criterion, backend=backend, warm_start=prev if warm else None)

    t0 = perf()
    try:
        res = call(steps[0])
        prev = res.torques
    except Exception as exc:  # noqa: BLE001 - reported, the run goes on
        errors.append(f"{type(exc).__name__}: {exc}")
    first_call = perf() - t0
    start = perf()
    for k in steps[1:]:
        t0 = perf()
        try:
            res = call(k)
        except Exception as exc:  # noqa: BLE001
            errors.append(f"step {k}: {type(exc).__name__}: {exc}")
            prev = None
            if len(errors) > 20:
                break
            continue
        times.append(perf() - t0)
        solve_ms.append(res.solve_time_ms)
        if res.iterations is not None:
            iters.append(res.iterations)
        statuses[res.status] = statuses.get(res.status, 0) + 1
        if keep:
            objectives[k] = (res.objective, times[-1], res.iterations)
            torques[k] = res.torques
        prev = res.torques
        if perf() - start > budget:
            break
    out = {"backend": backend, "criterion": criterion, "warm_start": warm, **summarize(times),
           "backend_solve_median_ms": float(np.median(solve_ms)) if solve_ms else None,
           "first_call_ms": first_call * 1e3,
           "iterations_mean": float(np.mean(iters)) if iters else None,
           "iterations_max": int(np.max(iters)) if iters else None,
           "statuses": statuses, "errors": len(errors), "first_error": errors[0] if errors else None}
    return out, objectives, torques


def bench_inprocess(cfg: Config, traj: Trajectory, report: dict, log) -> dict:
    specs = installed_backends()
    pairs = combos(cfg, specs)
    steps = range(min(cfg.steps, len(traj.states)))
    rows, kept = [], {}
    log(f"in process: {len(pairs)} backend x criterion pairs, up to {len(steps)} steps each "
        f"(budget {cfg.budget:g} s each)")
    for backend, criterion in pairs:
        keep = backend in ("gpm", "newton")
        row, objs, taus = run_trajectory(traj.robot, traj.states, backend, criterion, steps, cfg.budget, keep=keep)
        rows.append(row)
        if keep:
            kept[(backend, criterion)] = (objs, taus)
        log(f"  {backend:>22} {criterion:>13}: median {_fmt(row['median_ms'])} ms, p99 {_fmt(row['p99_ms'])} ms"
            f" (n={row['n']}{', errors ' + str(row['errors']) if row['errors'] else ''})")
    section = {"robot": PAPER_ROBOT, "trajectory_steps": len(traj.states), "steps_requested": len(steps),
               "results": rows, "ratios": {}}
    energy = [r for r in rows if r["criterion"] == "energy" and r["median_ms"] is not None and r["errors"] == 0]
    fastest = min(energy, key=lambda r: r["median_ms"])["backend"] if energy else None
    section["fastest_energy_backend"] = fastest
    ratios = section["ratios"]
    if "osqp" in specs and (cfg.backends is None or "osqp" in cfg.backends):
        log("ratio: our osqp call vs a bare osqp solve on the same prebuilt matrices")
        ratios["osqp_overhead"] = osqp_overhead(cfg, traj, log)
        breakdown = _external_breakdown(cfg, traj, log)
        if breakdown is not None:
            ratios["osqp_overhead"]["breakdown_median_ms"] = breakdown
    if fastest is not None and (cfg.criteria is None or "energy" in cfg.criteria):
        log(f"ratio: cvxpy rebuilt per step vs our fastest energy backend ({fastest})")
        ratios["naive_cvxpy_speedup"] = naive_cvxpy(cfg, traj, fastest, log)
    ratios["newton_vs_gpm"] = newton_vs_gpm(rows, kept)
    gpm_study = _external_gpm_study(cfg, log) if "gpm" in specs and (cfg.backends is None or "gpm" in cfg.backends) \
        else None
    if gpm_study is not None:
        section["gpm_study"] = gpm_study
    return section


# --- our osqp against bare osqp ------------------------------------------------------------------------
class BareOsqpEnergy:
    """The smoothed energy criterion as an OSQP problem, set up once and updated in place per step.

    Variables x = [tau, z, t] (3m). With c_j = kappa_a_j + |qd_j| / 2 and SPEC's smoothing,
    s_abs(tau) = min_{|z| <= t} t + (tau - z)^2 / (2 delta) + delta / 2 (the Moreau envelope of |.|) and
    s_pos(sign(qd) tau) = (s_abs(tau) + sign(qd) tau) / 2, so the per-joint power is
    kappa_b tau^2 + c s_abs(tau) + qd tau / 2, a QP with the limits l <= tau <= u, C^T tau = F and
    t - z >= 0, t + z >= 0. This is the fallback bare-osqp reference when studies.bench_solvers does not
    provide one built from the backend's own matrices.
    """

    def __init__(self, m: int, delta: float, settings: dict | None = None):
        import scipy.sparse as sp
        self.m, self.delta = m, delta
        i = np.arange(m)
        # P (upper triangle): tau-tau, tau-z (row tau, col z), z-z
        rows = np.concatenate([i, i, m + i])
        cols = np.concatenate([i, m + i, m + i])
        tag = sp.csc_matrix((np.arange(1, 3 * m + 1, dtype=float), (rows, cols)), shape=(3 * m, 3 * m))
        self.P_perm = tag.data.astype(int) - 1
        self.P_pattern = tag
        # A: 3 equality rows (tau), m bounds (tau), m rows t - z, m rows t + z
        r_eq = np.repeat(np.arange(3), m)
        c_eq = np.tile(np.arange(m), 3)
        ar = np.concatenate([r_eq, 3 + i, 3 + m + i, 3 + m + i, 3 + 2 * m + i, 3 + 2 * m + i])
        ac = np.concatenate([c_eq, i, m + i, 2 * m + i, m + i, 2 * m + i])
        atag = sp.csc_matrix((np.arange(1, ar.size + 1, dtype=float), (ar, ac)), shape=(3 + 3 * m, 3 * m))
        self.A_perm = atag.data.astype(int) - 1
        self.A_pattern = atag
        self.settings = {"verbose": False, **(settings or {})}
        self.solver = None

    def data(self, C, F, lo, up, qd, ka, kb):
        m, d = self.m, self.delta
        c = ka + 0.5 * np.abs(qd)
        pvals = np.concatenate([2 * kb + c / d, -c / d, c / d])
        Px = pvals[self.P_perm]
        ones = np.ones(m)
        avals = np.concatenate([C.T.ravel(), ones, -ones, ones, ones, ones])
        Ax = avals[self.A_perm]
        q = np.concatenate([0.5 * qd, np.zeros(m), c])
        big = np.full(2 * m, np.inf)
        lower = np.concatenate([F, lo, np.zeros(2 * m)])
        upper = np.concatenate([F, up, big])
        return Px, q, Ax, lower, upper

    def setup(self, Px, q, Ax, lower, upper):
        import osqp
        P = self.P_pattern.copy()
        P.data = Px.copy()
        A = self.A_pattern.copy()
        A.data = Ax.copy()
        self.solver = osqp.OSQP()
        self.solver.setup(P, q, A, lower, upper, **self.settings)

    def solve(self, Px, q, Ax, lower, upper):
        self.solver.update(Px=Px, q=q, Ax=Ax, l=lower, u=upper)
        res = self.solver.solve(raise_error=False)
        return res.x[: self.m]


def _our_osqp_settings():
    """The settings our osqp backend passes to OSQP, when its module says (else OSQP's defaults)."""
    try:
        import importlib
        mod = importlib.import_module("solvers.osqp_")
    except Exception:  # noqa: BLE001
        return {}
    for name in ("SETTINGS", "OSQP_SETTINGS", "DEFAULT_SETTINGS"):
        value = getattr(mod, name, None)
        if isinstance(value, dict):
            return {k: v for k, v in value.items() if k != "verbose"}
    return {}


def osqp_overhead(cfg: Config, traj: Trajectory, log) -> dict:
    """Our allocate(backend="osqp") against a bare OSQP solve, interleaved step by step."""
    external = _external_osqp_overhead(cfg, traj, log)
    if external is not None:
        # cross-check with this module's own lifting, the two calls alternating in order step by step
        # (the second of two back-to-back calls runs on warm caches: a fixed order biases the ratio)
        external["cross_check"] = _own_osqp_overhead(cfg, traj, log)
        return external
    return _own_osqp_overhead(cfg, traj, log)


def _own_osqp_overhead(cfg: Config, traj: Trajectory, log) -> dict:
    from allocator.energy import DEFAULT_SMOOTHING
    from allocator.interface import allocate
    robot, s = traj.robot, traj.states
    steps = list(range(min(cfg.compare_steps, len(s))))
    settings = _our_osqp_settings()
    bare = BareOsqpEnergy(robot.m, DEFAULT_SMOOTHING, settings)

    def bare_data(k):
        lo, up = robot.torque_limits(s.joint_velocity[k])
        return bare.data(robot.constraint_matrix(s.steering[k]), s.wrench[k], lo, up, s.joint_velocity[k],
                         robot.kappa_a, robot.kappa_b)

    prebuilt = [bare_data(k) for k in steps]  # "prebuilt matrices": built outside the timed region
    bare.setup(*prebuilt[0])
    ours_t, bare_t, dev = [], [], []
    prev = None
    for j, k in enumerate(steps):
        for first in ((0, 1) if j % 2 else (1, 0)):  # alternate which of the two runs first
            if first:
                t0 = perf()
                res = allocate(robot, steering=s.steering[k], wrench=s.wrench[k],
                               joint_velocity=s.joint_velocity[k], criterion="energy", backend="osqp",
                               warm_start=prev)
                t_ours = perf() - t0
            else:
                t0 = perf()
                tau_bare = bare.solve(*prebuilt[j])
                t_bare = perf() - t0
        prev = res.torques
        if j > 0:  # the first of each is set-up
            ours_t.append(t_ours)
            bare_t.append(t_bare)
        dev.append(float(np.max(np.abs(tau_bare - res.torques))))
    ours, bare_s = summarize(ours_t), summarize(bare_t)
    out = {"method": "fallback: bare OSQP on this module's own QP lifting of the smoothed energy "
                     "(BareOsqpEnergy), matrices prebuilt outside the timing, update+solve timed; "
                     "interleaved with allocate(backend='osqp') step by step, alternating which runs first",
           "steps": len(steps) - 1, "ours": ours, "bare": bare_s, "bare_settings": settings,
           "max_torque_deviation": float(np.max(dev)),
           "ratio": ours["median_ms"] / bare_s["median_ms"],
           "ratio_p99": ours["p99_ms"] / bare_s["p99_ms"]}
    log(f"  own lifting, alternating order: ours {_fmt(ours['median_ms'])} ms vs bare "
        f"{_fmt(bare_s['median_ms'])} ms: {out['ratio']:.2f}x")
    return out


def _external_osqp_overhead(cfg, traj, log):
    """studies.bench_solvers' osqp-overhead measurement (issue 4), when it is there."""
    try:
        from studies import bench_solvers
    except ImportError:
        return None
    fn = None
    for name in ("osqp_overhead", "measure_osqp_overhead", "osqp_overhead_ratio"):
        fn = getattr(bench_solvers, name, None)
        if callable(fn):
            break
    if fn is None:
        return None
    import inspect
    params = inspect.signature(fn).parameters
    kwargs = {}
    if "robot" in params:
        kwargs["robot"] = traj.robot
    if "states" in params:
        kwargs["states"] = traj.states
    for key in ("steps", "n_steps", "n"):
        if key in params:
            kwargs[key] = cfg.compare_steps
    try:
        result = fn(**kwargs)
    except Exception as exc:  # noqa: BLE001 - fall back to our own measurement
        log(f"  bench_solvers.{fn.__name__} failed ({type(exc).__name__}: {exc}); using the fallback")
        return None
    result = _normalize_overhead(result)
    if result is None:
        return None
    result["method"] = f"studies.bench_solvers.{fn.__name__} (issue 4)" + (
        f": {result['method']}" if result.get("method") else "")
    log(f"  {result['method']}: {result['ratio']:.2f}x")
    return result


def _external_breakdown(cfg, traj, log):
    """studies.bench_solvers.overhead_breakdown(): median ms of each piece of allocate(backend="osqp")."""
    try:
        from .bench_solvers import overhead_breakdown
    except ImportError:
        return None
    try:
        out = _jsonable(overhead_breakdown(traj.robot, traj.states, steps=cfg.compare_steps))
    except Exception as exc:  # noqa: BLE001
        return {"error": f"{type(exc).__name__}: {exc}"}
    log("  breakdown (median ms): " + ", ".join(f"{k} {_fmt(v)}" for k, v in out.items()
                                                if isinstance(v, (int, float))))
    return out


def _normalize_overhead(result):
    if result is None:
        return None
    if hasattr(result, "_asdict"):
        result = result._asdict()
    elif hasattr(result, "__dataclass_fields__"):
        from dataclasses import asdict
        result = asdict(result)
    if not isinstance(result, dict):
        return None
    result = _jsonable(result)
    if "ratio" not in result:
        for key in ("overhead", "overhead_ratio", "median_ratio"):
            if key in result:
                result["ratio"] = result[key]
                break
    if not isinstance(result.get("ratio"), (int, float)):
        return None
    return result


# --- naive cvxpy ------------------------------------------------------------------------------------------
def naive_cvxpy_step(robot, steering, wrench, joint_velocity):
    """What a user writes without this project: the energy problem built and solved from scratch."""
    import cvxpy as cp
    C = robot.constraint_matrix(steering)
    lo, up = robot.torque_limits(joint_velocity)
    tau = cp.Variable(robot.m)
    power = cp.sum(cp.multiply(robot.kappa_b, cp.square(tau)) + cp.multiply(robot.kappa_a, cp.abs(tau))
                   + cp.pos(cp.multiply(joint_velocity, tau)))
    problem = cp.Problem(cp.Minimize(power), [C.T @ tau == wrench, tau >= lo, tau <= up])
    with warnings.catch_warnings():  # cvxpy's default solver sometimes says "may be inaccurate"
        warnings.simplefilter("ignore", UserWarning)
        problem.solve()
    return tau.value, problem


def naive_cvxpy(cfg: Config, traj: Trajectory, backend: str, log) -> dict:
    """cvxpy rebuilt per step against our `backend` on the same steps, interleaved."""
    from allocator.interface import allocate
    robot, s = traj.robot, traj.states
    n = cfg.naive_steps
    steps = list(range(min(n + 1, len(s))))
    naive_t, ours_t, dev = [], [], []
    prob = None
    prev = None
    solver_name = None
    naive_cvxpy_step(robot, s.steering[0], s.wrench[0], s.joint_velocity[0])  # imports, first compile
    # alternating blocks of steps, ours running warm inside its block as in a control loop (a cvxpy call
    # between two of ours would evict ours from the caches and charge cvxpy's footprint to us)
    block = 10
    naive_tau = {}
    for b0 in range(0, len(steps), block):
        chunk = steps[b0:b0 + block]
        for k in chunk:
            t0 = perf()
            tau_naive, prob = naive_cvxpy_step(robot, s.steering[k], s.wrench[k], s.joint_velocity[k])
            naive_t.append(perf() - t0)
            naive_tau[k] = tau_naive
            solver_name = prob.solver_stats.solver_name if prob.solver_stats else None
        for k in chunk:
            t0 = perf()
            res = allocate(robot, steering=s.steering[k], wrench=s.wrench[k], joint_velocity=s.joint_velocity[k],
                           criterion="energy", backend=backend, warm_start=prev)
            ours_t.append(perf() - t0)
            prev = res.torques
            if naive_tau[k] is not None:
                dev.append(float(np.max(np.abs(naive_tau[k] - res.torques))))
    naive_t, ours_t = naive_t[1:], ours_t[1:]  # the first of each: set-up
    naive, ours = summarize(naive_t), summarize(ours_t)
    out = {"method": "cvxpy Problem with the exact energy (cp.abs, cp.pos) built and solved at every step "
                     "(default solver), in alternating blocks of 10 steps with our fastest energy backend at "
                     "default smoothing (warm-started, in a loop as a controller runs it)",
           "backend": backend, "naive_solver": solver_name, "steps": len(naive_t), "naive": naive,
           "ours": ours, "max_torque_deviation": float(np.max(dev)) if dev else None,
           "ratio": naive["median_ms"] / ours["median_ms"]}
    log(f"  naive {_fmt(naive['median_ms'])} ms vs {backend} {_fmt(ours['median_ms'])} ms: {out['ratio']:.1f}x")
    return out


# --- newton against gpm -----------------------------------------------------------------------------------
def newton_vs_gpm(rows, kept) -> dict:
    """Per criterion: time and iteration ratios, and how far the two optima are apart."""
    out = {}
    for (backend, criterion) in sorted(kept):
        if backend != "gpm" or ("newton", criterion) not in kept:
            continue
        go, gt = kept[("gpm", criterion)]
        no, nt = kept[("newton", criterion)]
        common = sorted(set(go) & set(no))  # the steps both ran (gpm may stop early on its budget)
        rel = [abs(go[k][0] - no[k][0]) / max(1.0, abs(no[k][0])) for k in common
               if math.isfinite(go[k][0]) and math.isfinite(no[k][0])]
        tdev = [float(np.max(np.abs(gt[k] - nt[k]))) for k in common]
        gms = float(np.median([go[k][1] for k in common]) * 1e3) if common else None
        nms = float(np.median([no[k][1] for k in common]) * 1e3) if common else None
        git = [go[k][2] for k in common if go[k][2] is not None]
        nit = [no[k][2] for k in common if no[k][2] is not None]
        gi = float(np.mean(git)) if git else None
        ni = float(np.mean(nit)) if nit else None
        entry = {"steps_compared": len(common),
                 "gpm_median_ms": gms, "newton_median_ms": nms,
                 "time_ratio_gpm_over_newton": _ratio(gms, nms),
                 "gpm_iterations_mean": gi, "newton_iterations_mean": ni,
                 "iteration_ratio_gpm_over_newton": _ratio(gi, ni),
                 "max_relative_objective_difference": float(np.max(rel)) if rel else None,
                 "max_torque_difference": float(np.max(tdev)) if tdev else None}
        out[criterion] = entry
    return out


def _external_gpm_study(cfg, log):
    """studies.gpm_study.study() (issue 3: GPM iterations per starting point, beside Table 3), bounded."""
    try:
        from studies import gpm_study
    except ImportError:
        return None
    fn = getattr(gpm_study, "study", None)
    if not callable(fn):
        return None
    import inspect
    params = inspect.signature(fn).parameters
    steps = 30 if cfg.quick else 150
    kwargs = {}
    if "steps" in params:
        kwargs["steps"] = min(steps, cfg.steps)
    if "tolerances" in params:
        kwargs["tolerances"] = (1e-4, 1e-6, 1e-8)
    if "criteria" in params and cfg.quick:
        kwargs["criteria"] = ("paper",)
    log(f"gpm study: studies.gpm_study.study({', '.join(f'{k}={v!r}' for k, v in kwargs.items())})")
    t0 = perf()
    try:
        result = fn(**kwargs)
    except Exception as exc:  # noqa: BLE001
        return {"error": f"{type(exc).__name__}: {exc}"}
    out = _jsonable(result.to_dict() if hasattr(result, "to_dict") else result)
    if not isinstance(out, dict):
        out = {"result": out}
    out["call"] = f"studies.gpm_study.study(**{kwargs!r})"
    out["elapsed_s"] = perf() - t0
    return out


# ------------------------------------------------------------------------------------------------------
# HTTP
# ------------------------------------------------------------------------------------------------------
def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


class Server:
    """A uvicorn process serving api.app:app on 127.0.0.1; stopped (by its own pid) on exit."""

    def __init__(self, port: int | None = None, profile_path: str | None = None, workers: int = 1):
        self.port = port or free_port()
        self.profile_path = profile_path
        self.workers = workers
        self.proc = None

    def __enter__(self):
        import httpx
        cmd = [sys.executable]
        if self.profile_path:
            cmd += ["-m", "pyinstrument", "-r", "json", "-o", self.profile_path, "--interval", "0.0002"]
        cmd += ["-m", "uvicorn", "api.app:app", "--host", "127.0.0.1", "--port", str(self.port),
                "--log-level", "warning", "--no-access-log"]
        if self.workers > 1:
            cmd += ["--workers", str(self.workers)]
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parent.parent)
        env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
        self.stderr = open(os.devnull, "w") if not os.environ.get("BENCH_SERVER_LOG") else None
        self.proc = subprocess.Popen(cmd, cwd=root, env=env, stdout=subprocess.DEVNULL, stderr=self.stderr)
        deadline = perf() + 60
        url = f"{self.url}/healthz"
        while perf() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"uvicorn exited with code {self.proc.returncode} before serving")
            try:
                if httpx.get(url, timeout=1.0).status_code == 200:
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        self.__exit__(None, None, None)
        raise RuntimeError("uvicorn did not answer /healthz within 60 s")

    @property
    def url(self):
        return f"http://127.0.0.1:{self.port}"

    def __exit__(self, *exc):
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.terminate()
                try:
                    self.proc.wait(timeout=5)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait()
        if self.stderr is not None:
            self.stderr.close()
        return False


def process_cpu_seconds(pid: int) -> float | None:
    """User + system CPU time of a process (all its threads), from /proc; None where unavailable."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def server_cpu_per_request(server, client, n, bodies) -> dict:
    """Server CPU ms per request (robust to a loaded machine, unlike wall time), each endpoint alone."""
    out = {}
    for name in ("healthz", "allocate"):
        c0, p0 = process_cpu_seconds(server.proc.pid), time.process_time()
        for i in range(n):
            if name == "healthz":
                client.get("/healthz")
            else:
                client.post("/v1/allocate", json=bodies[i % len(bodies)])
        c1, p1 = process_cpu_seconds(server.proc.pid), time.process_time()
        out[name] = {"server_cpu_ms": None if c0 is None else 1e3 * (c1 - c0) / n,
                     "client_cpu_ms": 1e3 * (p1 - p0) / n}
    h, a = out["healthz"]["server_cpu_ms"], out["allocate"]["server_cpu_ms"]
    out["ratio"] = a / h if h and a else None
    out["requests"] = n
    return out


def healthz_handler_cost(n: int = 200) -> dict | None:
    """In-process cost of what /healthz does besides answering (api.service.installed_backends())."""
    try:
        from api.service import installed_backends as discover
    except ImportError:
        return None
    discover()
    t0 = perf()
    for _ in range(n):
        discover()
    return {"installed_backends_ms": 1e3 * (perf() - t0) / n}


def allocate_body(traj: Trajectory, k: int, backend: str, criterion: str = "energy", warm_start=None) -> dict:
    s = traj.states
    body = {"robot": PAPER_ROBOT,
            "state": {"steering": s.steering[k].tolist(), "joint_velocity": s.joint_velocity[k].tolist()},
            "wrench": s.wrench[k].tolist(), "criterion": criterion, "backend": backend}
    if warm_start is not None:
        body["warm_start"] = list(warm_start)
    return body


def batch_body(traj: Trajectory, steps, backend: str, criterion: str = "energy") -> dict:
    """A /v1/allocate/batch body: one robot, many states and wrenches, solved in order."""
    s = traj.states
    return {"robot": PAPER_ROBOT, "criterion": criterion, "backend": backend,
            "items": [{"state": {"steering": s.steering[k].tolist(), "joint_velocity": s.joint_velocity[k].tolist()},
                       "wrench": s.wrench[k].tolist()} for k in steps]}


def _check_allocation(resp, where):
    if resp.status_code != 200:
        raise RuntimeError(f"{where}: HTTP {resp.status_code}: {resp.text[:300]}")


def http_sequential(client, url, n, bodies, healthz_url):
    """Concurrency 1, alternating /healthz and /v1/allocate so that both see the same conditions."""
    alloc_t, health_t = [], []
    failures = 0
    start = perf()
    for i in range(n):
        t0 = perf()
        r = client.get(healthz_url)
        t1 = perf()
        if r.status_code != 200:
            failures += 1
        health_t.append(t1 - t0)
        t0 = perf()
        r = client.post(url, json=bodies[i % len(bodies)])
        t1 = perf()
        if r.status_code != 200:
            failures += 1
        alloc_t.append(t1 - t0)
    wall = perf() - start
    return alloc_t, health_t, failures, wall


async def _http_concurrent(base, path, n, concurrency, bodies):
    import httpx
    limits = httpx.Limits(max_connections=concurrency, max_keepalive_connections=concurrency)
    times, failures = [], 0
    counter = iter(range(n))
    async with httpx.AsyncClient(base_url=base, limits=limits, timeout=60.0) as client:
        async def worker():
            nonlocal failures
            for i in counter:
                t0 = perf()
                if bodies is None:
                    r = await client.get(path)
                else:
                    r = await client.post(path, json=bodies[i % len(bodies)])
                times.append(perf() - t0)
                if r.status_code != 200:
                    failures += 1
        # warm the connections
        await asyncio.gather(*(client.get("/healthz") for _ in range(concurrency)))
        start = perf()
        await asyncio.gather(*(worker() for _ in range(concurrency)))
        wall = perf() - start
    return times, failures, wall


def http_concurrent(base, path, n, concurrency, bodies=None):
    return asyncio.run(_http_concurrent(base, path, n, concurrency, bodies))


def _probe_batch_schema(client, url, traj, backend):
    """The batch endpoint's body shape: try the likely layouts, keep the first the server accepts."""
    steps = [0, 1]
    candidates = [batch_body(traj, steps, backend)]
    s = traj.states
    states = [{"steering": s.steering[k].tolist(), "joint_velocity": s.joint_velocity[k].tolist()} for k in steps]
    wrenches = [s.wrench[k].tolist() for k in steps]
    candidates.append({"robot": PAPER_ROBOT, "criterion": "energy", "backend": backend,
                       "states": states, "wrenches": wrenches})
    candidates.append({"robot": PAPER_ROBOT, "criterion": "energy", "backend": backend,
                       "requests": [{"state": st, "wrench": w} for st, w in zip(states, wrenches)]})
    candidates.append({"robot": PAPER_ROBOT, "criterion": "energy", "backend": backend,
                       "steps": [{"state": st, "wrench": w} for st, w in zip(states, wrenches)]})
    last = None
    for body in candidates:
        r = client.post(url, json=body)
        if r.status_code == 200:
            key = next(k for k in body if k not in ("robot", "criterion", "backend"))
            return key
        last = r
    raise RuntimeError(f"/v1/allocate/batch rejected every body layout tried; last: HTTP "
                       f"{last.status_code}: {last.text[:300]}")


def _batch_request(traj, steps, backend, layout):
    s = traj.states
    states = [{"steering": s.steering[k].tolist(), "joint_velocity": s.joint_velocity[k].tolist()} for k in steps]
    wrenches = [s.wrench[k].tolist() for k in steps]
    body = {"robot": PAPER_ROBOT, "criterion": "energy", "backend": backend}
    if layout == "states":
        body.update(states=states, wrenches=wrenches)
    else:
        body[layout] = [{"state": st, "wrench": w} for st, w in zip(states, wrenches)]
    return body


def bench_http(cfg: Config, traj: Trajectory, report: dict, log) -> dict:
    import httpx
    backend = cfg.http_backend
    n = cfg.requests
    nbodies = min(len(traj.states), 500)
    bodies = [allocate_body(traj, k, backend) for k in range(nbodies)]
    out = {"backend": backend, "criterion": "energy", "requests": n, "server": "uvicorn api.app:app, 1 worker, "
           "127.0.0.1, --no-access-log; client httpx on the same machine", "concurrency": {}}
    log(f"http: uvicorn on 127.0.0.1, {n} requests per measurement, backend {backend}")
    with Server() as server:
        base = server.url
        with httpx.Client(base_url=base, timeout=60.0) as client:
            r = client.post("/v1/allocate", json=bodies[0])
            _check_allocation(r, "/v1/allocate")
            for _ in range(30):  # warm-up: imports, backend set-up, connection
                client.get("/healthz")
                client.post("/v1/allocate", json=bodies[_ % nbodies])
            at, ht, fails, wall = http_sequential(client, "/v1/allocate", n, bodies, "/healthz")
            a, h = summarize(at), summarize(ht)
            out["concurrency"]["1"] = {"allocate": a, "healthz": h, "failures": fails,
                                       "allocate_throughput_rps": len(at) / sum(at),
                                       "healthz_throughput_rps": len(ht) / sum(ht)}
            out["ratio_p50"] = a["median_ms"] / h["median_ms"]
            out["ratio_p99"] = a["p99_ms"] / h["p99_ms"]
            log(f"  c=1: allocate p50 {_fmt(a['median_ms'])} ms p99 {_fmt(a['p99_ms'])} ms; healthz p50 "
                f"{_fmt(h['median_ms'])} ms: {out['ratio_p50']:.2f}x")
            cpu = server_cpu_per_request(server, client, max(n // 2, 10), bodies)
            out["server_cpu"] = cpu
            out["healthz_handler"] = healthz_handler_cost()
            if cpu["ratio"] is not None:
                log(f"  server CPU per request: allocate {_fmt(cpu['allocate']['server_cpu_ms'])} ms, healthz "
                    f"{_fmt(cpu['healthz']['server_cpu_ms'])} ms: {cpu['ratio']:.2f}x")
            # concurrency 16
            conc = 16
            ht16, hf16, hw16 = http_concurrent(base, "/healthz", n, conc)
            at16, af16, aw16 = http_concurrent(base, "/v1/allocate", n, conc, bodies)
            a16, h16 = summarize(at16), summarize(ht16)
            out["concurrency"][str(conc)] = {"allocate": a16, "healthz": h16, "failures": af16 + hf16,
                                             "allocate_throughput_rps": len(at16) / aw16,
                                             "healthz_throughput_rps": len(ht16) / hw16,
                                             "ratio_p50": a16["median_ms"] / h16["median_ms"]}
            log(f"  c=16: allocate p50 {_fmt(a16['median_ms'])} ms p99 {_fmt(a16['p99_ms'])} ms, "
                f"{len(at16) / aw16:.0f} req/s; healthz {len(ht16) / hw16:.0f} req/s")
            # batch
            out["batch"] = bench_batch(cfg, traj, client, backend, log, server)
    return out


def bench_batch(cfg, traj, client, backend, log, server=None):
    from allocator.interface import allocate
    try:
        layout = _probe_batch_schema(client, "/v1/allocate/batch", traj, backend)
    except Exception as exc:  # noqa: BLE001
        log(f"  batch: {exc}")
        return {"error": str(exc)}
    size = cfg.batch_size
    steps = list(range(1, size + 1))
    body = _batch_request(traj, steps, backend, layout)
    robot, s = traj.robot, traj.states
    batch_t, inproc_t, batch_cpu, inproc_cpu, inproc_calls = [], [], [], [], []
    r = client.post("/v1/allocate/batch", json=body)  # warm-up
    _check_allocation(r, "/v1/allocate/batch")
    pid = server.proc.pid if server is not None else None
    for _ in range(cfg.batch_repeats):
        c0 = process_cpu_seconds(pid) if pid else None
        t0 = perf()
        r = client.post("/v1/allocate/batch", json=body)
        batch_t.append((perf() - t0) / size)
        c1 = process_cpu_seconds(pid) if pid else None
        if c0 is not None and c1 is not None:
            batch_cpu.append((c1 - c0) / size)
        _check_allocation(r, "/v1/allocate/batch")
        prev = None
        p0 = time.process_time()
        w0 = perf()
        for k in steps:  # the same allocations in process, chained the same way
            t0 = perf()
            res = allocate(robot, steering=s.steering[k], wrench=s.wrench[k], joint_velocity=s.joint_velocity[k],
                           criterion="energy", backend=backend, warm_start=prev)
            inproc_calls.append(perf() - t0)
            prev = res.torques
        # like the batch: the whole loop's wall time over its size (descheduled time included in both; the
        # median of single calls would leave it out and flatter the in-process side on a loaded machine)
        inproc_t.append((perf() - w0) / size)
        inproc_cpu.append((time.process_time() - p0) / size)
    b, i = summarize(batch_t), summarize(inproc_t)
    out = {"layout": layout, "batch_size": size, "repeats": cfg.batch_repeats,
           "per_allocation": b, "inprocess": i, "inprocess_single_calls": summarize(inproc_calls),
           "ratio": b["median_ms"] / i["median_ms"],
           "method": "median over repeats of (one batch request's wall time / items) against (the same "
                     "allocations chained in one in-process loop: its wall time / items)"}
    if batch_cpu:
        sc, ic = float(np.median(batch_cpu)) * 1e3, float(np.median(inproc_cpu)) * 1e3
        out["cpu_per_allocation_ms"] = {"server_batch": sc, "inprocess": ic, "ratio": sc / ic if ic else None}
        log(f"  batch CPU per allocation: server {_fmt(sc)} ms vs in process {_fmt(ic)} ms")
    log(f"  batch of {size}: {_fmt(b['median_ms'])} ms per allocation vs {_fmt(i['median_ms'])} ms in process: "
        f"{out['ratio']:.2f}x")
    return out


# ------------------------------------------------------------------------------------------------------
# scaling
# ------------------------------------------------------------------------------------------------------
def polygon_robot(n: int, radius: float = 0.35):
    """A regular n-gon of the paper's PCWs (5 kg, r = 0.05 m, b = 0.046 m) on a 52 kg platform."""
    from allocator.robot import build_robot
    angles = 2 * np.pi * np.arange(n) / n + np.pi / 4
    wheels = [{"x": float(radius * np.cos(a)), "y": float(radius * np.sin(a)), "radius": 0.05, "offset": 0.046,
               "mass": 5.0, "rolling_inertia": 0.002, "steering_inertia": 0.01} for a in angles]
    return build_robot({"name": f"polygon-{n}", "wheels": wheels,
                        "platform": {"mass": 52.0, "inertia": 52.0 * (2 * radius) ** 2 / 6.0},
                        "traction": {"rolling_coulomb": 0.6, "steering_coulomb": 0.5663, "viscous": 0.0}})


def bench_scaling(cfg: Config, report: dict, log) -> dict:
    from allocator.trajectory import trajectory_states
    specs = installed_backends()
    names = [b for b in (cfg.backends or list(specs)) if b in specs and "energy" in specs[b].criteria]
    out = {"criterion": "energy", "wheels": cfg.wheels, "steps": cfg.scaling_steps,
           "robots": "regular polygons of radius 0.35 m, the paper's PCWs, paper trajectory (Eq. 41)",
           "results": [], "growth": {}}
    log(f"scaling: n = {cfg.wheels}, {len(names)} backends, {cfg.scaling_steps} steps each (energy)")
    budget = cfg.budget / 2
    for n in cfg.wheels:
        robot = polygon_robot(n)
        states = trajectory_states(robot)
        start = len(states) // 4  # in motion, away from the rest at t = 0
        steps = range(start, min(start + cfg.scaling_steps + 1, len(states)))
        for backend in names:
            row, _, _ = run_trajectory(robot, states, backend, "energy", steps, budget)
            row["wheels"] = n
            out["results"].append(row)
        log(f"  n={n:>2}: " + ", ".join(f"{r['backend']} {_fmt(r['median_ms'])}" for r in out["results"]
                                        if r["wheels"] == n))
    for backend in names:
        pts = [(r["wheels"], r["median_ms"]) for r in out["results"]
               if r["backend"] == backend and r["median_ms"] and r["errors"] == 0]
        out["growth"][backend] = growth(pts)
    return out


def growth(points) -> dict:
    """Log-log slope of median time against n (all points, and n >= 8), and a phrase for it."""
    if len(points) < 2:
        return {"exponent": None, "exponent_large_n": None, "phrase": "not enough points"}
    n = np.log([p[0] for p in points])
    t = np.log([p[1] for p in points])
    slope = float(np.polyfit(n, t, 1)[0])
    big = [(a, b) for a, b in points if a >= 8]
    slope_big = float(np.polyfit(np.log([p[0] for p in big]), np.log([p[1] for p in big]), 1)[0]) \
        if len(big) >= 2 else None
    s = slope_big if slope_big is not None else slope
    first, last = points[0], points[-1]
    factor = last[1] / first[1]
    if s < 0.15:
        shape = "flat: per-call overhead dominates"
    elif s < 0.6:
        shape = f"sublinear, about n^{s:.1f}"
    elif s < 1.3:
        shape = f"about linear, n^{s:.1f}"
    elif s < 1.75:
        shape = f"superlinear, n^{s:.1f}"
    elif s < 2.3:
        shape = f"about quadratic, n^{s:.1f}"
    else:
        shape = f"steeply, n^{s:.1f}"
    peak = max(points, key=lambda p: p[1])
    if peak[1] > 3 * max(first[1], last[1]):
        shape = f"irregular, peak {peak[1]:.3g} ms at n={peak[0]} (iteration counts vary with the geometry)"
    phrase = f"{shape}; x{factor:.1f} from n={first[0]} to n={last[0]}"
    return {"exponent": slope, "exponent_large_n": slope_big, "factor": factor, "phrase": phrase}


def scaling_plot(section: dict, path: str) -> str:
    """Median time per allocate() call against n, one line per backend (qpsolvers ones dashed)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(9.0, 5.0), dpi=120)
    backends = sorted({r["backend"] for r in section["results"]}, key=lambda b: (b.startswith("qpsolvers:"), b))
    colors = plt.get_cmap("tab20").colors
    for i, b in enumerate(backends):
        rows = sorted((r for r in section["results"] if r["backend"] == b and r["median_ms"]),
                      key=lambda r: r["wheels"])
        if not rows:
            continue
        ax.plot([r["wheels"] for r in rows], [r["median_ms"] for r in rows], marker="o", ms=4, lw=1.6,
                ls="--" if b.startswith("qpsolvers:") else "-",
                color=colors[(2 * i) % 20 if i < 10 else (2 * i + 1) % 20], label=b)
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xticks(section["wheels"])
    ax.set_xticklabels([str(w) for w in section["wheels"]])
    ax.set_xlabel("number of wheels n (2n joints)")
    ax.set_ylabel("median time per allocate() call [ms]")
    ax.set_title("Allocation cost against robot size (energy criterion, warm-started, paper trajectory)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


# ------------------------------------------------------------------------------------------------------
# targets, profiles
# ------------------------------------------------------------------------------------------------------
def evaluate_targets(report: dict) -> list:
    values = {}
    ip = report.get("inprocess") or {}
    rat = ip.get("ratios", {})
    if "osqp_overhead" in rat:
        values["osqp_overhead"] = rat["osqp_overhead"]["ratio"]
    if "naive_cvxpy_speedup" in rat:
        values["naive_cvxpy_speedup"] = rat["naive_cvxpy_speedup"]["ratio"]
    http = report.get("http") or {}
    if "ratio_p50" in http:
        values["http_vs_healthz_p50"] = http["ratio_p50"]
    if isinstance(http.get("batch"), dict) and "ratio" in http["batch"]:
        values["batch_vs_inprocess"] = http["batch"]["ratio"]
    out = []
    for key, (desc, op, target) in TARGETS.items():
        if key not in values:
            continue
        v = values[key]
        met = v <= target if op == "<=" else v >= target
        out.append({"name": key, "description": desc, "value": v, "target": f"{op} {target:g}", "met": bool(met)})
    return out


def run_profiles(cfg: Config, report: dict, traj: Trajectory | None, log) -> dict:
    """Profile the code path behind each missed target (or every target with --profile always)."""
    if cfg.profile == "never":
        return {}
    wanted = {t["name"] for t in report.get("targets", []) if cfg.profile == "always" or not t["met"]}
    if not wanted:
        return {}
    from allocator.interface import allocate
    profiles = {}
    steps = range(1, min(len(traj.states), 60 if cfg.quick else 400)) if traj else range(0)

    def loop(backend):
        def fn():
            prev = None
            s = traj.states
            for k in steps:
                res = allocate(traj.robot, steering=s.steering[k], wrench=s.wrench[k],
                               joint_velocity=s.joint_velocity[k], criterion="energy", backend=backend,
                               warm_start=prev)
                prev = res.torques
        return fn

    if "osqp_overhead" in wanted and traj:
        log("profile: allocate(backend='osqp') along the trajectory")
        loop("osqp")()  # warm
        profiles["osqp_overhead"] = profile_call(loop("osqp"), "osqp_overhead", cfg)
    if "naive_cvxpy_speedup" in wanted and traj:
        backend = report["inprocess"].get("fastest_energy_backend")
        log(f"profile: allocate(backend={backend!r}) along the trajectory")
        profiles["naive_cvxpy_speedup"] = profile_call(loop(backend), "fastest_energy", cfg)
    if wanted & {"http_vs_healthz_p50", "batch_vs_inprocess"} and traj:
        log("profile: the uvicorn server under pyinstrument while serving /v1/allocate")
        profiles["http"] = profile_server(cfg, traj, wanted, log)
    return profiles


def profile_server(cfg: Config, traj: Trajectory, wanted, log) -> dict:
    """The uvicorn process under pyinstrument while it serves /v1/allocate and /healthz.

    pyinstrument samples the server's main thread (the event loop: HTTP parsing, middleware, routing,
    dependency resolution, request validation, response serialisation, and the waits for the thread pool
    where sync endpoints and sync dependencies run). Reported per request, by function, cumulative.
    """
    import tempfile

    import httpx
    tmp = Path(tempfile.mkdtemp(prefix="bench-profile-"))
    out = {"label": "http_server"}
    n = min(cfg.requests, 300 if cfg.quick else 1000)
    bodies = [allocate_body(traj, k, cfg.http_backend) for k in range(min(len(traj.states), 500))]
    for endpoint in ("/v1/allocate", "/healthz"):
        path = tmp / f"server{endpoint.replace('/', '_')}.json"
        try:
            with Server(profile_path=str(path)) as server, httpx.Client(base_url=server.url, timeout=60) as client:
                for i in range(n):
                    if endpoint == "/healthz":
                        client.get(endpoint)
                    else:
                        client.post(endpoint, json=bodies[i % len(bodies)])
        except Exception as exc:  # noqa: BLE001
            out[endpoint] = {"error": f"{type(exc).__name__}: {exc}"}
            continue
        for _ in range(100):
            if path.exists() and path.stat().st_size > 0:
                break
            time.sleep(0.1)
        try:
            tree = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            out[endpoint] = {"error": f"no profile written: {exc}"}
            continue
        if cfg.profile_dir:
            Path(cfg.profile_dir).mkdir(parents=True, exist_ok=True)
            (Path(cfg.profile_dir) / path.name).write_text(path.read_text())
        out[endpoint] = request_path_profile(tree["root_frame"], n)
    return out


def request_path_profile(root: dict, requests: int, top: int = 18) -> dict:
    """Per-request wall time (ms) of each function under uvicorn's run_asgi, counted once per path.

    Pass-through frames (middleware layers whose time is all in one child) are left out, so that what
    remains are the places where the time splits: parsing, dependencies, the endpoint, serialisation.
    """
    cumulative: dict[str, float] = {}
    through: dict[str, float] = {}
    total = 0.0

    def walk(frame, stack, inside):
        nonlocal total
        fn = frame.get("function", "")
        key = f"{fn} ({frame.get('file_path_short', '')}:{frame.get('line_no', '')})"
        children = frame.get("children", ())
        if not inside and fn.endswith("run_asgi"):
            inside = True
            total += frame["time"]
        if inside and key not in stack:
            cumulative[key] = cumulative.get(key, 0.0) + frame["time"]
            biggest = max((c["time"] for c in children), default=0.0)
            if biggest >= 0.97 * frame["time"]:
                through[key] = through.get(key, 0.0) + frame["time"]
        for child in children:
            walk(child, stack | {key}, inside)

    walk(root, frozenset(), False)
    ranked = sorted(cumulative.items(), key=lambda kv: -kv[1])
    interesting = [(k, v) for k, v in ranked if not k.startswith("[") and v >= 0.01 * total
                   and through.get(k, 0.0) < 0.9 * v][:top]
    return {"requests": requests, "request_path_ms_per_request": 1e3 * total / max(requests, 1),
            "functions": [{"function": k, "ms_per_request": 1e3 * v / max(requests, 1),
                           "share": v / total if total else 0.0} for k, v in interesting]}


# ------------------------------------------------------------------------------------------------------
# output
# ------------------------------------------------------------------------------------------------------
def _fmt(v, digits=3):
    if v is None:
        return "-"
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    if abs(v) >= 100:
        return f"{v:.0f}"
    if abs(v) >= 10:
        return f"{v:.1f}"
    return f"{v:.{digits}f}"


def _ratio(a, b):
    if a is None or b is None or b == 0:
        return None
    return a / b


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.floating,)):
        obj = float(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if hasattr(obj, "_asdict"):
        return _jsonable(obj._asdict())
    if hasattr(obj, "__dataclass_fields__"):
        from dataclasses import asdict
        return _jsonable(asdict(obj))
    if isinstance(obj, (str, int, float, bool)) or obj is None:
        return obj
    return str(obj)


def tables(report: dict) -> str:
    """The plain-text tables printed to stdout (and reused in markdown)."""
    return "\n".join(_md_tables(report, markdown=False))


def _table(header, rows, markdown):
    if markdown:
        lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
        lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
        return lines
    widths = [max(len(str(h)), *(len(str(r[i])) for r in rows)) if rows else len(str(h))
              for i, h in enumerate(header)]
    lines = ["  ".join(str(h).rjust(w) for h, w in zip(header, widths)),
             "  ".join("-" * w for w in widths)]
    lines += ["  ".join(str(c).rjust(w) for c, w in zip(r, widths)) for r in rows]
    return lines


def _md_tables(report: dict, markdown: bool) -> list:
    out = []
    h = (lambda t: f"### {t}\n") if markdown else (lambda t: f"\n== {t} ==")
    ip = report.get("inprocess")
    if ip:
        out.append(h(f"In process: paper trajectory ({ip['steps_requested']} steps requested), warm-started, "
                     f"time per allocate() call"))
        rows = [(r["backend"], r["criterion"], r["n"], _fmt(r["median_ms"]), _fmt(r["p99_ms"]),
                 _fmt(r["backend_solve_median_ms"]),
                 _fmt(r["iterations_mean"], 2) if r["iterations_mean"] is not None else "-",
                 _statuses(r["statuses"]) + (f" err={r['errors']}" if r["errors"] else ""))
                for r in ip["results"]]
        out += _table(["backend", "criterion", "n", "median ms", "p99 ms", "solve ms", "iters", "status"],
                      rows, markdown)
        out.append("")
        rat = ip.get("ratios", {})
        rrows = []
        if "osqp_overhead" in rat:
            o = rat["osqp_overhead"]
            rrows.append(("our osqp / bare osqp", _fmt(o["ratio"], 2) + "x",
                          f"{_fmt(o.get('ours', {}).get('median_ms'))} vs "
                          f"{_fmt(o.get('bare', {}).get('median_ms'))} ms",
                          "<= 1.5x"))
            if "ratio_allocate" in o:
                rrows.append(("  allocate() end to end (+ model, validation) / bare osqp",
                              _fmt(o["ratio_allocate"], 2) + "x",
                              f"{_fmt(o['allocate']['median_ms'])} vs {_fmt(o['bare']['median_ms'])} ms", "-"))
            cc = o.get("cross_check")
            if cc:
                rrows.append(("  cross-check: own lifting, alternating order", _fmt(cc["ratio"], 2) + "x",
                              f"{_fmt(cc['ours']['median_ms'])} vs {_fmt(cc['bare']['median_ms'])} ms", "-"))
        if "naive_cvxpy_speedup" in rat:
            o = rat["naive_cvxpy_speedup"]
            rrows.append((f"cvxpy rebuilt / {o['backend']}", _fmt(o["ratio"], 1) + "x",
                          f"{_fmt(o['naive']['median_ms'])} vs {_fmt(o['ours']['median_ms'])} ms", ">= 50x"))
        for crit, o in rat.get("newton_vs_gpm", {}).items():
            rrows.append((f"gpm / newton ({crit})", _fmt(o["time_ratio_gpm_over_newton"], 2) + "x time, "
                          + _fmt(o["iteration_ratio_gpm_over_newton"], 1) + "x iters",
                          f"{_fmt(o['gpm_median_ms'])} vs {_fmt(o['newton_median_ms'])} ms; "
                          f"max rel. objective diff {_sci(o['max_relative_objective_difference'])}", "-"))
        if rrows:
            out.append(h("In-process ratios (side by side)"))
            out += _table(["ratio", "value", "medians", "target"], rrows, markdown)
            out.append("")
    study = (ip or {}).get("gpm_study")
    if study and "criteria" in study:
        out.append(h(f"GPM iterations per step by starting point ({study['steps']} steps, tolerance "
                     f"{study['tolerance']:g}; studies.gpm_study)"))
        rows = []
        for crit, c in study["criteria"].items():
            for start, g in c.get("gpm", {}).items():
                nw = c.get("newton", {}).get(start, {})
                rows.append((crit, start, _fmt(study.get("paper_table3", {}).get(start), 2),
                             _fmt(g["iterations"]["mean"], 2), g["iterations"]["max"],
                             _fmt(nw.get("iterations", {}).get("mean"), 2), nw.get("iterations", {}).get("max", "-"),
                             _sci(g.get("max_rel_objective_gap"))))
        out += _table(["criterion", "start", "paper Table 3", "gpm mean", "gpm max", "newton mean", "newton max",
                       "gpm max rel. gap"], rows, markdown)
        out.append("")
    http = report.get("http")
    if http and "concurrency" in http:
        out.append(h(f"HTTP: uvicorn on 127.0.0.1, backend {http['backend']}, {http['requests']} requests each"))
        rows = []
        for c, d in http["concurrency"].items():
            for ep in ("allocate", "healthz"):
                s = d[ep]
                rows.append((c, "/v1/allocate" if ep == "allocate" else "/healthz", s["n"], _fmt(s["median_ms"]),
                             _fmt(s["p99_ms"]), f"{d[ep + '_throughput_rps']:.0f}", d["failures"]))
        out += _table(["concurrency", "endpoint", "n", "p50 ms", "p99 ms", "req/s", "failures"], rows, markdown)
        out.append("")
        b = http.get("batch", {})
        rrows = [("/v1/allocate p50 / /healthz p50 (c=1)", _fmt(http["ratio_p50"], 2) + "x", "<= 1.5x")]
        cpu = http.get("server_cpu") or {}
        if cpu.get("ratio"):
            rrows.append(("server CPU per request: /v1/allocate / /healthz",
                          f"{_fmt(cpu['ratio'], 2)}x ({_fmt(cpu['allocate']['server_cpu_ms'])} vs "
                          f"{_fmt(cpu['healthz']['server_cpu_ms'])} ms)", "-"))
        hh = http.get("healthz_handler") or {}
        if hh.get("installed_backends_ms") is not None:
            rrows.append(("/healthz's own work (installed_backends(), in process)",
                          f"{_fmt(hh['installed_backends_ms'])} ms", "-"))
        if "16" in http["concurrency"]:
            rrows.append(("/v1/allocate p50 / /healthz p50 (c=16)",
                          _fmt(http["concurrency"]["16"]["ratio_p50"], 2) + "x", "-"))
        if "ratio" in b:
            rrows.append((f"batch of {b['batch_size']} per allocation / in process",
                          f"{_fmt(b['ratio'], 2)}x ({_fmt(b['per_allocation']['median_ms'])} vs "
                          f"{_fmt(b['inprocess']['median_ms'])} ms)", "<= 2x"))
            bc = b.get("cpu_per_allocation_ms") or {}
            if bc.get("ratio"):
                rrows.append(("CPU per allocation: server batch / in process",
                              f"{_fmt(bc['ratio'], 2)}x ({_fmt(bc['server_batch'])} vs {_fmt(bc['inprocess'])} ms)",
                              "-"))
        elif "error" in b:
            rrows.append(("batch", b["error"][:80], "<= 2x"))
        out += _table(["ratio", "value", "target"], rrows, markdown)
        out.append("")
    sc = report.get("scaling")
    if sc:
        out.append(h(f"Scaling: median [p99] ms per allocate() call against wheels n (energy, {sc['steps']} steps)"))
        backends = sorted({r["backend"] for r in sc["results"]})
        rows = []
        for b in backends:
            cells = []
            for n in sc["wheels"]:
                r = next((r for r in sc["results"] if r["backend"] == b and r["wheels"] == n), None)
                cells.append("-" if r is None or r["median_ms"] is None else
                             f"{_fmt(r['median_ms'])} [{_fmt(r['p99_ms'])}]" + ("*" if r["errors"] else ""))
            g = sc["growth"].get(b, {})
            rows.append((b, *cells, g.get("phrase", "")))
        out += _table(["backend", *[f"n={n}" for n in sc["wheels"]], "growth"], rows, markdown)
        out.append("")
    targets = report.get("targets")
    if targets:
        out.append(h("Targets"))
        rows = [(t["name"], _fmt(t["value"], 2), t["target"], "met" if t["met"] else "MISSED") for t in targets]
        out += _table(["target", "value", "goal", ""], rows, markdown)
        out.append("")
    return out


def _statuses(st):
    return ",".join(f"{k}={v}" for k, v in sorted(st.items())) if st else "-"


def _sci(v):
    return "-" if v is None else f"{v:.1e}"


BEGIN, END = "<!-- bench:begin (generated by pcw-allocator bench --markdown; edit outside) -->", "<!-- bench:end -->"


def markdown_block(report: dict) -> str:
    """The generated part of docs/benchmarks.md: machine, tables, targets, profile summaries."""
    meta = report["meta"]
    m = meta["machine"]
    lines = [BEGIN, "",
             f"Generated by `{meta['command']}` at {m['time_start']} ({meta['elapsed_s']:.0f} s).", "",
             "**Machine**", "",
             f"- CPU: {m['cpu_model']}, {m['nproc']} cores (`nproc`)",
             f"- Python {m['python']} ({m['implementation']}), {m['platform']}",
             "- " + ", ".join(f"{k} {v}" for k, v in m["versions"].items()),
             f"- load average (1, 5, 15 min) at start {m['loadavg_start']}, at end {meta.get('loadavg_end')}", ""]
    lines += _md_tables(report, markdown=True)
    if report.get("scaling") and meta.get("plot"):
        lines += [f"![cost per allocation against wheels]({os.path.relpath(meta['plot'], 'docs')})", ""]
    profiles = report.get("profiles") or {}
    if profiles:
        lines += ["### Profiles (pyinstrument) of the missed targets", ""]
    for name, prof in profiles.items():
        if prof.get("cumulative"):
            lines.append(f"**{name}** ({prof['label']}, {prof['total_s']:.2f} s sampled): "
                         "cumulative share, project code")
            lines.append("")
            lines += [f"- {row['share'] * 100:.1f}% `{row['function']}`" for row in prof["cumulative"][:12]]
            lines.append("")
        for endpoint, ep in prof.items():
            if isinstance(ep, dict) and "functions" in ep:
                lines.append(f"**{name} {endpoint}**: {ep['request_path_ms_per_request']:.3f} ms per request in "
                             f"the server's event loop ({ep['requests']} requests); where it splits:")
                lines.append("")
                lines += [f"- {row['ms_per_request']:.3f} ms `{row['function']}`" for row in ep["functions"][:14]]
                lines.append("")
    lines.append(END)
    return "\n".join(lines)


def markdown_report(report: dict, existing: str | None = None) -> str:
    """docs/benchmarks.md: the generated block replaces the old one; text outside it is kept."""
    from .docblocks import splice
    block = markdown_block(report)
    spliced = splice(existing, BEGIN, END, block) if existing else None
    return spliced if spliced is not None else "# Benchmarks\n\n" + block + "\n"


# ------------------------------------------------------------------------------------------------------
# entry point
# ------------------------------------------------------------------------------------------------------
def bench(cfg: Config, log=None, command: str = "pcw-allocator bench") -> dict:
    """Run the configured sections; the report as a JSON-serialisable dict."""
    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    t_start = perf()
    report = {"meta": {"command": command, "quick": cfg.quick, "sections": cfg.sections,
                       "machine": machine_info(), "targets": {k: f"{op} {v:g}" for k, (_, op, v) in TARGETS.items()}}}
    traj = None
    if "inprocess" in cfg.sections or "http" in cfg.sections:
        traj = Trajectory()
    if "inprocess" in cfg.sections:
        report["inprocess"] = bench_inprocess(cfg, traj, report, log)
    if "http" in cfg.sections:
        try:
            report["http"] = bench_http(cfg, traj, report, log)
        except Exception as exc:  # noqa: BLE001 - an absent or broken service is reported, not fatal
            log(f"http: skipped: {type(exc).__name__}: {exc}")
            report["http"] = {"error": f"{type(exc).__name__}: {exc}"}
    if "scaling" in cfg.sections:
        report["scaling"] = bench_scaling(cfg, report, log)
        if cfg.plot:
            report["meta"]["plot"] = scaling_plot(report["scaling"], cfg.plot)
    report["targets"] = evaluate_targets(report)
    report["profiles"] = run_profiles(cfg, report, traj, log)
    try:
        report["meta"]["loadavg_end"] = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        pass
    report["meta"]["elapsed_s"] = perf() - t_start
    return _jsonable(report)


def run(args) -> int:
    cfg = Config(args)
    if getattr(args, "render", None):
        report = json.loads(Path(args.render).read_text())
        if cfg.plot and report.get("scaling"):
            report["meta"]["plot"] = scaling_plot(report["scaling"], cfg.plot)
    else:
        argv = sys.argv[1:] if "bench" in sys.argv[1:2] else ["bench"]
        report = bench(cfg, command="pcw-allocator " + " ".join(argv))
    print(tables(report))
    for name, prof in report.get("profiles", {}).items():
        print(f"\n== profile: {name} ==")
        if prof.get("cumulative"):
            print("  cumulative (project code):")
            for row in prof["cumulative"][:10]:
                print(f"  {row['share'] * 100:5.1f}%  {row['function']}")
        if prof.get("self_time"):
            print("  self time:")
            for row in prof["self_time"][:8]:
                print(f"  {row['share'] * 100:5.1f}%  {row['function']}")
        for endpoint, ep in prof.items():
            if isinstance(ep, dict) and "functions" in ep:
                print(f"  {endpoint}: {ep['request_path_ms_per_request']:.3f} ms per request in the event loop; "
                      f"cumulative per request:")
                for row in ep["functions"][:12]:
                    print(f"  {row['ms_per_request']:7.3f} ms  {row['function']}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(report, indent=1, allow_nan=False))
    if getattr(args, "markdown", None):
        md = Path(args.markdown)
        md.parent.mkdir(parents=True, exist_ok=True)
        md.write_text(markdown_report(report, md.read_text() if md.exists() else None))
    return 0
