"""The agreement suite's corpora (studies/agreement.py): fixed seeds, plain data.

- `corpus()`: the paper robot along the paper trajectory (every 10th step as computed, and every 20th step with
  the wrench scaled up 50x and 150x, towards and beyond the limits), random robots with n = 2..8 PCWs at random
  positions, radii, offsets and steering angles, traction or random asymmetric explicit limits, joint velocities
  of mixed signs, and wrenches along random directions at FRACTIONS of the largest feasible wrench in that
  direction (an LP); robots with failed motors;
- `transmission_corpus()`: the coupled and differential caster robots (issue 30);
- `circle_corpus()`: friction circles with load transfer (issue 15).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FRACTIONS = (1e-4, 1e-2, 0.3, 0.7, 0.95, 0.999, 1.05, 2.0)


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


CIRCLE_FRACTIONS = (0.01, 0.3, 0.7, 1.0, 2.0)  # of the box's reach in a random direction (an LP): the circles'
# reach is smaller, so 0.7 and 1.0 are near or beyond it and 2.0 always beyond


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
