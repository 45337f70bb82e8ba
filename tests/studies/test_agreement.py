"""The solver-agreement suite on a deterministic subset of the corpus (issue 4).

Subset: every SUBSET_STEP-th case of studies.agreement.corpus() (the paper trajectory, its scaled-up
wrenches, and random robots n = 2..8 at wrench fractions 1e-4 ... 2 of the limit), sized so that this file
runs in about a minute on the 2-core CI machine; `pcw-allocator agree` runs the whole corpus. Assertions are
the suite's own: every pair of convex backends agrees to 1e-4 N m and 1e-6 max(1,|H|), every result meets
C^T tau = F to 1e-6 and the limits, saturated cases agree on the unallocated wrench.
"""

from __future__ import annotations

import numpy as np
import pytest

from studies import agreement as A

SUBSET_STEP = 3
LOCAL = A.LOCAL  # gpm (plain), gpm-scaled, newton


@pytest.fixture(scope="module")
def cases():
    return A.corpus()[::SUBSET_STEP]


REFERENCE_EVERY = 4  # of the subset: the outside reference on 56 cases x 6 configurations


@pytest.fixture(scope="module")
def convex_report(cases):
    names = sorted({n for c, d in A.CONFIGS for n in A.available_backends(c, 0.01 if d is None else d)} - set(LOCAL))
    return A.run_suite(cases=cases, backends=names, include_paper=False, reference_every=REFERENCE_EVERY)


def test_corpus_is_fixed_and_large():
    full = A.corpus()
    assert len(full) >= 500
    again = A.corpus()
    assert [c.label for c in full] == [c.label for c in again]
    assert all(np.array_equal(a.wrench, b.wrench) for a, b in zip(full, again))
    ns = {c.robot.n for c in full}
    assert ns == set(range(2, 9))
    # mixed-sign joint velocities and wrenches beyond the limits are in it
    assert any((c.joint_velocity > 0).any() and (c.joint_velocity < 0).any() for c in full)
    assert any("frac=2" in c.label for c in full)


def test_every_convex_configuration_ran(convex_report):
    labels = {k[0] for k in convex_report.pairs}
    assert labels == {A.config_label(c, d) for c, d in A.CONFIGS}
    for key, s in convex_report.singles.items():
        assert s["optimal"] > 0, key
        assert s["saturated"] > 0, key  # the corpus reaches beyond the limits


def test_every_backend_at_most_the_outside_reference(convex_report):
    """Every convex backend's converged optimal answer against the outside reference (cvxpy + Clarabel on the
    spec's formulas, studies/reference.py), not only against the other backends: none above its optimum by more
    than the certificate's tolerance plus the reference's own resolution, on every configuration."""
    compared = {k: s["reference_cases"] for k, s in convex_report.singles.items()}
    assert all(n >= 40 for n in compared.values()), compared
    above = {k: s["above_reference"][:3] for k, s in convex_report.singles.items() if s["above_reference"]}
    assert not above
    worst = max(s["max_above_reference"] for s in convex_report.singles.values())
    assert worst <= 1e-6, worst


@pytest.mark.parametrize("config", [A.config_label(c, d) for c, d in A.CONFIGS])
def test_convex_pairs_agree(convex_report, config):
    bad = {}
    for (label, a, b), ps in convex_report.pairs.items():
        if label != config:
            continue
        assert ps.max_dtau <= A.TORQUE_TOL, (a, b, ps.worst)
        assert ps.max_dH <= A.OBJECTIVE_TOL, (a, b)
        assert ps.max_dwrench <= A.WRENCH_TOL * 1e3, (a, b)
        assert ps.deviations == 0 and ps.mismatches == 0, (a, b, ps.failures[:3])
        if ps.failures:
            bad[(a, b)] = ps.failures[:3]
    # no failed solve either: every convex backend answers every case (issue 4's near-limit SQP failures
    # of the exact energy_zone are fixed, allocator/sqp.py)
    assert not bad, f"{config}: {bad}"


