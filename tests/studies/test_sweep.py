"""Issue 16: `pcw-allocator sweep` (studies.sweep*). Rows are checked against an Allocator stepped directly in
this process over allocator.trajectory.trajectory_states (not the sweep's cached states), with the energy
integrated here by hand; the cluster runs on a real 2-worker LocalCluster (processes)."""

from __future__ import annotations

import json
import os
import signal
import time

import numpy as np
import pandas as pd
import pytest

from studies.cli import main
from studies.sweep import run_sweep
from studies.sweep_report import pareto_mask
from studies.sweep_spec import SweepSpecError, expand, load_spec, parse_spec
from studies.sweep_store import Store

SMALL = """
name = "small"
[base]
duration = 3.0
criterion = "energy"
backend = "clarabel"
options = { delta = 0.0 }
[grid]
"robot.wheels[*].offset" = [0.03, 0.046]
speed = [1.0, 6.0]
"""


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def direct(offset=None, speed=1.0, duration=3.0, criterion="energy", backend="clarabel", options=None,
           extra=None):
    """The same task by hand: preset description edited here, states from trajectory_states, one Allocator
    stepped over them, energy = trapezoid of sum_j kb tau^2 + ka |tau| + max(tau qdot, 0)."""
    from allocator import Allocator, load_robot
    from allocator.presets import preset
    from allocator.trajectory import PaperTrajectory, trajectory_states

    desc = preset("paper-4pcw")
    if offset is not None:
        for w in desc["wheels"]:
            w["offset"] = offset
    for (sec, key), v in (extra or {}).items():
        desc.setdefault(sec, {})[key] = v
    robot = load_robot(desc)
    st = trajectory_states(robot, PaperTrajectory(speed), duration=duration)
    a = Allocator(robot, criterion, backend, **(options or {"delta": 0.0}))
    res = [a.step(p, f, q) for p, f, q in zip(st.steering, st.wrench, st.joint_velocity)]
    tau = np.array([r.torques for r in res])
    qd = st.joint_velocity
    p = (robot.kappa_b * tau ** 2 + robot.kappa_a * np.abs(tau) + np.maximum(tau * qd, 0)).sum(axis=1)
    e = float(np.sum(0.5 * (p[1:] + p[:-1]) * np.diff(st.time)))
    lim = np.array([np.where(t >= 0, r.upper, -r.lower) for t, r in zip(tau, res)])
    util = np.abs(tau) / lim
    return {"energy_total_J": e, "util_peak_rolling": util[:, 0::2].max(), "util_peak_steering": util[:, 1::2].max(),
            "util_mean_rolling": util[:, 0::2].mean(), "steps": len(tau),
            "steps_saturated": sum(r.status == "saturated" for r in res),
            "steps_unconverged": sum(not r.converged for r in res)}


# --- the sweep file -----------------------------------------------------------------------------------
def test_grid_cases_random_parts(tmp_path):
    spec = parse_spec({
        "base": {"duration": 1.0},
        "cases": [{"criterion": "energy", "backend": "osqp"}, {"criterion": "min_norm", "backend": "osqp"}],
        "grid": {"speed": [1.0, 2.0, 3.0]},
        "random": {"samples": 4, "seed": 7, "robot.platform.mass": {"uniform": [40.0, 60.0]}},
    })
    tasks = expand(spec)
    assert len(tasks) == 2 * 3 * 4
    masses = sorted({t.params["robot"]["platform"]["mass"] for t in tasks})
    assert len(masses) == 4 and all(40 <= m <= 60 for m in masses)
    # the same seed draws the same samples
    again = sorted({t.params["robot"]["platform"]["mass"] for t in expand(spec)})
    assert again == masses
    # parts are concatenated; a point repeated across parts is one task with two labels
    spec = parse_spec({"parts": [{"name": "a", "grid": {"speed": [1.0, 2.0]}},
                                 {"name": "b", "grid": {"speed": [2.0, 4.0]}}]})
    tasks = expand(spec)
    assert sorted(t.params["speed"] for t in tasks) == [1.0, 2.0, 4.0]
    two = [t for t in tasks if t.params["speed"] == 2.0][0]
    assert [p for p, _ in two.labels] == ["a", "b"]


