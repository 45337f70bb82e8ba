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
            "steps_saturated": sum(r.status == "saturated" for r in res)}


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
