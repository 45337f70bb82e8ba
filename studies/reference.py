"""A reference outside the pipeline (issue 26): docs/spec.md sections 3-4 typed into cvxpy, nothing else shared.

It imports nothing from `allocator/` or `solvers/`: it takes the data of one control step (C, F, the limits,
the joint velocities, the energy coefficients kappa_a, kappa_b of the robot) and the criterion's name, writes
the criterion from the spec's formulas, and solves it with two conic solvers at tight tolerances: Clarabel (an
interior-point method) and SCS (a first-order splitting method) as the tie-breaker.

- energy: sum_j kappa_b tau^2 + kappa_a s(tau) + |qd| p(sign(qd) tau) (Eq. 22), with the spec's smoothing of
  width delta: s(x) = x^2/(2 delta) + delta/2 on |x| <= delta, else |x| (= huber(x, delta)/(2 delta) +
  delta/2 in cvxpy's huber), p(y) = (y + delta)^2/(4 delta) on |y| <= delta, 0 below, y above
  (= (s(y) + y)/2); delta = 0: |x| and max(y, 0);
- feasible_zone: sum_j 1/((u - tau)(tau - l)) (Eq. 37), written (1/(u - tau) + 1/(tau - l))/(u - l), the
  same function (the two factors sum to u - l), in cvxpy's inv_pos;
- energy_zone: energy + w feasible_zone, w = 1 (docs/model.md's default);
- min_norm: sum_j w_j tau^2.

Friction circles (docs/spec.md section 8, circle traction): each given as (rolling joint, steering joint, r, b,
mu N), the constraint ||(tau_roll / r, tau_steer / b)||_2 <= mu N as one second-order cone (mu N = 0: a lifted
wheel, whose joints the cone holds at 0); the normal forces are the step's data, as C is.

A joint with lower == upper (a failed motor) is fixed there and leaves the barrier. The wrench is met when
the closest in-limit wrench misses it by at most WRENCH_ATOL (1 + |F|) (stage 1: a bounded least squares);
otherwise the reference reports the smallest miss and no optimum (the allocation is saturated). The
reference's optimum is the lower of the two solvers' objectives at answers meeting the wrench to 1e-7, each
evaluated by `objective` (numpy, the same formulas).

Its resolution: the reference's torques meet the wrench to a residual r (rounding, at least), and the optimum
moves with the wrench by the multiplier lam (dH*/dF, fitted to the criterion's gradient by `multiplier`), so
the optimum of the exact wrench is known to |lam|^T (|r| + rho), rho the rounding of r's evaluation. At
cond(C) ~ 1e12 lam reaches 1e9 and that is ~1e-5 of H; elsewhere it is ~1e-12 of H. Under friction circles the
conic solver's answer may also lie beyond a circle by its tolerance, worth nu_i times that (nu_i the circle's
multiplier, fitted with lam): at the edge of the circles' reach ~5e-6 of H.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

WRENCH_ATOL = 1e-6  # stage 1: a wrench is reachable when the closest in-limit wrench is this close (x (1 + |F|))
CIRCLE_ATOL = 1e-7  # an answer beyond a friction circle by more than this (N) is not one
ACTIVE_CIRCLE = 1e-6  # relative: a circle this close to its bound (or beyond) has a multiplier in `multipliers`
ZONE_WEIGHT = 1.0  # energy_zone's w (docs/model.md)
CRITERIA = ("energy", "energy_zone", "feasible_zone", "min_norm")


@dataclass
class Step:
    """One control step's data: what the reference shares with the pipeline (the robot's C and limits)."""

    C: np.ndarray  # (m, 3)
    wrench: np.ndarray  # (3,)
    lower: np.ndarray
    upper: np.ndarray
    joint_velocity: np.ndarray  # zeros when not given
    kappa_a: np.ndarray
    kappa_b: np.ndarray
    criterion: str
    delta: float = 0.01
    circles: tuple = ()  # circle traction: (rolling joint, steering joint, r, b, mu N) per wheel


def circle_constraints(step: Step, tau) -> list:
    """The friction circles as cvxpy cones: ||(tau_a / r, tau_b / b)||_2 <= mu N per wheel."""
    import cvxpy as cp

    return [cp.norm(cp.hstack([tau[int(a)] / float(r), tau[int(b)] / float(off)]), 2) <= float(bound)
            for a, b, r, off, bound in step.circles]


def circle_excess(step: Step, tau: np.ndarray) -> float:
    """max over the wheels of ||(tau_a / r, tau_b / b)|| - mu N (<= 0 inside every circle; -inf without any)."""
    return max((float(np.hypot(tau[int(a)] / r, tau[int(b)] / off)) - bound for a, b, r, off, bound in step.circles),
               default=-math.inf)


@dataclass
class Reference:
    reachable: bool | None  # None: the reference could not decide (both solvers failed)
    objective: float = math.nan  # the optimum (reachable), else nan
    torques: np.ndarray | None = None
    miss: float = math.nan  # ||C^T tau - F||_2 at the closest in-limit wrench
    solvers: str = ""  # which solvers answered, and their objectives' spread
    spread: float = math.nan  # |H_clarabel - H_scs| / (1 + |H|) where both answered
    resolution: float = 0.0  # how far the exact wrench's optimum may be above `objective` (module docstring)
    multiplier: np.ndarray | None = None  # lam at the reference's torques (dH*/dF)


def smooth_abs(x: np.ndarray, delta: float) -> np.ndarray:
    if delta == 0:
        return np.abs(x)
    return np.where(np.abs(x) <= delta, x * x / (2 * delta) + delta / 2, np.abs(x))


def smooth_pos(y: np.ndarray, delta: float) -> np.ndarray:
    if delta == 0:
        return np.maximum(y, 0.0)
    return np.where(y < -delta, 0.0, np.where(y > delta, y, (y + delta) ** 2 / (4 * delta)))


def objective(step: Step, tau: np.ndarray) -> float:
    """H(tau) of docs/spec.md section 4 (numpy), on the joints whose limits are apart (+inf outside a barrier's box)."""
    tau = np.asarray(tau, dtype=float)
    l, u, qd, d = step.lower, step.upper, step.joint_velocity, step.delta
    free = u > l
    energy = step.kappa_b * tau ** 2 + step.kappa_a * smooth_abs(tau, d) + np.abs(qd) * smooth_pos(np.sign(qd) * tau, d)
    with np.errstate(divide="ignore", invalid="ignore"):
        g = (u - tau) * (tau - l)
        zone = np.where(g > 0, 1.0 / np.where(g > 0, g, 1.0), np.inf)
    terms = {"energy": energy, "min_norm": tau ** 2, "feasible_zone": zone,
             "energy_zone": energy + ZONE_WEIGHT * zone}[step.criterion]
    return float(terms[free].sum())


def gradient(step: Step, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(dH/dtau of `objective`'s formulas, whether each joint is smooth there: off its limits and off a kink of
    the delta = 0 energy)."""
    tau = np.asarray(tau, dtype=float)
    l, u, qd, d = step.lower, step.upper, step.joint_velocity, step.delta
    sg = np.sign(qd)
    y = sg * tau
    if d == 0:
        ds, dp = np.sign(tau), (y > 0).astype(float)
        smooth = np.abs(tau) > 1e-9
    else:
        ds = np.where(np.abs(tau) <= d, tau / d, np.sign(tau))
        dp = np.where(y < -d, 0.0, np.where(y > d, 1.0, (y + d) / (2 * d)))
        smooth = np.ones(tau.shape, dtype=bool)
    energy = 2 * step.kappa_b * tau + step.kappa_a * ds + np.abs(qd) * sg * dp
    with np.errstate(divide="ignore", invalid="ignore"):
        g = (u - tau) * (tau - l)
        zone = np.where(g > 0, (2 * tau - u - l) / np.where(g > 0, g, 1.0) ** 2, 0.0)
    grad = {"energy": energy, "min_norm": 2 * tau, "feasible_zone": zone,
            "energy_zone": energy + ZONE_WEIGHT * zone}[step.criterion]
    if step.criterion in ("min_norm", "feasible_zone"):
        smooth = np.ones(tau.shape, dtype=bool)
    band = 1e-9 * (1 + u - l)
    return grad, smooth & (tau > l + band) & (tau < u - band)


def multiplier(step: Step, tau: np.ndarray) -> np.ndarray:
    """lam (dH*/dF) of `multipliers`."""
    return multipliers(step, tau)[0]


def multipliers(step: Step, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lam, nu): grad H = C lam - sum_i nu_i grad c_i on the joints where H is smooth and off the limits (least
    squares, numpy's minimum-norm lstsq where fewer rows than unknowns), c_i(tau) = ||(tau_a / r, tau_b / b)||
    - mu N the friction circles at (or beyond) their bound, within ACTIVE_CIRCLE of it (nu_i = 0 elsewhere)."""
    grad, rows = gradient(step, tau)
    nu = np.zeros(len(step.circles))
    active = [i for i, (a, b, r, off, bound) in enumerate(step.circles)
              if float(np.hypot(tau[int(a)] / r, tau[int(b)] / off)) >= (1.0 - ACTIVE_CIRCLE) * bound > 0.0]
    cols = []
    for i in active:
        a, b, r, off, _ = step.circles[i]
        a, b = int(a), int(b)
        norm = float(np.hypot(tau[a] / r, tau[b] / off))
        col = np.zeros(tau.shape)
        col[a], col[b] = -tau[a] / (r * r * norm), -tau[b] / (off * off * norm)
        cols.append(col)
    if not rows.any():
        return np.zeros(step.C.shape[1]), nu
    A = np.column_stack([step.C] + cols)
    sol = np.linalg.lstsq(A[rows], grad[rows], rcond=None)[0]
    nu[active] = sol[step.C.shape[1]:]
    return sol[:step.C.shape[1]], nu


def resolution(step: Step, tau: np.ndarray, lam: np.ndarray, nu: np.ndarray | None = None) -> float:
    """|lam|^T (|r| + rho) + sum_i |nu_i| max(c_i(tau), 0): how much the optimum of the exact problem may differ
    from H at tau, a point that meets the wrench to r = F - C^T tau (rho = m eps (2 |C|^T |tau| + |r|), the
    rounding of r) and may lie beyond a friction circle by c_i(tau) (the conic solver's tolerance: at the edge
    of the circles' reach nu reaches 1e4 and 5e-8 N beyond a circle is worth 5e-6 of H)."""
    tau = np.asarray(tau, dtype=float)
    r = np.abs(step.wrench - step.C.T @ tau)
    rho = tau.size * np.finfo(float).eps * (2 * np.abs(step.C).T @ np.abs(tau) + r)
    out = float(np.abs(lam) @ (r + rho))
    if nu is not None:
        for i, (a, b, rad, off, bound) in enumerate(step.circles):
            excess = float(np.hypot(tau[int(a)] / rad, tau[int(b)] / off)) - bound
            out += abs(float(nu[i])) * max(excess, 0.0)
    return out


def _expression(step: Step, tau):
    import cvxpy as cp

    l, u, qd, d = step.lower, step.upper, step.joint_velocity, step.delta
    free = np.flatnonzero(u > l)
    t = tau[free]

    def energy():
        ka, kb, aq, sg = step.kappa_a[free], step.kappa_b[free], np.abs(qd[free]), np.sign(qd[free])
        y = cp.multiply(sg, t)
        if d == 0:
            s, p = cp.abs(t), cp.pos(y)
        else:
            s = cp.huber(t, d) / (2 * d) + d / 2
            p = (cp.huber(y, d) / (2 * d) + d / 2 + y) / 2
        return cp.sum(cp.multiply(kb, cp.square(t)) + cp.multiply(ka, s) + cp.multiply(aq, p))

    def zone():
        w = 1.0 / (u[free] - l[free])
        return cp.sum(cp.multiply(w, cp.inv_pos(u[free] - t) + cp.inv_pos(t - l[free])))

    if step.criterion == "energy":
        return energy()
    if step.criterion == "min_norm":
        return cp.sum_squares(t)
    if step.criterion == "feasible_zone":
        return zone()
    if step.criterion == "energy_zone":
        return energy() + ZONE_WEIGHT * zone()
    raise ValueError(f"no reference for criterion {step.criterion!r} (convex criteria: {CRITERIA})")


SOLVER_SETTINGS = {
    "CLARABEL": dict(tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12, max_iter=200),
    "SCS": dict(eps_abs=1e-10, eps_rel=1e-10, max_iters=20000, acceleration_lookback=10),
}


def _solve(problem, solver: str) -> bool:
    import cvxpy as cp

    try:
        problem.solve(solver=solver, **SOLVER_SETTINGS[solver])
    except (cp.error.SolverError, ValueError, ArithmeticError, ZeroDivisionError):
        return False
    return problem.status in ("optimal", "optimal_inaccurate")


def closest_miss(step: Step) -> tuple[float, np.ndarray | None]:
    """Stage 1: min ||C^T tau - F||_2 over l <= tau <= u and the circles (Clarabel, then SCS if it fails)."""
    import cvxpy as cp

    m = step.C.shape[0]
    tau = cp.Variable(m)
    prob = cp.Problem(cp.Minimize(cp.sum_squares(step.C.T @ tau - step.wrench)),
                      [tau >= step.lower, tau <= step.upper] + circle_constraints(step, tau))
    for solver in ("CLARABEL", "SCS"):
        if _solve(prob, solver) and tau.value is not None:
            t = np.clip(tau.value, step.lower, step.upper)
            return float(np.linalg.norm(step.C.T @ t - step.wrench)), t
    return math.nan, None


def particular_and_null_space(C: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """tau_p = (C^T)^+ F and an orthonormal basis Z of the null space of C^T (numpy's SVD, singular values
    below 1e-15 of the largest cut): every tau_p + Z y meets C^T tau = F to rounding, however ill-conditioned
    C is (at cond(C) = 1e10 a conic solver's equality residual of 1e-8 buys 10 N m of torque: solved with the
    equality as a constraint, Clarabel and SCS differed by 8 % and 140 %)."""
    U, s, Vt = np.linalg.svd(C.T)
    r = int(np.sum(s > 1e-15 * s[0])) if s.size and s[0] > 0 else 0
    tau_p = Vt[:r].T @ ((U[:, :r].T @ F) / s[:r])
    return tau_p, Vt[r:].T


def solve(step: Step, solvers: tuple[str, ...] = ("CLARABEL", "SCS"), tie_break: bool = False) -> Reference:
    """The reference of one step (module docstring): the solvers in turn until one answers (all of them with
    tie_break, keeping the lowest objective)."""
    import cvxpy as cp

    F = np.asarray(step.wrench, dtype=float)
    wtol = WRENCH_ATOL * (1 + float(np.abs(F).max()))
    tau_p, Z = particular_and_null_space(step.C, F)
    if float(np.abs(step.C.T @ tau_p - F).max()) > wtol:  # F outside the range of C^T
        return _unreachable(step, wtol)
    y = cp.Variable(max(Z.shape[1], 1))
    tau = tau_p + (Z @ y if Z.shape[1] else 0 * y[0])
    prob = cp.Problem(cp.Minimize(_expression(step, tau)),
                      [tau >= step.lower, tau <= step.upper] + circle_constraints(step, tau))
    answers = {}
    for solver in solvers:
        if not _solve(prob, solver) or y.value is None:
            continue
        t = np.clip(tau_p + (Z @ np.asarray(y.value, dtype=float) if Z.shape[1] else 0.0), step.lower, step.upper)
        if float(np.abs(step.C.T @ t - F).max()) > 1e-7 * (1 + float(np.abs(F).max())):
            continue
        if circle_excess(step, t) > CIRCLE_ATOL:  # (SCS left 1.4e-4 N beyond a circle at the edge of reach)
            continue
        h = objective(step, t)
        if math.isfinite(h):
            answers[solver] = (h, t)
            if not tie_break:
                break
    if not answers:
        out = _unreachable(step, wtol)
        if out.reachable is False:
            return out
        return Reference(None, miss=out.miss, solvers="no answer (a barrier's box without interior, or both failed)")
    best = min(answers, key=lambda k: answers[k][0])
    h, t = answers[best]
    hs = [v[0] for v in answers.values()]
    lam, nu = multipliers(step, t)
    return Reference(True, h, t, 0.0, ",".join(sorted(answers)), (max(hs) - min(hs)) / (1 + abs(h)),
                     resolution(step, t, lam, nu), lam)


def _unreachable(step: Step, wtol: float) -> Reference:
    miss, _ = closest_miss(step)
    if not math.isfinite(miss):
        return Reference(None, solvers="stage 1 failed")
    return Reference(False if miss > wtol else None, miss=miss)
