"""The agreement suite on the transmission corpus (issue 30: the coupled and the differential caster robots,
motor torques through G): every pair of convex backends agrees to the suite's tolerances, every result meets
C_m^T tau_m = F and the motors' limits."""

from __future__ import annotations

import pytest

from studies import agreement as A

BACKENDS = ["clarabel", "cvxpy", "daqp", "osqp", "qpsolvers:quadprog"]


@pytest.fixture(scope="module")
def report():
    return A.run_suite(cases=A.transmission_corpus(), backends=BACKENDS, include_paper=False)


def test_every_configuration_ran_on_both_robots(report):
    assert report.n_cases == 32
    for key, s in report.singles.items():
        assert s["optimal"] > 0 and s["saturated"] > 0, key


def test_pairs_agree(report):
    bad = {}
    for (label, a, b), ps in report.pairs.items():
        if ps.max_dtau > A.TORQUE_TOL or ps.max_dH > A.OBJECTIVE_TOL or ps.deviations or ps.mismatches or ps.failures:
            bad[(label, a, b)] = (ps.max_dtau, ps.max_dH, ps.failures[:2])
    assert not bad


def test_results_meet_the_wrench_and_the_motor_limits(report):
    assert not {k: s["violations"][:3] for k, s in report.singles.items() if s["violations"]}
    assert not {k: s["error_examples"] for k, s in report.singles.items() if s["errors"]}