def test_results_meet_wrench_and_limits(convex_report, cases):
    bad = {k: s["violations"][:3] for k, s in convex_report.singles.items() if s["violations"]}
    assert not bad
    errors = {k: s["error_examples"] for k, s in convex_report.singles.items() if s["errors"]}
    assert not errors


@pytest.mark.parametrize("local", ["gpm", "gpm-scaled", "newton"])
@pytest.mark.parametrize("config", [("energy", 0.01), ("min_norm", None), ("feasible_zone", None),
                                    ("energy_zone", 0.01)])
def test_local_backends_agree_with_clarabel(cases, local, config):
    if local not in A.available_backends(config[0], 0.01):
        pytest.skip(f"{local} not available")
    rep = A.run_suite(cases=cases[::2], configs=(config,), backends=["clarabel", local], include_paper=False)
    (ps,) = rep.pairs.values()
    assert ps.errors == 0 and ps.mismatches == 0
    # wherever the local backend says it converged, it reached clarabel's optimum
    assert ps.max_dtau <= A.TORQUE_TOL, (ps.worst, ps.failures[:3])
    assert ps.deviations == 0, ps.failures[:3]
    # newton and scaled gpm always converge; plain gpm (steepest descent) may stop at its 20000-iteration
    # cap on badly conditioned random robots, and then says so (converged = False), on a small minority
    assert ps.unconverged <= (0.1 * ps.cases if local == "gpm" else 0), ps.failures[:5]


def test_local_backends_on_paper_agree_from_the_same_start(cases):
    names = [n for n in A.available_backends("paper", 0.01) if n in LOCAL]
    if len(names) < 2:
        pytest.skip("needs both local backends (gpm, newton)")
    rep = A.run_suite(cases=cases, configs=(), backends=names, include_paper=True)
    assert len(rep.pairs) == len(names) * (len(names) - 1) // 2
    for (_, a, b), ps in rep.pairs.items():
        assert ps.errors == 0, (a, b)
        # from the same start all reach the same stationary point of the same non-convex function, wherever
        # both say they converged; plain gpm's non-convergence (iteration cap) is reported, on a minority
        assert ps.deviations == 0 and ps.mismatches == 0, (a, b, A.format_report(rep))
        assert ps.unconverged <= 0.1 * ps.cases, (a, b, A.format_report(rep))


def test_scaled_gpm_is_a_variant_with_its_own_options():
    """gpm-scaled runs the gpm backend with preconditioner "diagonal", gpm with "none" (the paper's)."""
    assert A.VARIANTS["gpm"] == ("gpm", {"preconditioner": "none"})
    assert A.VARIANTS["gpm-scaled"] == ("gpm", {"preconditioner": "diagonal"})
    for crit, delta in A.CONFIGS:
        names = A.available_backends(crit, 0.01 if delta is None else delta)
        assert ("gpm" in names) == ("gpm-scaled" in names), (crit, delta)


def test_report_verdict_separates_iteration_caps_from_disagreements():
    """A backend that stopped at its cap and said so claims no optimum: listed, not a disagreement; a
    deviation, a status mismatch or a failed solve is."""
    def report(**counts):
        ps = A.PairStats(cases=1, **counts)
        ps.failures.append(("case", "x"))
        return A.Report(pairs={("energy d=0.01", "a", "b"): ps}, singles={}, n_cases=1, seconds=0.0)
    assert report(unconverged=1).ok
    assert "stopped at its iteration cap" in A.format_report(report(unconverged=1))
    for bad in ("deviations", "mismatches", "errors"):
        rep = report(**{bad: 1})
        assert not rep.ok
        assert "DISAGREEMENTS" in A.format_report(rep)


# --- friction circles (issue 15) ------------------------------------------------------------------------
CIRCLE_SUBSET_STEP = 2


@pytest.fixture(scope="module")
def circle_cases():
    return A.circle_corpus()[::CIRCLE_SUBSET_STEP]


