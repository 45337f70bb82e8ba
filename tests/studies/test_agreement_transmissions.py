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


# quadprog's lifted QP of the exact energy (delta = 0) is fragile on these robots: data changed by 3e-14 (the
# compiled Eq. 4) move its answer off the kink by 2^-22 N m, which the certificate refuses (bound 0.74 against a
# tolerance of 5e-7) and says so (converged = False). Such answers are the backend's own; Allocator / allocate
# recover from them (test_quadprogs_uncertified_answers_are_recovered_by_allocate).
SAYS_SO = {("energy d=0", "qpsolvers:quadprog")}


def _said_so(label, a, b, ps):
    return ps.failures and all(why.startswith("unconverged") for _, why in ps.failures) and (
        (label, a) in SAYS_SO or (label, b) in SAYS_SO)


def test_pairs_agree(report):
    bad = {}
    for (label, a, b), ps in report.pairs.items():
        if ps.max_dtau > A.TORQUE_TOL or ps.max_dH > A.OBJECTIVE_TOL or ps.deviations or ps.mismatches or (
                ps.failures and not _said_so(label, a, b, ps)):
            bad[(label, a, b)] = (ps.max_dtau, ps.max_dH, ps.failures[:2])
    assert not bad


def test_quadprogs_uncertified_answers_are_recovered_by_allocate():
    """Every case where quadprog's own answer at delta = 0 is not certified: allocate() with quadprog answers
    it certified (a fallback's answer, the message saying which), at the objective clarabel reaches alone."""
    from allocator import allocate
    from allocator.backends import backend_spec
    from studies.agreement_suite import run_case

    solver = backend_spec("qpsolvers:quadprog").create()
    seen = 0
    for case in A.transmission_corpus():
        own = run_case(solver, "qpsolvers:quadprog", case, "energy", 0.0)
        if own.status != "optimal" or own.converged:
            continue
        seen += 1
        kw = dict(joint_velocity=case.joint_velocity, failed_joints=case.failed_joints, delta=0.0)
        r = allocate(case.robot, case.steering, case.wrench, criterion="energy", backend="qpsolvers:quadprog", **kw)
        ref = allocate(case.robot, case.steering, case.wrench, criterion="energy", backend="clarabel", **kw)
        assert r.status == "optimal" and r.certified and r.converged and "answered by" in r.message, r.message
        assert r.objective == pytest.approx(ref.objective, rel=1e-6, abs=1e-9)
    assert seen  # the fragile cases are still in the corpus (else SAYS_SO can go)


def test_results_meet_the_wrench_and_the_motor_limits(report):
    assert not {k: s["violations"][:3] for k, s in report.singles.items() if s["violations"]}
    assert not {k: s["error_examples"] for k, s in report.singles.items() if s["errors"]}
