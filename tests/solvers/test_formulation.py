"""Formulation unit tests (issue 4): the smoothing envelopes, the QP liftings' objective, a hand-derived case."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from allocator import allocate, build_problem, load_robot, make_options
from allocator.energy import smooth_abs, smooth_pos
from solvers.qp import envelope_abs, layout_for

CONVEX_BACKENDS = ["osqp", "clarabel", "cvxpy", "daqp", "qpsolvers:daqp", "qpsolvers:quadprog", "qpsolvers:proxqp",
                   "qpsolvers:piqp", "qpsolvers:highs"]


# --- smoothing envelopes --------------------------------------------------------------------------
@pytest.mark.parametrize("delta", [0.01, 0.1, 1.0])
def test_smooth_abs_is_the_shifted_moreau_envelope(delta):
    for x in np.linspace(-3 * delta, 3 * delta, 41):
        env = minimize_scalar(lambda z: abs(z) + (x - z) ** 2 / (2 * delta), bounds=(-4 * delta, 4 * delta),
                              method="bounded", options={"xatol": 1e-12}).fun
        assert env + delta / 2 == pytest.approx(float(smooth_abs(x, delta)), abs=1e-9)
        assert float(envelope_abs(x, delta)) + delta / 2 == pytest.approx(float(smooth_abs(x, delta)), abs=1e-15)


@pytest.mark.parametrize("delta", [0.01, 0.1, 1.0])
def test_smooth_pos_is_the_envelope_of_width_2delta_shifted(delta):
    # s_delta(y) = min_z [z]+ + (y + delta - z)^2 / (4 delta) = A_delta(y)/2 + y/2 + delta/4
    for y in np.linspace(-3 * delta, 3 * delta, 41):
        env = minimize_scalar(lambda z: max(z, 0.0) + (y + delta - z) ** 2 / (4 * delta),
                              bounds=(-5 * delta, 5 * delta), method="bounded", options={"xatol": 1e-12}).fun
        assert env == pytest.approx(float(smooth_pos(y, delta)), abs=1e-9)
        assert float(envelope_abs(y, delta)) / 2 + y / 2 + delta / 4 == pytest.approx(float(smooth_pos(y, delta)),
                                                                                      abs=1e-15)


def test_exact_limits_of_the_identities():
    y = np.linspace(-2, 2, 9)
    assert np.allclose(envelope_abs(y, 0.0) / 2 + y / 2, np.maximum(y, 0))


# --- the lifted QP's objective equals the criterion ------------------------------------------------
def _problem(criterion, delta, seed=0):
    rng = np.random.default_rng(seed)
    robot = load_robot("paper-4pcw")
    phi = rng.uniform(-np.pi, np.pi, 4)
    qd = rng.normal(0, 2, 8)
    qd[3] = 0.0
    return build_problem(robot, phi, rng.normal(0, [40, 40, 10]), qd, criterion, options=make_options(delta=delta))


def _lift(layout, crit, tau):
    """The lifting's partial minimiser at tau: w = clip(tau, +-delta), t = |tau - w|."""
    x = np.zeros(layout.nx)
    m = layout.m
    x[:m] = tau
    if layout.energy:
        w = np.clip(tau, -crit.delta, crit.delta) if layout.smooth else np.zeros(m)
        if layout.smooth:
            x[layout.i_w:layout.i_w + m] = w
        x[layout.i_t:layout.i_t + m] = np.abs(tau - w)
    if layout.barrier and layout.conic:
        s = np.sqrt((crit.upper - tau) * (tau - crit.lower))
        x[layout.i_s:layout.i_s + m] = s
        x[layout.i_v:layout.i_v + m] = 1 / s
        x[layout.i_z:layout.i_z + m] = 1 / s**2
    return x


@pytest.mark.parametrize("criterion,delta,conic", [("energy", 0.01, False), ("energy", 0.0, False),
                                                   ("energy", 0.5, False), ("min_norm", 0.01, False),
                                                   ("feasible_zone", 0.01, True), ("energy_zone", 0.01, True),
                                                   ("energy_zone", 0.0, True)])
def test_lifted_objective_equals_criterion_value(criterion, delta, conic):
    p = _problem(criterion, delta)
    lay = layout_for(p, conic=conic)
    Px, q, Ax, lo, up = lay.fill(p)
    const = lay.constant(p)
    rng = np.random.default_rng(1)
    for scale in (1e-3, 0.02, 1.0, 3.0):
        tau = np.clip(rng.normal(0, scale, p.m), 0.9 * p.lower, 0.9 * p.upper)
        x = _lift(lay, p.criterion, tau)
        assert lay.objective(x, Px, q, const) == pytest.approx(p.criterion.value(tau), rel=1e-12, abs=1e-12)
        # the lifted point satisfies the linear rows except C^T tau = F (not imposed on a random tau)
        ax = lay.A_matrix(Ax) @ x
        assert np.all(ax[3:] >= lo[3:] - 1e-12) and np.all(ax[3:] <= up[3:] + 1e-12)
        if conic:
            Acx, b = lay.conic_data(p, Px, q, Ax, lo, up)
            s = b - lay.conic_A_matrix(Acx) @ x
            cp = lay.conic_pattern
            nz = cp["n_zero"]
            assert np.all(s[nz:nz + cp["n_nonneg"]] >= -1e-12)
            for k in range(cp["n_soc"]):
                blk = s[cp["soc_start"] + 3 * k: cp["soc_start"] + 3 * k + 3]
                assert blk[0] >= np.linalg.norm(blk[1:]) - 1e-9


