"""`pcw-allocator bench` on a tiny run: the structure of its JSON and markdown, every named target present,
the registered-section mechanism. No timing is asserted (timings belong to the benchmark, not the tests)."""

from __future__ import annotations

import argparse
import json
import math
import sys

import pytest

from studies import bench
from studies.cli import main

NAMED_TARGETS = {"step_vs_bare_daqp", "naive_cvxpy_speedup", "osqp_overhead", "http_vs_naive_fastapi",
                 "batch_vs_inprocess", "step_p99_newton_ms", "step_p99_dual_ms", "batch_allocations_per_s",
                 "dual_scaling_factor"}
NOT_RATIOS = {"step_p99_newton_ms", "step_p99_dual_ms", "batch_allocations_per_s", "dual_scaling_factor"}
OPTIONAL_TARGETS = {"step_vs_cvxpygen"}  # measured where cvxpygen builds (never in --quick): else "not measured"
TARGET_KEYS = {"name", "description", "value", "goal", "op", "met", "ours", "ours_median_ms", "ours_p99_ms",
               "reference", "reference_median_ms", "reference_p99_ms", "method", "section"}


def _positive(x, what):
    assert isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x > 0, f"{what}: {x!r}"


def _timing(d, what):
    assert d["n"] >= 1, what
    for key in ("median_ms", "p99_ms", "mean_ms", "min_ms"):
        _positive(d[key], f"{what}.{key}")
    assert d["min_ms"] <= d["median_ms"] <= d["p99_ms"] * (1 + 1e-12), what


def _run(tmp_path, *args):
    path, md = tmp_path / "bench.json", tmp_path / "bench.md"
    md.write_text("# Benchmarks\n\nhand-written\n\n" + bench.bench_report.BEGIN + "\nold\n" + bench.bench_report.END
                  + "\n\ntail\n")
    rc = main(["bench", "--quick", "--steps", "6", "--out", str(tmp_path / "out"), "--json", str(path),
               "--markdown", str(md), *args])
    return rc, json.loads(path.read_text()), md.read_text()


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    """Every built-in section, tiny (the registered sections are other modules' to test: here, fakes)."""
    out = tmp_path_factory.mktemp("bench")
    png = out / "scaling.png"
    rc, report, md = _run(out, "--section", ",".join(bench.BUILTIN), "--backends", "newton,dual",
                          "--criteria", "energy,min_norm", "--requests", "8",
                          "--wheels", "2,4", "--profile", "never", "--plot", str(png))
    assert png.stat().st_size > 1000
    return rc, report, md


def test_exit_code_and_markdown(full):
    rc, _, md = full
    assert rc == 0
    assert md.startswith("# Benchmarks\n\nhand-written") and md.rstrip().endswith("tail")  # outside kept
    assert "\nold\n" not in md and "### Targets" in md
    for name in NAMED_TARGETS | OPTIONAL_TARGETS:
        assert f"| {name} |" in md


def test_meta(full):
    meta = full[1]["meta"]
    assert meta["quick"] is True
    assert meta["sections"] == list(bench.BUILTIN)
    m = meta["machine"]
    _positive(m["nproc"], "nproc")
    assert m["cpu_model"] and m["python"] and "numpy" in m["versions"]
    _positive(meta["elapsed_s"], "elapsed_s")


def test_every_named_target(full):
    targets = full[1]["targets"]
    by = {t["name"]: t for t in targets}
    assert len(by) == len(targets)  # no name twice
    assert NAMED_TARGETS <= set(by)
    for name in NAMED_TARGETS:
        t = by[name]
        assert TARGET_KEYS <= set(t), name
        assert t["op"] in ("<=", ">=")
        _positive(t["goal"], f"{name}.goal")
        _positive(t["value"], f"{name}.value")
        assert isinstance(t["met"], bool), name
        assert t["met"] == (t["value"] <= t["goal"] if t["op"] == "<=" else t["value"] >= t["goal"])
        _positive(t["ours_median_ms"], f"{name}.ours_median_ms")
        _positive(t["ours_p99_ms"], f"{name}.ours_p99_ms")
        assert isinstance(t["description"], str) and t["description"]
        assert isinstance(t["method"], str) and t["method"]
        if name not in NOT_RATIOS:  # ratios: both sides
            assert t["reference"]
            _positive(t["reference_median_ms"], f"{name}.reference_median_ms")
            _positive(t["reference_p99_ms"], f"{name}.reference_p99_ms")
            _positive(t["value_p99"], f"{name}.value_p99")
    assert by["step_p99_dual_ms"]["value"] == by["step_p99_dual_ms"]["ours_p99_ms"]
    assert by["step_vs_cvxpygen"]["value"] is None and "quick" in by["step_vs_cvxpygen"]["not_measured"]
    assert "setup" in by["osqp_overhead"]["method"] and "Bare = " in by["osqp_overhead"]["method"]
    naive = by["naive_cvxpy_speedup"]
    assert naive["fastest"] in ("dual", "osqp", "daqp") and set(naive["backends"]) == {"dual", "osqp", "daqp"}
    for b in naive["backends"].values():
        assert b["max_torque_deviation"] < 0.5  # exact against smoothed energy: close, not equal
    assert by["step_vs_bare_daqp"]["max_torque_deviation"] < 1e-6  # the same problems, both exact
    assert by["batch_allocations_per_s"]["statuses"]
    assert by["batch_vs_inprocess"]["max_torque_deviation"] < 1e-9  # the same allocations, reset alike


