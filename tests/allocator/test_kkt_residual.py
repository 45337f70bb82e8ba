"""kkt_residual (allocator/feasibility.py), the optimality measure of every result and the SQP's stopping test:
its fast path (the 3 x 3 normal equations in Python floats, _kkt_small) against the lstsq form it replaced
(_kkt_residual_lstsq), an independent SVD computation written here, and hand-derived cases."""

from __future__ import annotations

import numpy as np
import pytest

from allocator import AllocatorError, allocate
from allocator import feasibility as feas
from allocator.feasibility import _kkt_residual_lstsq, _kkt_small, kkt_residual
from fuzzgen import make_case


class Interval:
    """A stand-in criterion: kkt_residual only asks for the subgradient interval [lo, hi] at tau."""

    def __init__(self, lo, hi=None):
        self.lo = np.asarray(lo, dtype=float)
        self.hi = self.lo if hi is None else np.asarray(hi, dtype=float)

    def subgradient_interval(self, tau, gradient=None):
        return self.lo, self.hi


def svd_reference(lo, hi, C, lower, upper, tau, active_tol=1e-9):
    """The measure's definition, the minimum-norm multiplier by an explicit SVD pseudo-inverse with lstsq's
    cut-off (singular values below eps max(k, p) of the largest count as zero)."""
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        return float("inf")
    scale = active_tol * (1.0 + np.abs(upper - lower))
    at_up, at_lo = tau >= upper - scale, tau <= lower + scale
    free = ~(at_up | at_lo)
    determined = free & (lo == hi)
    rows = determined if determined.sum() >= 3 else free
    if not rows.any():
        return 0.0
    A = C[rows]
    U, s, Vt = np.linalg.svd(A, full_matrices=False)
    keep = s > np.finfo(float).eps * max(A.shape) * s.max()
    lam = Vt[keep].T @ ((U[:, keep].T @ -(0.5 * (lo + hi))[rows]) / s[keep])
    g = -(C @ lam)
    dist = [max(0.0 if at_lo[j] else lo[j] - g[j], 0.0 if at_up[j] else g[j] - hi[j], 0.0) for j in range(len(g))]
    return max(dist)


def _box(m):
    return -np.full(m, 5.0), np.full(m, 5.0)


# hand-derived: C = [e1; e2; e3; (1, 1, 1)], gradient (1, 2, 3, 7). All free: (C^T C) lam = -C^T g with
# C^T C = I + 1 1^T gives lam = -(1.25, 2.25, 3.25), -C lam = (1.25, 2.25, 3.25, 6.75): every joint off by 0.25.
HAND_C = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [1.0, 1.0, 1.0]])
HAND_G = np.array([1.0, 2.0, 3.0, 7.0])


@pytest.mark.parametrize("tau,lo,hi,expected", [
    ([0, 0, 0, 0], HAND_G, None, 0.25),
    # joint 3 at its upper limit: the three free rows fit exactly, lam = -(1, 2, 3), -C lam = 6 at joint 3,
    # whose interval is [7, inf): 1 short
    ([0, 0, 0, 5], HAND_G, None, 1.0),
    ([0, 0, 0, -5], HAND_G, None, 0.0),  # at its lower limit, (-inf, 7] holds 6
    # a kink at joint 3, [5, 9]: lam from the three determined rows, -C lam = 6 inside it
    ([0, 0, 0, 0], [1, 2, 3, 5], [1, 2, 3, 9], 0.0),
    ([0, 0, 0, 0], [1, 2, 3, 6.5], [1, 2, 3, 9], 0.5),
    # only joints 0 and 1 free (rank 2): the minimum-norm lam = (-1, -2, 0), so -C lam = (1, 2, 0, 3);
    # joint 2 at its upper limit needs [3, inf): 3 short; joint 3 at its lower limit, (-inf, 7] holds 3
    ([0, 0, 5, -5], HAND_G, None, 3.0),
    ([5, 5, 5, 5], HAND_G, None, 0.0),  # nothing free
    ([0, 0, 0, 0], [1, 2, np.inf, 7], None, float("inf")),
])
def test_hand_derived_cases(tau, lo, hi, expected):
    lower, upper = _box(4)
    crit = Interval(lo, hi)
    tau = np.asarray(tau, dtype=float)
    for fn in (kkt_residual, _kkt_residual_lstsq):
        assert fn(crit, HAND_C, lower, upper, tau) == pytest.approx(expected, abs=1e-14)


def test_the_paper_robots_fits_take_the_fast_path(paper_robot):
    """On the paper robot (cond(C) ~ 3) the fit is the normal equations', and equal to lstsq's to ~1e-14."""
    rng = np.random.default_rng(1)
    lower, upper = paper_robot.torque_limits()
    for _ in range(200):
        C = paper_robot.constraint_matrix(rng.uniform(-np.pi, np.pi, paper_robot.n))
        tau = rng.uniform(0.9 * lower, 0.9 * upper)
        g = rng.normal(0, 10, 8)
        fast = _kkt_small(g.tolist(), None, C.tolist(), lower.tolist(), upper.tolist(), tau.tolist(), 1e-9)
        assert fast is not None
        ref = _kkt_residual_lstsq(Interval(g), C, lower, upper, tau)
        assert abs(fast - ref) <= 1e-13 * (1 + np.abs(g).max())
        assert abs(fast - svd_reference(g, g, C, lower, upper, tau)) <= 1e-13 * (1 + np.abs(g).max())


def _points(rng, lo, up, count=4):
    """Random points of the box with a random subset of joints pushed onto a limit."""
    m = lo.size
    for _ in range(count):
        t = lo + (up - lo) * rng.uniform(0.01, 0.99, m)
        idx = rng.choice(m, int(rng.integers(0, m + 1)), replace=False)
        t[idx] = np.where(rng.uniform(size=idx.size) < 0.5, lo[idx], up[idx])
        yield t


