"""Targeted corpora for the two reports of issue 26 that the class corpus (studies/fuzz_classes.py) did not
reproduce, built from the issue's descriptions:

- `failed_220` ("12 % above"): a 5-caster robot with one failed motor and joint velocities up to +-220 rad/s,
  where newton and gpm returned `optimal` 12 % above the convex backends' optimum. Five casters on a ring
  (jittered) or scattered; the failed motor any of the ten; the joint velocities those of a platform twist
  (q_dot = C xi, consistent with the wheels' kinematics) scaled so that the fastest joint turns at 120-250
  rad/s; the energy criteria (delta 0.01, 1e-3 and 0, energy_zone), limits 1-8 N m or narrower (0.2-2 N m);
  wrenches made by in-limit torques or at 0.3-0.99 of the reach along a direction.
- `barrier_nearly_failed` ("1.1 % above"): the barrier criteria (feasible_zone, energy_zone with delta 0.01
  and 0) on 3-6 casters with one to three nearly failed joints, each 1.5e-7 to 1e-2 N m wide (log-uniform)
  and asymmetric about zero, where daqp, osqp, quadprog and piqp returned `optimal, converged` up to
  1.1 % above clarabel's and cvxpy's optimum; wrenches made by torques inside the box, some at 0.9-0.999
  of the reach.

A case is studies.fuzz_classes.Case (plain data), keyed in a run by (corpus, seed).
"""

from __future__ import annotations

import numpy as np

from .fuzz_classes import Case, _wheels, constraint_matrix, max_wrench_scale

TARGETED = ("failed_220", "barrier_nearly_failed")
FAILED_220_CONFIGS = (("energy", 0.01), ("energy", 0.001), ("energy", 0.0), ("energy_zone", 0.01))
BARRIER_CONFIGS = (("feasible_zone", 0.01), ("energy_zone", 0.01), ("energy_zone", 0.0))


def _ring(rng: np.random.Generator, n: int) -> list[dict]:
    """n casters on a ring of radius 0.25-0.5 m, evenly spaced with a few degrees of jitter."""
    radius = float(rng.uniform(0.25, 0.5))
    a = np.arange(n) * 2 * np.pi / n + rng.uniform(0, 2 * np.pi) + rng.normal(0, 0.05, n)
    r, b = float(rng.uniform(0.04, 0.1)), float(rng.uniform(0.02, 0.06))
    return [{"x": float(radius * np.cos(t)), "y": float(radius * np.sin(t)), "radius": r, "offset": b,
             "mass": 3.0} for t in a]


def _in_box_wrench(rng: np.random.Generator, C: np.ndarray, lo: np.ndarray, up: np.ndarray,
                   shrink: tuple[float, float]) -> np.ndarray:
    """C^T t for t drawn inside the box, shrunk towards its centre by a factor in `shrink`."""
    mid, half = 0.5 * (lo + up), 0.5 * (up - lo)
    t = mid + rng.uniform(*shrink) * half * rng.uniform(-1, 1, lo.shape)
    return C.T @ t


def _reach_wrench(rng: np.random.Generator, C: np.ndarray, lo: np.ndarray, up: np.ndarray,
                  fraction: float) -> np.ndarray:
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    return fraction * max_wrench_scale(C, d, lo, up) * d


def failed_220_case(seed: int) -> Case:
    """Case `seed` of the `failed_220` corpus (module docstring)."""
    rng = np.random.default_rng([26, 220, seed])
    n = 5
    wheels = _ring(rng, n) if seed % 2 == 0 else _wheels(rng, n)
    criterion, delta = FAILED_220_CONFIGS[(seed // 2) % len(FAILED_220_CONFIGS)]
    steering = rng.uniform(-np.pi, np.pi, n)
    m = 2 * n
    scale = (1.0, 8.0) if rng.uniform() < 0.7 else (0.2, 2.0)
    upper, lower = rng.uniform(*scale, m), -rng.uniform(*scale, m)
    robot = {"name": f"fuzz26-failed220-{seed}", "wheels": wheels, "platform": {"mass": float(rng.uniform(20, 60))},
             "limits": {"lower": lower.tolist(), "upper": upper.tolist()}}
    C = constraint_matrix(robot, steering)
    qd = C @ rng.normal(0, [1.0, 1.0, 1.5])
    top = float(rng.choice([220.0, rng.uniform(120, 250)]))
    qd = qd * top / max(float(np.abs(qd).max()), 1e-9)
    failed = [int(rng.integers(m))]
    lo_eff, up_eff = lower.copy(), upper.copy()
    lo_eff[failed] = up_eff[failed] = 0.0
    if rng.uniform() < 0.6:
        wrench = _in_box_wrench(rng, C, lo_eff, up_eff, (0.05, 0.9))
        note = f"max |qd| {top:.0f} rad/s, in-box wrench"
    else:
        fraction = float(rng.uniform(0.3, 0.99))
        wrench = _reach_wrench(rng, C, lo_eff, up_eff, fraction)
        note = f"max |qd| {top:.0f} rad/s, x{fraction:.3g} of the reach"
    return Case(seed, "failed_220", robot, steering.tolist(), np.asarray(wrench, float).tolist(), qd.tolist(),
                lower.tolist(), upper.tolist(), criterion, float(delta), failed, note)


def barrier_nearly_failed_case(seed: int) -> Case:
    """Case `seed` of the `barrier_nearly_failed` corpus (module docstring)."""
    rng = np.random.default_rng([26, 11, seed])
    n = int(rng.integers(3, 7))
    wheels = _wheels(rng, n)
    criterion, delta = BARRIER_CONFIGS[seed % len(BARRIER_CONFIGS)]
    steering = rng.uniform(-np.pi, np.pi, n)
    m = 2 * n
    upper, lower = rng.uniform(1.0, 8.0, m), -rng.uniform(1.0, 8.0, m)
    joints = rng.choice(m, int(rng.integers(1, 4)), replace=False)
    widths = []
    for j in joints:
        width = float(10 ** rng.uniform(np.log10(1.5e-7), -2))
        low = -width * float(rng.uniform(0.02, 0.98))  # a motor's range holds zero torque: asymmetric about it
        lower[j], upper[j] = low, low + width
        widths.append(width)
    robot = {"name": f"fuzz26-nearlyfailed-{seed}", "wheels": wheels,
             "platform": {"mass": float(rng.uniform(15, 80))},
             "limits": {"lower": lower.tolist(), "upper": upper.tolist()}}
    C = constraint_matrix(robot, steering)
    qd = C @ rng.normal(0, [0.8, 0.8, 1.2])
    if rng.uniform() < 0.75:
        wrench = _in_box_wrench(rng, C, lower, upper, (0.05, 0.95))
        note = "in-box wrench"
    else:
        fraction = float(rng.choice([0.9, 0.99, 0.999]))
        wrench = _reach_wrench(rng, C, lower, upper, fraction)
        note = f"x{fraction:g} of the reach"
    note += ", nearly failed joints " + ", ".join(f"{int(j)} ({w:.2g} N m)" for j, w in zip(joints, widths))
    return Case(seed, "barrier_nearly_failed", robot, steering.tolist(), np.asarray(wrench, float).tolist(),
                qd.tolist(), lower.tolist(), upper.tolist(), criterion, float(delta), [], note)