def test_robot_fields_set_generically():
    spec = parse_spec({"grid": {"robot.wheels[*].offset": [0.03], "robot.wheels[1].x": [-0.3],
                                "robot.traction.model": ["future-model"]}})
    (t,) = expand(spec)
    desc = t.params["robot"]
    assert [w["offset"] for w in desc["wheels"]] == [0.03] * 4
    assert [w["x"] for w in desc["wheels"]] == [0.25, -0.3, -0.25, 0.25]
    assert desc["traction"]["model"] == "future-model"
    assert t.columns["robot.wheels[*].offset"] == 0.03
    with pytest.raises(SweepSpecError, match="spead"):
        parse_spec({"grid": {"spead": [1.0]}})
    with pytest.raises(SweepSpecError, match="robot"):
        expand(parse_spec({"base": {"robot": "no-such-preset"}}))


def test_pareto_mask_by_brute_force():
    rng = np.random.default_rng(3)
    x, y = rng.random(40), rng.random(40)
    m = pareto_mask(x, y)
    for i in range(40):
        dominated = any(x[j] <= x[i] and y[j] <= y[i] and (x[j] < x[i] or y[j] < y[i]) for j in range(40))
        assert m[i] == (not dominated)


# --- in-process ------------------------------------------------------------------------------------------
def test_serial_rows_equal_direct_allocator(tmp_path):
    o = run_sweep(write(tmp_path, SMALL), str(tmp_path / "out"), serial=True, progress=False, quiet=True)
    df = o.results
    assert len(df) == 4 and df["error"].isna().all()
    for _, r in df.iterrows():
        d = direct(r["robot.wheels[*].offset"], r["speed"])
        assert r["energy_total_J"] == pytest.approx(d["energy_total_J"], rel=1e-9)
        assert r["util_peak_rolling"] == pytest.approx(d["util_peak_rolling"], rel=1e-9)
        assert r["util_peak_steering"] == pytest.approx(d["util_peak_steering"], rel=1e-9)
        assert r["util_mean_rolling"] == pytest.approx(d["util_mean_rolling"], rel=1e-9)
        assert r["steps"] == d["steps"] == 31
        assert r["steps_saturated"] == d["steps_saturated"]
        assert r["steps_unconverged"] == d["steps_unconverged"]


def test_a_dual_sweep_runs_each_trajectory_as_one_batch_with_the_stepped_answers(tmp_path):
    """backend dual: each task's trajectory goes through Allocator.step_batch (one compiled loop); its rows equal
    an Allocator stepped over the same states one by one here (energy 1e-9 relative, the same saturations)."""
    from allocator import Allocator

    assert Allocator("paper-4pcw", "energy", "dual").solves_batches
    o = run_sweep(write(tmp_path, SMALL.replace('backend = "clarabel"', 'backend = "dual"')), str(tmp_path / "out"),
                  serial=True, progress=False, quiet=True)
    df = o.results
    assert len(df) == 4 and df["error"].isna().all()
    for _, r in df.iterrows():
        d = direct(r["robot.wheels[*].offset"], r["speed"], backend="dual")
        assert r["energy_total_J"] == pytest.approx(d["energy_total_J"], rel=1e-9)
        assert r["util_peak_rolling"] == pytest.approx(d["util_peak_rolling"], rel=1e-9)
        assert r["steps_saturated"] == d["steps_saturated"]


def test_failing_task_records_error_and_the_sweep_goes_on(tmp_path):
    text = SMALL.replace('speed = [1.0, 6.0]', 'speed = [1.0]\n"robot.platform.mass" = [52.0, -1.0]')
    o = run_sweep(write(tmp_path, text), str(tmp_path / "out"), serial=True, progress=False, quiet=True)
    df = o.results
    assert len(df) == 4
    bad = df[df["error"].notna()]
    assert len(bad) == 2 and (bad["robot.platform.mass"] == -1.0).all()
    assert bad["error"].str.contains("platform.mass").all()
    assert bad["energy_total_J"].isna().all()
    good = df[df["error"].isna()]
    assert len(good) == 2 and good["energy_total_J"].gt(0).all()


