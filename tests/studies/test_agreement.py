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


@pytest.fixture(scope="module")
def convex_report(cases):
    names = sorted({n for c, d in A.CONFIGS for n in A.available_backends(c, 0.01 if d is None else d)} - set(LOCAL))
    return A.run_suite(cases=cases, backends=names, include_paper=False)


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
