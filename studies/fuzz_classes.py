"""The fuzz classes that broke (issue 26), as a seeded corpus of control steps.

Each case is plain data (a robot description, the step's state, limits, failed joints, criterion, delta), so
that the same corpus runs on any version of the library and through the outside reference
(studies/reference.py). Classes:

- `rank_deficient`: 3-5 casters whose contact points can all meet at one point P (each steering axis at
  distance b_i from P), steered at that configuration (cond(C) ~ 1e17) and near it (steering off by 1e-12 to
  1e-3 rad: cond(C) from ~1e14 down), with a twist (the [tau qdot]+ term);
- `failed_fast`: 3-8 casters, one or two failed motors, joint velocities up to +-250 rad/s;
- `smoothing_zone`: wrenches made by torques below delta / 3, so that the optimum sits in the smoothing zone;
- `narrow_asym`: narrow, asymmetric limits (upper 1e-4..0.2 N m, lower -upper x 0.01..1), one joint at times
  barely wider than a fixed one (1.05e-7 to 1e-6 N m);
- `edge`: wrenches at (1 +- 1e-6 .. 1e-2) times the largest reachable one along a random direction (an LP);
- `random`: random robots, limits and wrenches (the baseline).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.optimize import linprog

CLASSES = ("rank_deficient", "failed_fast", "smoothing_zone", "narrow_asym", "edge", "random")
# (criterion, delta) of case k: CONFIGS[k // len(CLASSES) % len(CONFIGS)] (every class meets every config)
CONFIGS = (("energy", 0.01), ("energy", 0.0), ("min_norm", 0.01), ("energy_zone", 0.01), ("feasible_zone", 0.01),
           ("energy_zone", 0.0))
NEAR_STEERING = (0.0, 1e-12, 1e-10, 1e-8, 1e-6, 1e-3)
EDGE_FACTORS = (1 - 1e-2, 1 - 1e-4, 1 - 1e-6, 1 + 1e-6, 1 + 1e-4, 1 + 1e-2)


@dataclass
class Case:
    seed: int
    kind: str
    robot: dict
    steering: list
    wrench: list
    joint_velocity: list
    lower: list
    upper: list
    criterion: str
    delta: float
    failed_joints: list = field(default_factory=list)
    note: str = ""

    def to_dict(self) -> dict:
        return asdict(self)


def _wheels(rng: np.random.Generator, n: int) -> list[dict]:
    while True:  # steering axes kept apart (a robot description refuses coincident axes)
        xy = rng.uniform(-0.6, 0.6, (n, 2))
        d = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1)) + np.eye(n)
        if d.min() > 0.02:
            break
    return [{"x": float(x), "y": float(y), "radius": float(rng.uniform(0.03, 0.12)),
             "offset": float(rng.uniform(0.015, 0.09)), "mass": float(rng.uniform(1, 6))} for x, y in xy]


def _meeting_wheels(rng: np.random.Generator, n: int) -> tuple[list[dict], np.ndarray]:
    """Casters within a few centimetres whose contact points meet at one point P when steered at `angles`:
    axis i at P + b_i (cos a_i, sin a_i), and the wheel trailing it by b_i along (cos a_i, sin a_i)."""
    P = rng.uniform(-0.05, 0.05, 2)
    b = rng.uniform(0.015, 0.045, n)
    while True:
        a = np.sort(rng.uniform(0, 2 * np.pi, n))
        axes = P + b[:, None] * np.column_stack([np.cos(a), np.sin(a)])
        d = np.hypot(*(axes[:, None, :] - axes[None, :, :]).transpose(2, 0, 1)) + np.eye(n)
        if d.min() > 0.01:
            break
    wheels = [{"x": float(x), "y": float(y), "radius": float(rng.uniform(0.03, 0.08)), "offset": float(bi),
               "mass": 2.0} for (x, y), bi in zip(axes, b)]
    return wheels, a


def constraint_matrix(robot: dict, steering: np.ndarray) -> np.ndarray:
    from allocator import load_robot
    return load_robot(robot).constraint_matrix(steering)


def max_wrench_scale(C: np.ndarray, direction: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> float:
    """The largest s with C^T tau = s d for some l <= tau <= u (an LP, HiGHS); 0 when none."""
    m = C.shape[0]
    cost = np.zeros(m + 1)
    cost[-1] = -1.0
    res = linprog(cost, A_eq=np.hstack([C.T, -direction[:, None]]), b_eq=np.zeros(3),
                  bounds=[(lo, up) for lo, up in zip(lower, upper)] + [(0, None)], method="highs")
    return float(res.x[-1]) if res.status == 0 else 0.0


def make_case(seed: int) -> Case:
    """Case `seed` of the corpus (class: CLASSES[seed % 6]; criterion: CONFIGS by seed // 6)."""
    rng = np.random.default_rng([26, seed])
    kind = CLASSES[seed % len(CLASSES)]
    criterion, delta = CONFIGS[(seed // len(CLASSES)) % len(CONFIGS)]
    failed: list[int] = []
    note = ""
    if kind == "rank_deficient":
        n = int(rng.integers(3, 6))
        wheels, angles = _meeting_wheels(rng, n)
        eps = NEAR_STEERING[int(rng.integers(len(NEAR_STEERING)))]
        steering = angles + eps * rng.normal(size=n)
        note = f"steering off by {eps:g}"
    else:
        n = int(rng.integers(3, 9))
        wheels = _wheels(rng, n)
        steering = rng.uniform(-np.pi, np.pi, n)
    robot = {"name": f"fuzz26-{seed}", "wheels": wheels, "platform": {"mass": float(rng.uniform(15, 80))}}
    m = 2 * n
    upper = rng.uniform(1.0, 8.0, m)
    lower = -rng.uniform(1.0, 8.0, m)
    if kind == "narrow_asym":
        upper = rng.uniform(1e-4, 0.2, m)
        lower = -upper * rng.uniform(0.01, 1.0, m)
        if rng.uniform() < 0.5:
            j = int(rng.integers(m))
            width = float(rng.uniform(1.05e-7, 1e-6))
            lower[j] = -width * rng.uniform(0.1, 0.9)
            upper[j] = lower[j] + width
    robot["limits"] = {"lower": lower.tolist(), "upper": upper.tolist()}
    C = constraint_matrix(robot, steering)
    twist = rng.normal(0, [0.8, 0.8, 1.2])
    qd = C @ twist
    if kind == "failed_fast":
        failed = sorted(set(int(j) for j in rng.choice(m, int(rng.integers(1, 3)), replace=False)))
        top = float(rng.uniform(50, 250))
        qd = qd + rng.normal(0, 1.0, m)
        qd = np.clip(qd * top / max(float(np.abs(qd).max()), 1e-9), -250, 250)
    elif rng.uniform() < 0.15:
        qd[int(rng.integers(m))] = 0.0
    lo_eff, up_eff = lower.copy(), upper.copy()
    lo_eff[failed] = up_eff[failed] = 0.0
    if kind == "edge":
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        factor = EDGE_FACTORS[int(rng.integers(len(EDGE_FACTORS)))]
        wrench = factor * max_wrench_scale(C, d, lo_eff, up_eff) * d
        note = f"x{factor:.6g} of the reach"
    elif kind == "smoothing_zone":
        wrench = C.T @ rng.uniform(-delta / 3 if delta else -3e-3, delta / 3 if delta else 3e-3, m)
    elif kind == "random" and rng.uniform() < 0.3:
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        wrench = rng.uniform(0.2, 2.0) * max_wrench_scale(C, d, lo_eff, up_eff) * d
    else:  # made by in-limit torques (reachable), shrunk a little for the barrier criteria's interior
        t0 = rng.uniform(0.05, 0.9) * rng.uniform(lo_eff, up_eff)
        wrench = C.T @ t0
    return Case(seed, kind, robot, steering.tolist(), np.asarray(wrench, dtype=float).tolist(), qd.tolist(),
                lower.tolist(), upper.tolist(), criterion, float(delta), failed, note)


def corpus(count: int, start: int = 0) -> list[Case]:
    return [make_case(s) for s in range(start, start + count)]
