"""The agreement suite on the transmission corpus (issue 30: the coupled and the differential caster robots,
motor torques through G): every pair of convex backends agrees to the suite's tolerances, every result meets
C_m^T tau_m = F and the motors' limits. One known defect is recorded, not hidden: Clarabel (equilibration off,
solvers/clarabel_.py) on the exact energy_zone at 0.999 of the reachable wrench stops "Solved" up to 4 % above
the optimum the other backends agree on (its KKT measure ~5e7); with Clarabel's equilibration on it finds it."""

from __future__ import annotations

import pytest

from studies import agreement as A

BACKENDS = ["clarabel", "cvxpy", "daqp", "osqp", "qpsolvers:quadprog"]
KNOWN = {("energy_zone d=0", "clarabel")}  # the defect of the module docstring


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
        if (label, a) in KNOWN or (label, b) in KNOWN:
            continue
        if ps.max_dtau > A.TORQUE_TOL or ps.max_dH > A.OBJECTIVE_TOL or ps.deviations or ps.mismatches or ps.failures:
            bad[(label, a, b)] = (ps.max_dtau, ps.max_dH, ps.failures[:2])
    assert not bad


def test_known_clarabel_defect_is_still_there(report):
    """When this fails, the defect is fixed: drop it from KNOWN and the module docstring."""
    devs = [ps for (label, a, b), ps in report.pairs.items() if label == "energy_zone d=0" and "clarabel" in (a, b)]
    assert devs and all(ps.deviations > 0 for ps in devs)
    assert all(ps.max_dtau < 1e-3 for ps in devs)  # close in the torques: a barrier's steep objective apart


def test_results_meet_the_wrench_and_the_motor_limits(report):
    assert not {k: s["violations"][:3] for k, s in report.singles.items() if s["violations"]}
    assert not {k: s["error_examples"] for k, s in report.singles.items() if s["errors"]}