def test_interrupted_sweep_resumes_without_duplicates(tmp_path):
    spec, out = write(tmp_path, SMALL), str(tmp_path / "out")
    calls = []

    def stop(name, rows):
        calls.append(name)
        if len(calls) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, out, serial=True, batch_size=1, progress=False, quiet=True, on_part=stop)
    assert len(Store(out).read()) == 2
    o = run_sweep(spec, out, serial=True, batch_size=1, progress=False, quiet=True)
    assert (o.skipped, o.ran) == (2, 2)
    raw = Store(out).read(raw=True)
    assert len(raw) == 4 and raw["task_id"].is_unique
    o = run_sweep(spec, out, serial=True, progress=False, quiet=True)
    assert (o.skipped, o.ran) == (4, 0)


def test_trajectory_file_matches_the_analytic_scenario(tmp_path):
    """A CSV of Eq. 41's poses every 0.05 s, splined, gives the analytic scenario's energy to 1e-3."""
    from allocator.trajectory import PaperTrajectory

    t = np.arange(0.0, 8.0 + 1e-9, 0.05)
    pose = PaperTrajectory(1.0).pose(t)
    np.savetxt(tmp_path / "path.csv", np.column_stack([t, pose]), delimiter=",", header="t,x,y,theta",
               comments="")
    text = SMALL.replace('"robot.wheels[*].offset" = [0.03, 0.046]\nspeed = [1.0, 6.0]',
                         'trajectory = ["path.csv"]').replace("duration = 3.0", "duration = 5.0")
    o = run_sweep(write(tmp_path, text), str(tmp_path / "out"), serial=True, progress=False, quiet=True)
    (r,) = o.results.to_dict("records")
    assert r["error"] is None and r["scenario"] == "path.csv"
    assert r["energy_total_J"] == pytest.approx(direct(duration=5.0)["energy_total_J"], rel=1e-3)


def test_cli_writes_results_summary_and_figures(tmp_path):
    import yaml

    spec = load_spec(write(tmp_path, SMALL))
    ypath = tmp_path / "s.yaml"
    ypath.write_text(yaml.safe_dump(spec.raw))
    out = tmp_path / "out"
    assert main(["sweep", str(ypath), "--out", str(out), "--serial", "--no-progress"]) == 0
    df = pd.read_parquet(out / "results.parquet")
    assert len(df) == 4
    for f in ("summary.md", "pareto.png", "heatmap.png", "tasks.json", "manifest.jsonl"):
        assert (out / f).exists(), f
    assert (out / "pareto.png").read_bytes()[:4] == b"\x89PNG"
    manifest = [json.loads(line) for line in (out / "manifest.jsonl").read_text().splitlines()]
    assert sorted(i for m in manifest for i in m["task_ids"]) == sorted(df["task_id"])


# --- on a real LocalCluster --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def client():
    from distributed import Client, LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0")
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


def test_cluster_rows_equal_in_process(tmp_path, client):
    spec = write(tmp_path, SMALL)
    o = run_sweep(spec, str(tmp_path / "c"), client=client, batch_size=1, progress=False, quiet=True)
    s = run_sweep(spec, str(tmp_path / "s"), serial=True, progress=False, quiet=True)
    assert o.workers == 2 and o.batches == 4
    c, s = o.results.set_index("task_id").sort_index(), s.results.set_index("task_id").sort_index()
    assert list(c.index) == list(s.index)
    for k in ("energy_total_J", "util_peak", "util_mean_steering", "unallocated_integral", "iterations_total"):
        np.testing.assert_allclose(c[k].to_numpy(float), s[k].to_numpy(float), rtol=1e-12, err_msg=k)
    # both worker processes took part, and each built its robots once, not per step
    assert c["worker"].nunique() == 2
    pids = {int(w.rsplit(":", 1)[1]) for w in c["worker"]}
    assert os.getpid() not in pids