def test_fuzz_corpus_agrees_with_lstsq_and_svd():
    """The fuzz corpus (random, narrow, nearly failed, coincident wheel centres = C of rank 2, aligned steering,
    tiny and huge wrenches; energy, min_norm, energy_zone): at each optimal answer and at random points with
    joints on their limits, the measure equals the lstsq form and the SVD reference to 1e-10 of the gradient
    (measured: 4e-12), exactly where the fit is rank-deficient or ill-conditioned (the lstsq route)."""
    rng = np.random.default_rng(7)
    fast = fallback = 0
    kinks = 0
    for seed in range(140):
        c = make_case(seed)
        exact = {"delta": 0.0} if c.criterion == "energy" and seed % 8 == 0 else {}  # kinks: lo < hi
        try:
            r = allocate(c.robot, c.steering, c.wrench, c.joint_velocity, criterion=c.criterion, backend="osqp",
                         **exact)
        except AllocatorError:
            continue
        if r.optimality_measure is None:
            continue
        crit, C, lo, up, tau = r.optimality_measure.args
        for t in [tau, *_points(rng, lo, up)]:
            a = kkt_residual(crit, C, lo, up, t)
            b = _kkt_residual_lstsq(crit, C, lo, up, t)
            lo_i, hi_i = crit.subgradient_interval(t)
            kinks += bool((lo_i < hi_i).any())
            s = svd_reference(lo_i, hi_i, C, lo, up, t)
            scale = 1.0 + np.abs(lo_i).max()
            small = _kkt_small(lo_i.tolist(), hi_i.tolist(), C.tolist(), lo.tolist(), up.tolist(), t.tolist(), 1e-9)
            if small is None:
                fallback += 1
                assert a == b, (seed, c.family)
            else:
                fast += 1
                assert abs(a - b) <= 1e-10 * scale, (seed, c.family, a, b)
            # (an ill-conditioned fit, aligned steering, amplifies rounding: there relative to the measure)
            assert a == s or abs(a - s) <= 1e-10 * scale + 1e-7 * abs(s), (seed, c.family, a, s)
    assert fast > 100 and fallback > 20 and kinks > 0, (fast, fallback, kinks)  # both routes, and kinks


@pytest.mark.parametrize("kind", ["coincident", "aligned", "failed", "stuck", "two_free"])
def test_degenerate_fits_keep_lstsqs_minimum_norm_multiplier(paper_robot, kind):
    """Rank-deficient fits (C of rank 2, a stuck motor and others on their limits, fewer than 3 free joints)
    do not use the normal equations: the measure is the lstsq form's exactly, lstsq's minimum-norm multiplier,
    and the SVD reference's. A failed motor (lower == upper == 0) and all casters steered alike (full rank on
    the paper robot) agree on either route."""
    rng = np.random.default_rng(3)
    lower, upper = paper_robot.torque_limits()
    for _ in range(50):
        steer = rng.uniform(-np.pi, np.pi, paper_robot.n)
        if kind == "aligned":
            steer = np.full(paper_robot.n, steer[0]) + rng.normal(0, 1e-12, paper_robot.n)
        C = paper_robot.constraint_matrix(steer)
        lo, up = lower.copy(), upper.copy()
        tau = rng.uniform(0.5 * lo, 0.5 * up)
        if kind == "coincident":  # rows of rank 2: the third column a combination of the first two
            C = C.copy()
            C[:, 2] = 0.3 * C[:, 0] - 0.7 * C[:, 1]
        elif kind == "failed":  # a motor that gives no torque: lower == upper == 0
            j = int(rng.integers(0, 8))
            lo[j] = up[j] = tau[j] = 0.0
        elif kind == "stuck":  # stuck at a torque, and five more on their limits: two free joints
            idx = rng.choice(8, 6, replace=False)
            lo[idx[0]] = up[idx[0]] = tau[idx[0]] = 1.5
            tau[idx[1:]] = np.where(rng.uniform(size=5) < 0.5, lo[idx[1:]], up[idx[1:]])
        elif kind == "two_free":
            idx = rng.choice(8, 6, replace=False)
            tau[idx] = up[idx]
        g = rng.normal(0, 10, 8)
        a = kkt_residual(Interval(g), C, lo, up, tau)
        b = _kkt_residual_lstsq(Interval(g), C, lo, up, tau)
        small = _kkt_small(g.tolist(), None, C.tolist(), lo.tolist(), up.tolist(), tau.tolist(), 1e-9)
        s = svd_reference(g, g, C, lo, up, tau)
        if kind in ("coincident", "two_free", "stuck"):
            assert small is None
        if small is None:
            assert a == b
        else:
            assert abs(a - b) <= 1e-12 * (1 + np.abs(g).max())
        assert abs(a - s) <= 1e-10 * (1 + np.abs(g).max()) + 1e-7 * abs(s), (a, s)


def test_large_or_wide_fits_go_through_lstsq(monkeypatch):
    """More than KKT_SMALL_ROWS joints, or more than three columns (active friction circles): lstsq's route."""
    rng = np.random.default_rng(5)
    for m, p in [(feas.KKT_SMALL_ROWS + 2, 3), (8, 5)]:
        C = rng.normal(size=(m, p))
        lo, up = _box(m)
        g = rng.normal(size=m)
        tau = rng.uniform(-4, 4, m)
        monkeypatch.setattr(feas, "_kkt_small", lambda *a: pytest.fail("fast path taken"))
        assert kkt_residual(Interval(g), C, lo, up, tau) == _kkt_residual_lstsq(Interval(g), C, lo, up, tau)
        monkeypatch.undo()
