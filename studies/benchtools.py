"""What every benchmark section shares: timing summaries, side-by-side runs, targets, the machine.

A *target* is one number the project promises (issue 11's speed list), as a dict:

    {"name", "description", "value", "goal", "op" ("<=" or ">="), "met",
     "ours": <label>, "ours_median_ms", "ours_p99_ms",
     "reference": <label>, "reference_median_ms", "reference_p99_ms", "method"}

`value` is the ratio of the two medians (or an absolute number, then without a reference side); `met` is
None when the value could not be measured. Sections return their targets in a list under "targets"
(`target()` builds one); `pcw-allocator bench` collects them into its JSON's top-level `targets`.
"""

from __future__ import annotations

import math
import os
import platform
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

perf = time.perf_counter
OPS = ("<=", ">=")


# --- statistics ------------------------------------------------------------------------------------------
def summarize(seconds: Sequence[float]) -> dict:
    """n, median, p99, mean and min of durations given in seconds, reported in ms."""
    a = np.asarray(seconds, dtype=float) * 1e3
    if a.size == 0:
        return {"n": 0, "median_ms": None, "p99_ms": None, "mean_ms": None, "min_ms": None}
    return {"n": int(a.size), "median_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)),
            "mean_ms": float(a.mean()), "min_ms": float(a.min())}


def ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None or b == 0 else a / b


def side_by_side(calls: dict[str, Callable[[int], object]], items: Sequence[int], block: int = 1) -> dict:
    """Time every call on every item, in turn: `block` consecutive items per call, then the next call, the
    order of the calls rotating from one block to the next (the later of two back-to-back calls runs on
    warmer caches; a fixed order would bias the ratio). {name: [seconds per item]}."""
    names = list(calls)
    times: dict[str, list[float]] = {name: [] for name in names}
    for b, start in enumerate(range(0, len(items), block)):
        chunk = items[start:start + block]
        shift = b % len(names)
        for name in names[shift:] + names[:shift]:
            fn = calls[name]
            for k in chunk:
                t0 = perf()
                fn(k)
                times[name].append(perf() - t0)
    return times


# --- targets ---------------------------------------------------------------------------------------------
# issue 11's speed targets measured by the built-in sections: name -> (op, goal)
GOALS = {
    "step_vs_bare_daqp": ("<=", 1.0),  # issue 29 (replaces issue 11's step_vs_bare_osqp)
    "step_vs_cvxpygen": ("<=", 0.5),
    "naive_cvxpy_speedup": (">=", 300.0),  # issue 29 (issue 11: 100)
    "osqp_overhead": ("<=", 1.5),
    "step_p99_newton_ms": ("<=", 1.0),  # a 1 kHz control loop
    "step_p99_dual_ms": ("<=", 0.1),  # issue 29 (replaces step_p99_osqp_ms)
    "batch_allocations_per_s": (">=", 200_000.0),
    "dual_scaling_factor": ("<=", 2.0),  # max / min median of the dual's step from 2 to 32 casters
    "http_vs_naive_fastapi": ("<=", 1.0),  # issue 29 (replaces http_vs_healthz_p50)
    "batch_vs_inprocess": ("<=", 1.5),
}


def met(value: float | None, op: str, goal: float) -> bool | None:
    if op not in OPS:
        raise ValueError(f"op must be one of {OPS}, got {op!r}")
    if value is None or not math.isfinite(value):
        return None
    return bool(value <= goal) if op == "<=" else bool(value >= goal)


def target(name: str, value: float | None, description: str, *, goal: float | None = None, op: str | None = None,
           ours: tuple[str, dict] | None = None, reference: tuple[str, dict] | None = None,
           method: str = "", **extra) -> dict:
    """One target; `ours` and `reference` are (label, summarize() dict) of the two sides; goal and op
    default to GOALS[name]."""
    if goal is None or op is None:
        op, goal = GOALS[name]
    out = {"name": name, "description": description, "value": value, "goal": goal, "op": op,
           "met": met(value, op, goal)}
    for side, pair in (("ours", ours), ("reference", reference)):
        label, s = pair if pair is not None else (None, {})
        out[side] = label
        out[f"{side}_median_ms"] = s.get("median_ms")
        out[f"{side}_p99_ms"] = s.get("p99_ms")
    out["method"] = method
    out.update(extra)
    return out


def ratio_target(name: str, description: str, ours: tuple[str, dict], reference: tuple[str, dict], method: str,
                 **extra) -> dict:
    """A target of GOALS whose value is ours' median over the reference's (or the reverse for a speed-up,
    op ">=": the reference's median over ours); value_p99 is the same ratio of the p99s."""
    op = GOALS[name][0]
    o, r = ours[1].get("median_ms"), reference[1].get("median_ms")
    value = ratio(o, r) if op == "<=" else ratio(r, o)
    p99 = ratio(ours[1].get("p99_ms"), reference[1].get("p99_ms")) if op == "<=" else \
        ratio(reference[1].get("p99_ms"), ours[1].get("p99_ms"))
    return target(name, value, description, ours=ours, reference=reference, method=method, value_p99=p99,
                  **extra)


def not_measured(name: str, why: str, description: str = "") -> dict:
    """A target of GOALS that this run did not measure, and why."""
    return target(name, None, description, not_measured=why)


# --- the machine -----------------------------------------------------------------------------------------
VERSIONED = ("numpy", "scipy", "osqp", "clarabel", "cvxpy", "qpsolvers", "fastapi", "uvicorn", "httpx",
             "pydantic", "pyinstrument")


def loadavg() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def machine_info() -> dict:
    """Where the numbers came from: cores, CPU model, load, Python and library versions."""
    from importlib.metadata import PackageNotFoundError, version
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    versions = {}
    for dist in VERSIONED:
        try:
            versions[dist] = version(dist)
        except PackageNotFoundError:  # not installed: not listed
            pass
    return {"nproc": os.cpu_count(), "cpu_model": cpu, "python": platform.python_version(),
            "implementation": platform.python_implementation(), "platform": platform.platform(),
            "versions": versions, "loadavg_start": loadavg(),
            "time_start": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())}


# --- JSON ------------------------------------------------------------------------------------------------
def jsonable(obj):
    """obj with numpy values as Python numbers, tuples as lists and non-finite floats as None."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, (np.floating, float)):
        obj = float(obj)
        return obj if math.isfinite(obj) else None
    if isinstance(obj, (str, int, bool)) or obj is None:
        return obj
    raise TypeError(f"not JSON-serialisable: {type(obj).__name__}")