def test_killed_worker_loses_and_duplicates_nothing(tmp_path, client):
    """SIGKILL one worker process (by PID) while it runs a batch: Dask reruns the batch elsewhere, every task
    has exactly one row and the energies are those of the in-process run."""
    text = SMALL.replace("duration = 3.0", "duration = 6.0").replace(
        '[0.03, 0.046]', '[0.03, 0.035, 0.04, 0.046, 0.05, 0.055]')
    spec, out = write(tmp_path, text), str(tmp_path / "k")
    killed = []

    def kill_one(name, rows):
        if killed:
            return
        processing = client.processing()
        busy = [w for w, keys in processing.items() if keys]
        if not busy:
            return
        pid = client.run(os.getpid, workers=[busy[0]])[busy[0]]
        os.kill(pid, signal.SIGKILL)
        killed.append(pid)

    run_sweep(spec, out, client=client, batch_size=2, progress=False, quiet=True, on_part=kill_one)
    assert killed, "no worker was busy after the first part"
    raw = Store(out).read(raw=True)
    assert len(raw) == len(expand(load_spec(spec))) == 12
    assert raw["task_id"].is_unique and raw["error"].isna().all()
    import psutil

    assert not psutil.pid_exists(killed[0]) or psutil.Process(killed[0]).status() == psutil.STATUS_ZOMBIE
    deadline = time.time() + 30
    while len(client.scheduler_info()["workers"]) < 2 and time.time() < deadline:
        time.sleep(0.2)  # the nanny restarts the killed worker
    ref = run_sweep(spec, str(tmp_path / "ref"), serial=True, progress=False, quiet=True).results
    a, b = raw.set_index("task_id").sort_index(), ref.set_index("task_id").sort_index()
    np.testing.assert_allclose(a["energy_total_J"].to_numpy(float), b["energy_total_J"].to_numpy(float),
                               rtol=1e-12)


@pytest.mark.slow
def test_sensitivity_sweep_file_gives_the_studys_numbers(tmp_path, monkeypatch):
    """docs/sweeps/sensitivity.toml, cut to 5 s and two speeds, against studies.sensitivity.sweep() (the old
    in-process study: allocate() per step through run_scenario) on the same points."""
    from studies import sensitivity
    from studies.sweep_report import sensitivity_study

    here = os.path.dirname(__file__)
    spec = load_spec(os.path.join(here, "..", "..", "docs", "sweeps", "sensitivity.toml"))
    spec.base["duration"] = 5.0
    spec.parts = [p for p in spec.parts if p["name"] in ("speed", "steering_coulomb")]
    spec.parts[0]["grid"] = {"speed": [1.0, 12.0]}
    spec.parts[1]["grid"] = {"robot.friction.steering_coulomb": [0.2]}
    o = run_sweep(spec, str(tmp_path / "out"), serial=True, progress=False, quiet=True, plots=False)
    assert o.results["error"].isna().all()
    new = sensitivity_study(expand(spec), o.results)
    monkeypatch.setitem(sensitivity.SWEEPS, "speed", ([1.0, 12.0],) + sensitivity.SWEEPS["speed"][1:])
    monkeypatch.setitem(sensitivity.SWEEPS, "steering_coulomb", ([0.2],) + sensitivity.SWEEPS["steering_coulomb"][1:])
    old = sensitivity.sweep(sweeps=["speed", "steering_coulomb"], duration=5.0, progress=False)
    for p in old:
        assert [pt["value"] for pt in new[p]] == [pt["value"] for pt in old[p]]
        for a, b in zip(new[p], old[p]):
            for k in ("scheme1_total_J", "scheme2_total_J", "scheme_steps_over_limit"):
                assert a[k] == pytest.approx(b[k], rel=1e-9), (p, a["value"], k)
            for opt in ("paper_gpm", "energy_optimum"):
                assert a[opt]["total_J"] == pytest.approx(b[opt]["total_J"], rel=1e-6), (p, a["value"], opt)
                for k in ("saving_vs_scheme2_percent", "peak_positive_reduction_percent",
                          "peak_negative_reduction_percent"):
                    assert a[opt][k] == pytest.approx(b[opt][k], abs=0.05), (p, a["value"], opt, k)
                assert a[opt]["steps_over_limit"] == b[opt]["steps_over_limit"]


# --- the trajectory sampling is allocator.trajectory's --------------------------------------------------------
def _desc(offset=None, rolling_coulomb=None, rolling_inertia=None):
    from allocator.presets import preset

    desc = preset("paper-4pcw")
    for w in desc["wheels"]:
        if offset is not None:
            w["offset"] = offset
        if rolling_inertia is not None:
            w["rolling_inertia"] = rolling_inertia
    if rolling_coulomb is not None:
        desc["friction"] = {"rolling_coulomb": rolling_coulomb}
    return desc