@pytest.fixture(scope="module")
def circle_report(circle_cases):
    """Every exact circle backend the registry lists, and osqp for the polygons (the qpsolvers family runs in
    `pcw-allocator agree --circle-only`)."""
    kinds = A.circle_backends("energy", 0.01)
    names = [n for n, k in kinds.items() if k == "exact"] + [n for n in ("osqp",) if kinds.get(n) == "polygon"]
    return A.run_circle_suite(cases=circle_cases, backends=names)


def test_circle_corpus_is_fixed_and_covers_the_cases():
    full = A.circle_corpus()
    assert [c.label for c in full] == [c.label for c in A.circle_corpus()]
    assert all(c.robot.traction_model == "circle" for c in full)
    assert {c.robot.n for c in full} >= {3, 4, 5, 6}
    assert any(c.robot.com_height == 0 for c in full) and any(c.robot.com_height > 0 for c in full)
    assert any(c.acceleration is None for c in full) and any(c.acceleration is not None for c in full)
    lifting = [c for c in full if c.acceleration is not None and c.robot.normal_forces(c.acceleration)[1]]
    assert {c.robot.n for c in lifting} >= {4, 5}  # a wheel lifts off (the paper robot and a 5-wheel one)
    assert any("frac=2" in c.label for c in full) and any("frac=0.01" in c.label for c in full)


def test_circle_backends_come_from_the_registry():
    from allocator.backends import backend_specs

    specs = backend_specs(include_missing=False)
    for name, kind in A.circle_backends("energy", 0.01).items():
        spec = specs[A.VARIANTS.get(name, (name, {}))[0]]
        assert spec.circle and kind == ("polygon" if spec.circle == "polygon" else "exact")
    # every installed backend the registry says solves circles is in the suite
    assert {n for n, s in specs.items() if s.circle and s.installed} <= set(A.circle_backends("energy", 0.01))


def test_circle_suite_ran_below_and_beyond_reach(circle_report):
    assert circle_report.singles
    for key, s in circle_report.singles.items():
        assert s["optimal"] > 0 and s["saturated"] > 0, key
        assert s["errors"] == 0, (key, s["error_examples"])


def test_circle_exact_backends_agree(circle_report):
    if not circle_report.pairs:
        pytest.skip("needs two exact circle backends (clarabel, cvxpy)")
    for key, ps in circle_report.pairs.items():
        assert ps.max_dtau <= A.TORQUE_TOL and ps.max_dH <= A.OBJECTIVE_TOL, (key, ps.worst)
        assert ps.deviations == 0 and ps.mismatches == 0 and ps.errors == 0, (key, ps.failures[:3])


def test_circle_polygon_within_its_bound(circle_report):
    if not circle_report.polygons:
        pytest.skip("needs an exact and a polygon circle backend")
    for key, p in circle_report.polygons.items():
        assert p.violations == 0, (key, p.failures[:3])
        assert p.both_optimal > 0 and p.sides
        assert p.max_gap <= p.max_gap_bound + A.OBJECTIVE_TOL, key


def test_circle_solutions_inside_mu_n(circle_report):
    bad = {k: s["violations"][:3] for k, s in circle_report.singles.items() if s["violations"]}
    assert not bad
    for key, s in circle_report.singles.items():
        assert s["max_contact_excess"] <= A.CONTACT_TOL, key
    assert circle_report.ok
    assert "all agree" in A.format_circle_report(circle_report)


def test_contact_excess_counts_force_on_a_lifted_wheel():
    from allocator.presets import preset
    from allocator.robot import build_robot

    r = build_robot(A.circle_description(preset("paper-4pcw"), 0.6, 0.5))
    N = np.array([0.0, 200.0, 300.0, 206.3])
    tau = np.zeros(8)
    assert A.contact_excess(r, tau, N) <= 0
    tau[0] = 1e-3  # a small force on the lifted wheel 0
    assert A.contact_excess(r, tau, N) > A.CONTACT_TOL
    tau[:] = 0
    tau[2] = 0.6 * 200.0 * r.radius[1] * (1 + 1e-6)  # wheel 1 just outside its circle
    assert A.contact_excess(r, tau, N) == pytest.approx(1e-6, rel=1e-3)