def test_inprocess(full):
    ip = full[1]["inprocess"]
    assert {(r["backend"], r["criterion"]) for r in ip["latency"]} == {
        (b, c) for b in ("newton", "dual") for c in ("energy", "min_norm")}
    for r in ip["latency"]:
        _timing(r, f"{r['backend']}/{r['criterion']}")
        assert r["errors"] == 0, r["first_error"]
        assert sum(r["statuses"].values()) == r["n"]
        _positive(r["first_step_ms"], "first_step_ms")
        _positive(r["build_ms"], "build_ms")
    assert ip["newton_vs_gpm"] == {}  # gpm not selected
    sh = ip["shared_path"]  # the per-step work every backend shares, beside osqp's whole step
    _timing(sh["shared"], "shared_path.shared")
    _timing(sh["osqp_step"], "shared_path.osqp_step")
    assert sh["shared"]["n"] == sh["osqp_step"]["n"] == sh["steps"]
    gap = ip["idle_gap"]  # the diagnostic beside the latency table: both halves of the same loop timed
    _timing(gap["back_to_back"], "idle_gap.back_to_back")
    _timing(gap["after_idle"], "idle_gap.after_idle")
    assert gap["back_to_back"]["n"] + gap["after_idle"]["n"] == gap["steps"]
    assert gap["ratio_p50"] == pytest.approx(gap["after_idle"]["median_ms"] / gap["back_to_back"]["median_ms"])
    assert full[1]["meta"]["cpu_latency"] is None  # not asked for: the system's idle states, and it says so
    assert "idle states as the system has them" in full[2]


def test_cpu_latency_flag_is_recorded(tmp_path):
    rc, report, md = _run(tmp_path, "--section", "inprocess", "--backends", "dual", "--criteria", "energy",
                          "--profile", "never", "--cpu-latency-us", "50")
    assert rc == 0
    c = report["meta"]["cpu_latency"]
    assert c["requested_us"] == 50 and isinstance(c["held"], bool)  # held where the system lets us
    assert ("held at 50 us" if c["held"] else "50 us requested, not granted") in md


def test_http(full):
    http = full[1]["http"]
    assert "error" not in http, http.get("error")
    for c in ("concurrency_1", "concurrency_16"):
        for ep in ("allocate", "healthz"):
            _timing(http[c][ep], f"{c} {ep}")
    assert http["concurrency_1"]["failures"] == 0
    for ep in ("allocate", "healthz"):
        assert http["concurrency_16"][ep]["failures"] == 0
        _positive(http["concurrency_16"][ep]["throughput_rps"], "throughput")
    assert {t["name"] for t in http["targets"]} == {"http_vs_naive_fastapi", "batch_vs_inprocess"}
    assert http["versus_naive"]["failures"] == 0


def test_scaling(full):
    sc = full[1]["scaling"]
    assert sc["wheels"] == [2, 4]
    assert {(r["backend"], r["wheels"]) for r in sc["results"]} == {(b, n) for b in ("newton", "dual") for n in (2, 4)}
    for r in sc["results"]:
        _timing(r, f"scaling {r['backend']} n={r['wheels']}")
    for g in sc["growth"].values():
        assert isinstance(g["phrase"], str) and g["phrase"] and math.isfinite(g["exponent"])


