"""Criteria of docs/spec.md section 4: values against the formulas written out, gradients and Hessians against
finite differences (hypothesis property tests), subgradients against one-sided differences, convexity."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from allocator.criteria import CRITERIA, Criterion

M = 8
KA = np.tile([3.39, 2.98], 4)
KB = np.tile([2.31, 1.40], 4)
LO = -np.tile([5.3, 4.6], 4)
UP = np.tile([5.3, 4.6], 4)
H = 1e-6  # finite-difference step

finite = dict(allow_nan=False, allow_infinity=False)
torques = st.lists(st.floats(-0.98, 0.98, **finite), min_size=M, max_size=M).map(lambda f: np.array(f) * UP)
velocities = st.lists(st.floats(-8.0, 8.0, **finite), min_size=M, max_size=M).map(np.array)
weights = st.lists(st.floats(0.1, 10.0, **finite), min_size=M, max_size=M).map(np.array)
deltas = st.sampled_from([0.01, 0.05, 0.1])


def crit(name, qd, delta=0.01, w=None, zone_weight=1.0):
    return Criterion(name, LO, UP, qd, KA, KB, delta=delta, weights=w, zone_weight=zone_weight)


def away_from_kinks(tau, qd, delta):
    """True when no joint is within a few FD steps of a point where the second derivative jumps."""
    y = np.sign(qd) * tau
    pts = [tau - delta, tau + delta, y - delta, y + delta] if delta > 0 else [tau, y]
    return all(np.min(np.abs(p)) > 20 * H for p in pts)


def fd_per_joint(f, tau):
    """Central differences of a separable function, one joint at a time (vector of d f_j / d tau_j)."""
    e = np.eye(M) * H
    return np.array([(f(tau + e[j])[j] - f(tau - e[j])[j]) / (2 * H) for j in range(M)])


@settings(max_examples=60, deadline=None)
@given(tau=torques, qd=velocities, delta=deltas, name=st.sampled_from(sorted(CRITERIA)), w=weights)
def test_gradient_matches_finite_differences(tau, qd, delta, name, w):
    assume(away_from_kinks(tau, qd, delta))
    c = crit(name, qd, delta, w)
    num = fd_per_joint(lambda t: c.terms(t)[0], tau)
    np.testing.assert_allclose(c.gradient(tau), num, rtol=1e-5, atol=1e-6)
    # and the total: H(tau + h v) - H(tau - h v) = 2 h grad.v for a random direction
    v = np.cos(np.arange(M) + tau.sum())
    dirnum = (c.value(tau + H * v) - c.value(tau - H * v)) / (2 * H)
    assert abs(dirnum - c.gradient(tau) @ v) <= 1e-5 * (1 + abs(dirnum))


@settings(max_examples=60, deadline=None)
@given(tau=torques, qd=velocities, delta=deltas, name=st.sampled_from(sorted(CRITERIA)), w=weights)
def test_hessian_diagonal_matches_finite_differences(tau, qd, delta, name, w):
    assume(away_from_kinks(tau, qd, delta))
    c = crit(name, qd, delta, w)
    num = fd_per_joint(lambda t: c.terms(t)[1], tau)
    np.testing.assert_allclose(c.hessian_diagonal(tau), num, rtol=1e-4, atol=1e-4)


@settings(max_examples=40, deadline=None)
@given(tau=torques, qd=velocities, delta=deltas, w=weights, zw=st.floats(0.1, 10.0))
def test_values_are_the_formulas(tau, qd, delta, w, zw):
    """Each criterion's value from docs/spec.md section 4's table, written out independently here."""
    d = delta
    sabs = np.where(np.abs(tau) <= d, tau**2 / (2 * d) + d / 2, np.abs(tau))
    y = np.sign(qd) * tau
    spos = np.where(y < -d, 0.0, np.where(y > d, y, (y + d) ** 2 / (4 * d)))
    P = KB * tau**2 + KA * sabs + np.abs(qd) * spos
    zone = 1.0 / ((UP - tau) * (tau - LO))
    expect = {"energy": P.sum(), "feasible_zone": zone.sum(), "energy_zone": P.sum() + zw * zone.sum(),
              "paper": (P * zone).sum(), "min_norm": (w * tau**2).sum()}
    for name, val in expect.items():
        assert crit(name, qd, d, w, zw).value(tau) == pytest.approx(val, rel=1e-12)


magnitudes = st.lists(st.floats(0.0101, 4.5, **finite), min_size=M, max_size=M).map(np.array)
signs = st.lists(st.sampled_from([-1.0, 1.0]), min_size=M, max_size=M).map(np.array)


@settings(max_examples=40, deadline=None)
@given(mag=magnitudes, sgn=signs, qd=velocities)
def test_smoothing_is_exact_outside_the_zone(mag, sgn, qd):
    """Where every |tau_j| > delta (so |sign(qd) tau_j| > delta too) the smoothed energy is the exact
    power of Eq. 22."""
    d = 0.01
    tau = mag * sgn
    c = crit("energy", qd, d)
    exact = KB * tau**2 + KA * np.abs(tau) + np.maximum(tau * qd, 0.0)
    assert c.value(tau) == pytest.approx(exact.sum(), rel=1e-12)
    assert c.exact_power(tau).total == pytest.approx(exact.sum(), rel=1e-12)


@pytest.mark.parametrize("qd", [2.5, -1.5, 0.0])
def test_exact_subgradient_at_the_kink_against_one_sided_differences(qd):
    """delta = 0: at tau_j = 0 the subdifferential is [left derivative, right derivative]."""
    qdv = np.full(M, qd)
    c = crit("energy", qdv, delta=0.0)
    tau = np.zeros(M)
    lo, hi = c.subgradient_interval(tau)
    e = np.eye(M) * 1e-7
    right = np.array([(c.terms(tau + e[j])[0][j] - c.terms(tau)[0][j]) / 1e-7 for j in range(M)])
    left = np.array([(c.terms(tau)[0][j] - c.terms(tau - e[j])[0][j]) / 1e-7 for j in range(M)])
    np.testing.assert_allclose(lo, left, atol=1e-5)
    np.testing.assert_allclose(hi, right, atol=1e-5)
    assert np.all(lo < hi)


@settings(max_examples=60, deadline=None)
@given(tau=torques, qd=velocities, delta=deltas,
       name=st.sampled_from(["energy", "feasible_zone", "energy_zone", "min_norm"]))
def test_convex_criteria_have_nonnegative_curvature(tau, qd, delta, name):
    assert np.all(crit(name, qd, delta).hessian_diagonal(tau) >= 0)


def test_paper_criterion_is_not_convex():
    """docs/spec.md: P / g is not convex in general. Exhibit negative curvature by second differences of the value
    (not the Hessian formula): it appears where P increases while 1/g still decreases, i.e. between P's
    minimiser (near 0) and the box centre, so with asymmetric limits (here [-1, 5] N m)."""
    lo, up = np.full(M, -1.0), np.full(M, 5.0)
    c = Criterion("paper", lo, up, np.full(M, 5.0), KA, KB, delta=0.01)
    tau = np.linspace(-0.9, 4.9, M * 400).reshape(400, M)
    h = 1e-4
    second = np.array([(c.terms(t + h)[0] - 2 * c.terms(t)[0] + c.terms(t - h)[0]) / h**2 for t in tau])
    assert np.min(second) < -0.1
    assert CRITERIA["paper"].convex is False


def test_barrier_criteria_are_infinite_outside_the_open_box():
    qd = np.zeros(M)
    for name in ("feasible_zone", "energy_zone", "paper"):
        c = crit(name, qd)
        assert c.value(UP) == np.inf and c.value(LO * 1.01) == np.inf
        assert np.isfinite(c.value(0.5 * UP))
    for name in ("energy", "min_norm"):
        assert np.isfinite(crit(name, qd).value(UP * 2))


def test_unknown_criterion_names_itself():
    with pytest.raises(ValueError, match="criterion.*'fastest'"):
        crit("fastest", np.zeros(M))


@settings(max_examples=40, deadline=None)
@given(tau=torques, qd=velocities, delta=st.sampled_from([0.0, 0.01, 0.1]), w=weights)
def test_values_fast_path_equals_terms(tau, qd, delta, w):
    """Criterion.values (the objective of every result, without derivatives) is terms()[0], per joint."""
    for name in CRITERIA:
        c = crit(name, qd, delta, w)
        np.testing.assert_allclose(c.values(tau), c.terms(tau)[0], rtol=1e-13, atol=1e-13)


@settings(max_examples=40, deadline=None)
@given(tau=torques, qd=velocities)
def test_exact_power_is_eq_14(tau, qd):
    """Output [tau qdot]+ and loss kappa_a |tau| + kappa_b tau^2 summed over joints (Eqs. 14, 15, 21)."""
    p = crit("energy", qd).exact_power(tau)
    out = sum(max(t * v, 0.0) for t, v in zip(tau, qd))
    loss = sum(a * abs(t) + b * t * t for t, a, b in zip(tau, KA, KB))
    assert p.output == pytest.approx(out, rel=1e-12, abs=1e-12)
    assert p.loss == pytest.approx(loss, rel=1e-12)
    assert p.total == pytest.approx(out + loss, rel=1e-12)


@pytest.mark.parametrize("name", ["energy", "min_norm"])
@pytest.mark.parametrize("delta", [0.0, 0.01])
def test_gradient_alone_equals_the_terms_gradient_bit_for_bit(name, delta):
    """Criterion.gradient computes only the gradient for plain sums: the same numbers as terms()[1]."""
    rng = np.random.default_rng(3)
    for _ in range(20):
        tau = rng.normal(scale=0.05, size=8) * rng.choice([1, 100], size=8)
        qd = rng.normal(size=8) * rng.choice([0, 1], size=8)
        c = Criterion(name, -np.full(8, 10.0), np.full(8, 10.0), qd, np.full(8, 3.39), np.full(8, 2.31),
                      delta=delta, weights=rng.uniform(0.5, 2, size=8) if name == "min_norm" else None)
        assert np.array_equal(c.gradient(tau), c.terms(tau)[1])