@pytest.mark.parametrize("criterion,delta", [("energy", 0.01), ("energy", 0.0), ("min_norm", 0.01)])
def test_qp_optimum_objective_equals_criterion(criterion, delta):
    """At OSQP's optimum of the lifted QP the objective equals criterion.value(tau) to 1e-9."""
    import osqp

    from solvers.osqp_ import SETTINGS
    for seed in range(5):
        p = _problem(criterion, delta, seed)
        lay = layout_for(p)
        Px, q, Ax, lo, up = lay.fill(p)
        const = lay.constant(p)
        s = osqp.OSQP()
        s.setup(lay.P_matrix(Px), q, lay.A_matrix(Ax), lo, up, **SETTINGS)
        res = s.solve(raise_error=False)
        if res.info.status_val != osqp.SolverStatus.OSQP_SOLVED:
            continue  # infeasible draw
        tau = res.x[:p.m]
        assert lay.objective(res.x, Px, q, const) == pytest.approx(p.criterion.value(tau), abs=1e-9)


# --- a hand-derived two-wheel case -----------------------------------------------------------------
A, R, B = 0.3, 0.05, 0.05


def _two_wheels():
    wheel = {"radius": R, "offset": B, "mass": 2.0}
    return load_robot({"wheels": [dict(wheel, x=A, y=0.0), dict(wheel, x=-A, y=0.0)],
                       "platform": {"mass": 30.0, "inertia": 1.0},
                       "limits": {"lower": [-10.0] * 4, "upper": [10.0] * 4}})


def test_hand_derived_constraint_matrix():
    # phi = 0: rolling rows (1/r, 0, 0); steering rows (0, 1/b, x/b - 1)
    C = _two_wheels().constraint_matrix([0.0, 0.0])
    expect = np.array([[1 / R, 0, 0], [0, 1 / B, A / B - 1], [1 / R, 0, 0], [0, 1 / B, -A / B - 1]])
    assert np.allclose(C, expect)


@pytest.mark.parametrize("backend", CONVEX_BACKENDS)
@pytest.mark.parametrize("delta", [0.01, 0.0])
def test_hand_derived_two_wheel_energy(backend, delta):
    """F = (100, 10, 1), qdot = (2, 0, 0, 0), steering 0, energy.

    Steering torques follow from statics alone: tau2 + tau4 = b f_y = 0.5 and 5 tau2 - 7 tau4 = m_z = 1, so
    tau2 = 0.375, tau4 = 0.125. Rolling: tau1 + tau3 = r f_x = 5; with both positive the energy is
    kb (tau1^2 + tau3^2) + (ka + 2) tau1 + ka tau3 + const, stationary at tau3 - tau1 = 2 / (2 kb):
    tau1 = (5 - 1/kb) / 2, tau3 = (5 + 1/kb) / 2. All |tau| > delta, so the smoothing does not move it.
    """
    robot = _two_wheels()
    kb = robot.kappa_b[0]
    r = allocate(robot, [0.0, 0.0], [100.0, 10.0, 1.0], [2.0, 0.0, 0.0, 0.0], criterion="energy",
                 backend=backend, delta=delta)
    expect = np.array([(5 - 1 / kb) / 2, 0.375, (5 + 1 / kb) / 2, 0.125])
    assert r.status == "optimal"
    assert np.max(np.abs(r.torques - expect)) <= 1e-6


@pytest.mark.parametrize("backend", CONVEX_BACKENDS)
def test_hand_derived_two_wheel_saturated(backend):
    """f_x = 1000 needs tau1 + tau3 = 50 > 2 * 10: the closest wrench has tau1 = tau3 = 10, f_x = 400, and
    the steering pair still meets f_y, m_z: unallocated (600, 0, 0)."""
    r = allocate(_two_wheels(), [0.0, 0.0], [1000.0, 10.0, 1.0], [2.0, 0.0, 0.0, 0.0], criterion="energy",
                 backend=backend)
    assert r.status == "saturated"
    assert np.allclose(r.unallocated_wrench, [600.0, 0.0, 0.0], atol=1e-6)
    assert np.allclose(r.torques[[0, 2]], 10.0, atol=1e-9)
    assert np.all(r.torques <= 10.0) and np.all(r.torques >= -10.0)


def test_convex_backends_refuse_paper():
    from allocator import UnsupportedCriterionError
    with pytest.raises(UnsupportedCriterionError, match="non-convex"):
        allocate("paper-4pcw", [0, 0, 0, 0], [1, 0, 0], criterion="paper", backend="osqp")
