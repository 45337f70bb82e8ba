"""The fuzz corpus (tests/fuzzgen.py) on every backend: no escaped exception, no non-finite output, no
false "optimal" (each meets the wrench with a finite objective within 1e-5 of the best backend's), no
false saturation (each confirmed by an LP or the strict-feasibility margin). A quick sample here; the
documented 100,000-allocation run is in docs/solvers.md (robustness)."""

from __future__ import annotations

import pytest

from fuzzgen import FAMILIES, Report, make_case, run_case

QUICK = ["osqp", "clarabel", "newton", "daqp", "dual", "qpsolvers:daqp"]


def _run(seeds, backends) -> Report:
    report = Report()
    for seed in seeds:
        run_case(make_case(seed), backends, report)
    return report


def test_quick_fuzz_sample_passes_every_check():
    report = _run(range(0, 140), QUICK)
    assert report.violations == []
    for backend, kinds in report.by_backend.items():
        assert kinds.get("exception", 0) == 0, backend
        assert kinds.get("optimal", 0) > 20 and kinds.get("saturated", 0) > 20, (backend, kinds)


def test_every_family_is_generated():
    assert {make_case(s).family for s in range(len(FAMILIES))} == set(FAMILIES)


@pytest.mark.slow
def test_fuzz_with_the_slow_backends():
    report = _run(range(140, 280), ["gpm", "cvxpy", "qpsolvers:quadprog", "qpsolvers:piqp", "qpsolvers:proxqp"])
    assert report.violations == []


@pytest.mark.slow
def test_longer_fuzz_run(slow_stride):
    report = _run(range(280, 2280, slow_stride), QUICK)
    assert report.violations == []


@pytest.mark.slow
def test_fuzz_large_robots_with_default_options():
    """Robots of up to 32 casters, no time limit (default options): every check holds (how long the calls
    took is reported by the fuzz run, docs/solvers.md, not asserted here)."""
    report = Report(time_limit=None)
    for seed in range(300000, 300030):
        run_case(make_case(seed, max_wheels=32), QUICK, report, time_limit=None)
    assert report.violations == []
