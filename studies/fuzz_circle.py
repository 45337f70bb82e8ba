"""The fuzz corpus under circle traction (issue 29: the dual backend's friction circles), as seeded plain data in
the form of studies/fuzz_classes.Case, for studies/fuzz_reference.py (its corpus
`circle`) and the tests.

Each case is a random 3-8 caster robot with `traction = {"model": "circle", "mu": ...}` and explicit limits, so
that the circles bind (mu from 0.05 to 1.2). Classes (seed % 5):

- `circle_random`: wrenches made by in-limit torques, scaled by 0.2-1.5 (some beyond the circles' reach);
- `circle_lifted`: a high mass centre (com_height 0.3-1.5 m) and a large lateral force: the wrench's
  acceleration lifts one or more wheels (N_i = 0), whose torques must be exactly 0;
- `circle_failed`: one or two failed motors (a wheel left with one joint: its circle becomes that joint's bound);
- `circle_edge`: com_height 0 (loads independent of the wrench) and wrenches at (1 +- 1e-6 .. 1e-2) times the
  largest one the circles and limits reach along a random direction (a second-order cone program, cvxpy);
- `circle_tight`: narrow asymmetric limits inside small circles (the box and the circle both active).

The normal forces are the pipeline's (allocator.Robot.normal_forces), handed to the reference as data, as C is
(their own checks are tests/allocator/test_loads.py, against MuJoCo).
"""

from __future__ import annotations

import numpy as np

from .fuzz_classes import EDGE_FACTORS, Case, constraint_matrix

CIRCLE_CLASSES = ("circle_random", "circle_lifted", "circle_failed", "circle_edge", "circle_tight")
# (criterion, delta) of case k: CIRCLE_CONFIGS[k // 5 % 6], as fuzz_classes.CONFIGS
CIRCLE_CONFIGS = (("energy", 0.01), ("energy", 0.0), ("min_norm", 0.01), ("energy_zone", 0.01),
                  ("feasible_zone", 0.01), ("energy_zone", 0.0))
GRAVITY = 9.81  # m/s^2, for circle_lifted's lateral force (a fraction of mu M g)


def surrounding_wheels(rng: np.random.Generator, n: int) -> list[dict]:
    """n casters around the platform's origin (angles spread with jitter, 0.2-0.6 m out), so that the support
    polygon holds the mass centre and the robot stands (fuzz_classes._wheels may put every wheel on one side)."""
    angles = np.sort(2 * np.pi * (np.arange(n) + rng.uniform(-0.3, 0.3, n)) / n)
    reach = rng.uniform(0.2, 0.6, n)
    return [{"x": float(r * np.cos(a)), "y": float(r * np.sin(a)), "radius": float(rng.uniform(0.03, 0.12)),
             "offset": float(rng.uniform(0.015, 0.09)), "mass": float(rng.uniform(1, 6))}
            for a, r in zip(angles, reach)]


def loads(robot: dict, wrench: np.ndarray | None = None, steering: np.ndarray | None = None) -> np.ndarray:
    """N per wheel (the pipeline's load split with the wrench's load transfer: the step's data, as C is)."""
    from allocator import load_robot
    return np.asarray(load_robot(robot).normal_forces(None, wrench, steering)[0], dtype=float)


def circle_reach(C: np.ndarray, d: np.ndarray, lower: np.ndarray, upper: np.ndarray, robot: dict, mu: float) -> float:
    """The largest s with s d = C^T tau for tau in the limits and every wheel's circle at the static loads
    (com_height 0: the loads do not depend on the wrench), by cvxpy + Clarabel."""
    import cvxpy as cp

    N = loads(robot)
    tau, s = cp.Variable(C.shape[0]), cp.Variable()
    cons = [C.T @ tau == s * d, tau >= lower, tau <= upper]
    for i, w in enumerate(robot["wheels"]):
        cons.append(cp.norm(cp.hstack([tau[2 * i] / w["radius"], tau[2 * i + 1] / w["offset"]]), 2) <= mu * N[i])
    cp.Problem(cp.Maximize(s), cons).solve(solver="CLARABEL")
    return float(s.value)


def make_circle_case(seed: int) -> Case:
    """Case `seed` of the circle corpus (class CIRCLE_CLASSES[seed % 5], criterion CIRCLE_CONFIGS by seed // 5)."""
    rng = np.random.default_rng([29, seed])
    kind = CIRCLE_CLASSES[seed % len(CIRCLE_CLASSES)]
    criterion, delta = CIRCLE_CONFIGS[(seed // len(CIRCLE_CLASSES)) % len(CIRCLE_CONFIGS)]
    n = int(rng.integers(3, 9))
    wheels = surrounding_wheels(rng, n)
    steering = rng.uniform(-np.pi, np.pi, n)
    mu = float(rng.uniform(0.05, 1.2))
    com_height = 0.0 if kind == "circle_edge" else float(rng.uniform(0.3, 1.5) if kind == "circle_lifted"
                                                           else rng.uniform(0.0, 0.4))
    robot = {"name": f"fuzz29-circle-{seed}", "wheels": wheels,
             "platform": {"mass": float(rng.uniform(15, 80)), "com_height": com_height},
             "traction": {"model": "circle", "mu": mu}}
    m = 2 * n
    upper = rng.uniform(1.0, 8.0, m)
    lower = -rng.uniform(1.0, 8.0, m)
    if kind == "circle_tight":
        upper = rng.uniform(0.05, 1.0, m)
        lower = -upper * rng.uniform(0.05, 1.0, m)
    robot["limits"] = {"lower": lower.tolist(), "upper": upper.tolist()}
    C = constraint_matrix(robot, steering)
    qd = C @ rng.normal(0, [0.8, 0.8, 1.2])
    failed: list[int] = []
    if kind == "circle_failed":
        failed = sorted(set(int(j) for j in rng.choice(m, int(rng.integers(1, 3)), replace=False)))
    lo_eff, up_eff = lower.copy(), upper.copy()
    lo_eff[failed] = up_eff[failed] = 0.0
    note = f"mu {mu:.3g}, com_height {com_height:.3g} m"
    # torques inside the static circles: |tau_roll| <= mu N r / 2, |tau_steer| <= mu N b / 2 (with the limits)
    N = loads(robot)
    lever = np.ravel([[w["radius"], w["offset"]] for w in wheels])
    room = 0.5 * mu * np.repeat(N, 2) * lever
    t0 = rng.uniform(np.maximum(lo_eff, -room), np.minimum(up_eff, room))
    if kind == "circle_edge":
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        factor = EDGE_FACTORS[int(rng.integers(len(EDGE_FACTORS)))]
        wrench = factor * circle_reach(C, d, lo_eff, up_eff, robot, mu) * d
        note += f", x{factor:.10g} of the reach"
    elif kind == "circle_lifted":
        side = rng.normal(size=2)
        side /= np.linalg.norm(side)
        M = robot["platform"]["mass"] + sum(w["mass"] for w in wheels)
        wrench = np.array([*(rng.uniform(0.3, 1.0) * mu * M * GRAVITY * side), rng.normal(0, 2.0)])
    else:
        wrench = C.T @ t0 * (rng.uniform(0.2, 1.5) if kind == "circle_random" else 1.0)
    return Case(seed, kind, robot, steering.tolist(), np.asarray(wrench, dtype=float).tolist(), qd.tolist(),
                lower.tolist(), upper.tolist(), criterion, float(delta), failed, note)


def circle_corpus(count: int, start: int = 0) -> list[Case]:
    return [make_circle_case(s) for s in range(start, start + count)]
