"""studies.bench_metrics.measure: the metrics_overhead target from two real servers (no timing asserted)."""

from __future__ import annotations

import pytest

from studies.bench_metrics import GOAL, measure


@pytest.mark.slow
def test_measure_reports_the_target_from_two_servers():
    out = measure(quick=True)
    (t,) = out["targets"]
    assert t["name"] == "metrics_overhead" and t["goal"] == GOAL == 1.05 and t["op"] == "<="
    assert t["value"] == pytest.approx(t["p50_on_ms"] / t["p50_off_ms"])
    assert t["met"] == (t["value"] <= 1.05)
    assert t["p99_on_ms"] >= t["p50_on_ms"] > 0 and t["p99_off_ms"] >= t["p50_off_ms"] > 0
    # one server measured, the other did not: it is the setting that differs
    assert t["metrics_status"] == {"on": 200, "off": 404}
    assert t["counted_by_server"] == t["requests"] + t["warmup"]
