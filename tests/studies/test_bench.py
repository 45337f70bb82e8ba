"""`pcw-allocator bench` in its quickest mode on a tiny subset: the JSON has the expected structure and
finite positive numbers. No timing thresholds here (timings belong to the benchmark, not the tests)."""

from __future__ import annotations

import json
import math

import pytest

from studies.cli import main


def _positive(x, what):
    assert isinstance(x, (int, float)) and math.isfinite(x) and x > 0, f"{what}: {x!r}"


def _timing(d, what):
    assert d["n"] >= 1, what
    for key in ("median_ms", "p99_ms", "mean_ms"):
        _positive(d[key], f"{what}.{key}")
    assert d["median_ms"] <= d["p99_ms"] * (1 + 1e-12), what
    if "min_ms" in d:
        _positive(d["min_ms"], f"{what}.min_ms")
        assert d["min_ms"] <= d["median_ms"], what


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    path, md, png = out / "bench.json", out / "bench.md", out / "scaling.png"
    rc = main(["bench", "--quick", "--section", "inprocess,scaling", "--backends", "newton,osqp",
               "--criteria", "energy,min_norm", "--steps", "6", "--wheels", "2,4", "--profile", "always",
               "--json", str(path), "--markdown", str(md), "--plot", str(png)])
    assert rc == 0
    assert md.read_text().startswith("# Benchmarks")
    assert png.stat().st_size > 1000
    return json.loads(path.read_text())


def test_meta(report):
    meta = report["meta"]
    assert meta["quick"] is True
    assert meta["sections"] == ["inprocess", "scaling"]
    m = meta["machine"]
    _positive(m["nproc"], "nproc")
    assert m["cpu_model"] and m["python"] and "numpy" in m["versions"]
    _positive(meta["elapsed_s"], "elapsed_s")


def test_inprocess(report):
    ip = report["inprocess"]
    pairs = {(r["backend"], r["criterion"]) for r in ip["results"]}
    assert pairs == {("newton", "energy"), ("newton", "min_norm"), ("osqp", "energy"), ("osqp", "min_norm")}
    for r in ip["results"]:
        _timing(r, f"{r['backend']}/{r['criterion']}")
        assert r["errors"] == 0, r["first_error"]
        assert sum(r["statuses"].values()) == r["n"]
        _positive(r["first_call_ms"], "first_call_ms")
    assert ip["fastest_energy_backend"] in ("newton", "osqp")
    ratios = ip["ratios"]
    o = ratios["osqp_overhead"]
    _positive(o["ratio"], "osqp_overhead.ratio")
    _timing(o["ours"], "osqp_overhead.ours")
    _timing(o["bare"], "osqp_overhead.bare")
    nv = ratios["naive_cvxpy_speedup"]
    _positive(nv["ratio"], "naive.ratio")
    _timing(nv["naive"], "naive")
    assert nv["max_torque_deviation"] < 0.5  # exact vs smoothed energy: close, not equal
    assert ratios["newton_vs_gpm"] == {}  # gpm not selected


def test_scaling(report):
    sc = report["scaling"]
    assert sc["wheels"] == [2, 4]
    rows = {(r["backend"], r["wheels"]) for r in sc["results"]}
    assert rows == {(b, n) for b in ("newton", "osqp") for n in (2, 4)}
    for r in sc["results"]:
        _timing(r, f"scaling {r['backend']} n={r['wheels']}")
    for g in sc["growth"].values():
        assert isinstance(g["phrase"], str) and g["phrase"]
        assert math.isfinite(g["exponent"])


def test_targets_and_profiles(report):
    names = {t["name"] for t in report["targets"]}
    assert names == {"osqp_overhead", "naive_cvxpy_speedup"}
    for t in report["targets"]:
        _positive(t["value"], t["name"])
        assert isinstance(t["met"], bool)
    for name in names:  # --profile always
        prof = report["profiles"][name]
        _positive(prof["total_s"], f"profile {name}")
        assert prof["self_time"] and prof["cumulative"]


def test_bad_section():
    with pytest.raises(ValueError, match="--section"):
        import argparse

        from studies.bench import Config, configure
        p = argparse.ArgumentParser()
        configure(p)
        Config(p.parse_args(["--section", "nope"]))


def test_http_tiny(tmp_path):
    path = tmp_path / "http.json"
    rc = main(["bench", "--quick", "--section", "http", "--requests", "12", "--steps", "4", "--profile", "never",
               "--json", str(path)])
    assert rc == 0
    http = json.loads(path.read_text())["http"]
    assert "error" not in http, http.get("error")
    for c in ("1", "16"):
        d = http["concurrency"][c]
        assert d["failures"] == 0
        _timing(d["allocate"], f"c={c} allocate")
        _timing(d["healthz"], f"c={c} healthz")
        _positive(d["allocate_throughput_rps"], "throughput")
    _positive(http["ratio_p50"], "ratio_p50")
    b = http["batch"]
    assert b["batch_size"] == 4 and b["layout"] == "items"
    _positive(b["ratio"], "batch ratio")
    _timing(b["per_allocation"], "batch per allocation")