def test_registry():
    assert set(bench.SECTIONS) == {"gpm", "metrics", "sweep", "stream", "service", "ui", "contention", "twin"}
    assert all(m.startswith("studies.bench_") for m in bench.SECTIONS.values())
    p = argparse.ArgumentParser()
    bench.configure(p)
    assert bench.Config(p.parse_args([])).sections == [*bench.BUILTIN, *bench.SECTIONS]


FAKE = '''
def measure(quick):
    sum(i * i for i in range(300_000))  # something for the profiler to sample
    return {"quick": quick, "targets": [
        {"name": "fake_ratio", "description": "a fake", "value": 2.0, "goal": 1.5, "op": "<=", "met": True},
        {"name": "fake_speedup", "description": "a fake", "value": 3.0, "goal": 2.0, "op": ">="}]}
'''


def test_registered_mechanism(tmp_path, monkeypatch):
    """A registered module's targets join the run's (met recomputed); a missing one is "not available";
    sections not run list their targets as not measured; --profile always profiles the section."""
    (tmp_path / "fake_bench_section.py").write_text(FAKE)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(bench, "SECTIONS", {"fake": "fake_bench_section", "absent": "no_such_bench_module"})
    rc, report, md = _run(tmp_path, "--section", "fake,absent", "--profile", "always")
    sys.modules.pop("fake_bench_section", None)
    assert rc == 0
    reg = report["registered"]
    assert reg["absent"] == {"module": "no_such_bench_module", "status": "not available"}
    assert reg["fake"]["status"] == "ok" and reg["fake"]["result"]["quick"] is True
    by = {t["name"]: t for t in report["targets"]}
    assert by["fake_ratio"]["met"] is False and by["fake_ratio"]["section"] == "fake"  # 2.0 > 1.5
    assert by["fake_speedup"]["met"] is True
    for name in NAMED_TARGETS | OPTIONAL_TARGETS:  # inprocess, http and scaling not run: listed, not measured
        assert by[name]["met"] is None and by[name]["value"] is None and by[name]["not_measured"]
    prof = report["profiles"]["section:fake"]
    assert set(prof["targets"]) == {"fake_ratio", "fake_speedup"}
    _positive(prof["total_s"], "profile total_s")
    assert "| fake_ratio |" in md and "not available" in md


def test_registered_error(tmp_path, monkeypatch):
    (tmp_path / "broken_bench_section.py").write_text("def measure(quick):\n    raise ZeroDivisionError('x')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(bench, "SECTIONS", {"broken": "broken_bench_section"})
    rc, report, _ = _run(tmp_path, "--section", "broken", "--profile", "never")
    sys.modules.pop("broken_bench_section", None)
    assert rc == 1
    assert report["registered"]["broken"]["status"] == "error"
    assert "ZeroDivisionError" in report["registered"]["broken"]["error"]


def test_profiles(tmp_path):
    """--profile always: one profile per code path, each naming the targets behind it."""
    rc, report, _ = _run(tmp_path, "--section", "inprocess", "--backends", "newton,dual", "--criteria", "energy",
                         "--profile", "always", "--profile-dir", str(tmp_path / "prof"))
    assert rc == 0
    profiles = report["profiles"]
    assert {"step:dual", "step:newton", "allocate:osqp"} <= set(profiles)
    assert {"step_vs_bare_daqp", "step_p99_dual_ms"} <= set(profiles["step:dual"]["targets"])
    fastest = next(t["fastest"] for t in report["targets"] if t["name"] == "naive_cvxpy_speedup")
    assert "naive_cvxpy_speedup" in profiles[f"step:{fastest}"]["targets"]
    for key, prof in profiles.items():
        _positive(prof["total_s"], key)
        assert prof["cumulative"] and prof["self_time"]
        assert (tmp_path / "prof" / f"{key.replace(':', '_')}.txt").exists()


def test_bad_section():
    p = argparse.ArgumentParser()
    bench.configure(p)
    with pytest.raises(ValueError, match="--section"):
        bench.Config(p.parse_args(["--section", "nope"]))


def test_render(full, tmp_path):
    """--render prints and writes an earlier JSON without measuring."""
    path = tmp_path / "in.json"
    path.write_text(json.dumps(full[1]))
    md = tmp_path / "out.md"
    assert main(["bench", "--render", str(path), "--out", str(tmp_path / "out"), "--markdown", str(md)]) == 0
    assert "| step_vs_bare_daqp |" in md.read_text()