def test_task_states_are_trajectory_states(tmp_path):
    """states_for calls allocator.trajectory.trajectory_states (the caster ODE solved once per geometry and
    shared by robots that differ in inertia or friction): bit for bit what trajectory_states gives each robot
    alone, for the paper trajectory and a trajectory file; and the numbers of the sweep's former copy of the
    sampling (pinned: the refactoring changed no result)."""
    from allocator.trajectory import PaperTrajectory, trajectory_states
    from studies import sweep_task
    from studies.sweep_task import SampledTrajectory, robot_for, states_for

    fields = ("time", "pose", "twist", "acceleration", "steering", "steering_rate", "joint_velocity", "wrench")
    a, b = _desc(0.04, rolling_coulomb=0.1), _desc(0.04, rolling_inertia=0.006)
    params = {"trajectory": None, "speed": 2.0, "duration": 3.0, "step": 0.1}
    odes = sweep_task.STATS["odes_solved"]
    got = [states_for(robot_for(d), {**params, "robot": d}, {}) for d in (a, b)]
    assert sweep_task.STATS["odes_solved"] - odes <= 1  # one geometry: one ODE (none if already cached)
    for d, st in zip((a, b), got):
        ref = trajectory_states(robot_for(d), PaperTrajectory(2.0), duration=3.0)
        for f in fields:
            assert np.array_equal(getattr(st, f), getattr(ref, f)), f
    # pinned from the sweep's own sampling before it called trajectory_states (commit 785d89e)
    st = got[0]
    np.testing.assert_allclose(st.steering[-1], [1.1423592093894257, 1.0412505746083964, 0.8461172541466464,
                                                 0.96896649429227], rtol=1e-12)
    np.testing.assert_allclose(st.wrench.sum(0), [112.24091987872289, 253.95331856892773, 8.174031122481594],
                               rtol=1e-12)
    np.testing.assert_allclose(st.joint_velocity[-1][0::2], [7.48682230266415, 6.104100487399599,
                                                             7.0265711548504255, 8.256170189760464], rtol=1e-12)
    assert st.steering_rate.sum() == pytest.approx(-10.310266885228089, rel=1e-12)

    t = np.linspace(0.0, 20.0, 41)
    pose = np.stack([np.sin(t / 5), 0.1 * t, 0.1 * t], axis=1)
    res = {"abc": {"t": t, "pose": pose}}
    fp = {"trajectory": {"path": str(tmp_path / "none.npz"), "sha256": "abc"}, "speed": 1.5, "duration": 6.0,
          "step": 0.1, "robot": a}
    st = states_for(robot_for(a), fp, res)
    ref = trajectory_states(robot_for(a), SampledTrajectory(t, pose, 1.5), times=st.time)
    assert st.time[-1] == pytest.approx(6.0)
    for f in fields:
        assert np.array_equal(getattr(st, f), getattr(ref, f)), f


# --- the sensitivity study's report from the sweep's rows ---------------------------------------------------
def _small_sensitivity_file(tmp_path, compare=None):
    """docs/sweeps/sensitivity.toml (its allocators, references and report) cut to 2 s and two parts of two
    points each, as YAML (the report's extras and notes dropped; `compare` set if given)."""
    import tomllib

    import yaml

    here = os.path.dirname(__file__)
    with open(os.path.join(here, "..", "..", "docs", "sweeps", "sensitivity.toml"), "rb") as fh:
        raw = tomllib.load(fh)
    raw["base"]["duration"] = 2.0
    raw["parts"] = [{"name": "speed", "grid": {"speed": [1.0, 12.0]}},
                    {"name": "rolling_coulomb", "grid": {"robot.friction.rolling_coulomb": [0.0, 0.1]}}]
    raw["report"] = {k: v for k, v in raw["report"].items() if k not in ("extras", "compare", "notes")}
    if compare:
        raw["report"]["compare"] = compare
    path = tmp_path / "sens.yaml"
    path.write_text(yaml.safe_dump(raw))
    return str(path)


def _table_lines(text):
    return [line for line in text.splitlines() if line.startswith(("| speed |", "| rolling_coulomb |"))]


