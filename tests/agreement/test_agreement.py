"""The solver-agreement suite on a deterministic subset of the corpus (issue 4).

Subset: every SUBSET_STEP-th case of allocator.agreement.corpus() (the paper trajectory, its scaled-up
wrenches, and random robots n = 2..8 at wrench fractions 1e-4 ... 2 of the limit), sized so that this file
runs in about a minute on the 2-core CI machine; `pcw-allocator agree` runs the whole corpus. Assertions are
the suite's own: every pair of convex backends agrees to 1e-4 N m and 1e-6 max(1,|H|), every result meets
C^T tau = F to 1e-6 and the limits, saturated cases agree on the unallocated wrench.
"""

from __future__ import annotations

import numpy as np
import pytest

from allocator import agreement as A

SUBSET_STEP = 5
LOCAL = ("gpm", "newton")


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
    bad = {(a, b): ps.failures[:3] for (label, a, b), ps in convex_report.pairs.items()
           if label == config and ps.failures}
    worst = max((ps.max_dtau for (label, _, _), ps in convex_report.pairs.items() if label == config), default=0)
    assert not bad, f"{config}: {bad}"
    assert worst <= A.TORQUE_TOL


def test_results_meet_wrench_and_limits(convex_report):
    bad = {k: s["violations"][:3] for k, s in convex_report.singles.items() if s["violations"]}
    assert not bad
    errors = {k: s["error_examples"] for k, s in convex_report.singles.items() if s["errors"]}
    assert not errors


def test_local_backends_on_paper_agree_from_the_same_start(cases):
    names = [n for n in A.available_backends("paper", 0.01) if n in LOCAL]
    if len(names) < 2:
        pytest.skip("needs both local backends (gpm, newton)")
    rep = A.run_suite(cases=cases, configs=(), backends=names, include_paper=True)
    (ps,) = rep.pairs.values()
    assert ps.errors == 0
    # both end at a stationary point of the same non-convex function; count cases where they coincide
    close = ps.both_optimal + ps.both_saturated - ps.deviations
    assert close >= 0.9 * ps.cases, A.format_report(rep)