def test_sweep_report_reproduces_the_sensitivity_table(tmp_path, monkeypatch):
    """`pcw-allocator sweep` then `pcw-allocator sweep-report` on a small sensitivity sweep: the table and the
    JSON are those of the in-process study (studies.sensitivity.sweep: run_scenario, allocate() per step) on
    the same points, and the report's own point-by-point comparison finds nothing beyond rounding."""
    from solvers import deadlines
    from studies import sensitivity

    # the two runs are compared to 1e-9: gpm must take the same iterations in both, not stop at its 0.9 s
    # wall-clock budget on a loaded machine (paper criterion at 12 m/s; seen in CI beside a fuzz run)
    monkeypatch.setattr(deadlines, "DEFAULT_SOLVE_BUDGET", 120.0)
    monkeypatch.setitem(sensitivity.SWEEPS, "speed", ([1.0, 12.0],) + sensitivity.SWEEPS["speed"][1:])
    monkeypatch.setitem(sensitivity.SWEEPS, "rolling_coulomb",
                        ([0.0, 0.1],) + sensitivity.SWEEPS["rolling_coulomb"][1:])
    old = sensitivity.sweep(sweeps=["speed", "rolling_coulomb"], duration=2.0, progress=False)
    ref = tmp_path / "inprocess.json"
    ref.write_text(json.dumps({"sweeps": old}))
    spec = _small_sensitivity_file(tmp_path, compare=str(ref))
    out, docs = tmp_path / "out", tmp_path / "docs"
    assert main(["sweep", spec, "--out", str(out), "--serial", "--no-progress", "--no-plots"]) == 0
    assert len(pd.read_parquet(out / "results.parquet")) == 8  # 4 points x 2 allocators (0.0 friction is set)
    assert main(["sweep-report", str(out), "--to", str(docs), "--figure", str(tmp_path / "f.png")]) == 0
    md, js = (docs / "sensitivity.md").read_text(), json.loads((docs / "sensitivity.json").read_text())
    assert (tmp_path / "f.png").read_bytes()[:4] == b"\x89PNG"

    # the table, line by line, is the in-process study's
    assert _table_lines(md) == _table_lines(sensitivity.markdown(old, [], []))
    assert len(_table_lines(md)) == 4
    # and the JSON's numbers
    for p in old:
        assert [pt["value"] for pt in js["sweeps"][p]] == [pt["value"] for pt in old[p]]
        for a, b in zip(js["sweeps"][p], old[p]):
            for k in ("scheme1_total_J", "scheme1_loss_J", "scheme2_total_J", "scheme1_peak_abs_torque"):
                assert a[k] == pytest.approx(b[k], rel=1e-12), (p, a["value"], k)
            assert a["scheme_steps_over_limit"] == b["scheme_steps_over_limit"]
            assert a["saturated_steps"] == b["saturated_steps"]
            for opt in ("paper_gpm", "energy_optimum"):
                for k in ("total_J", "saving_vs_scheme2_percent", "peak_positive_reduction_percent",
                          "peak_negative_reduction_percent"):
                    assert a[opt][k] == pytest.approx(b[opt][k], rel=1e-9, abs=1e-9), (p, a["value"], opt, k)
                assert a[opt]["steps_over_limit"] == b[opt]["steps_over_limit"]
    c = js["comparison"]
    assert c["points"] == 4 and c["beyond_rounding"] == [] and c["missing"] == []
    assert "No difference beyond rounding." in md
    assert js["source"]["tasks"] == 8 and js["source"]["failed"] == 0


def test_sensitivity_comparison_lists_what_moved():
    from studies.sweep_report import compare_studies

    pt = {"value": 16.0, "scheme1_total_J": 100.0, "scheme1_loss_J": 50.0, "scheme2_total_J": 101.0,
          "scheme_steps_over_limit": 3,
          "paper_gpm": {"total_J": 99.0, "saving_vs_scheme2_percent": 1.0, "peak_positive_reduction_percent": 2.0,
                        "peak_negative_reduction_percent": 3.0, "steps_over_limit": 0}}
    moved = json.loads(json.dumps(pt))
    moved["paper_gpm"]["total_J"] = 98.0
    moved["scheme1_total_J"] = 100.0 * (1 + 1e-9)  # rounding
    c = compare_studies({"speed": [moved]}, {"speed": [pt, {**pt, "value": 1.0}]})
    assert c["points"] == 1 and c["missing"] == [["speed", 1.0]]
    assert [(d["quantity"], d["before"], d["now"]) for d in c["beyond_rounding"]] == [
        ("paper_gpm.total_J", 99.0, 98.0)]
    assert c["beyond_rounding"][0]["difference"] == pytest.approx(-1 / 99)
