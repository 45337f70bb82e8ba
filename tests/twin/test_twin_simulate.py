"""`pcw-allocator simulate` (issue 25, items 3 and 5): the closed loop in MuJoCo, measured there; a simulated run
recorded as MCAP and replayed; the allocator over a real service's /v1/stream."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("mujoco")

from allocator import Allocator, load_robot  # noqa: E402
from allocator.trajectory import PaperTrajectory  # noqa: E402
from studies.cli import main  # noqa: E402
from twin.control import Gains, InProcess, OverStream, TaskSpaceController  # noqa: E402
from twin.simulation import predicted_energy, simulate  # noqa: E402

ROBOT = "paper-4pcw-rigid"
FAST = PaperTrajectory(8.0)  # the paper's path 8 times faster: torques of N m, casters swinging


def feedforward(robot, kind):
    desc = robot.to_description()
    desc["dynamics"] = kind
    return load_robot(desc)


def test_simulate_command_reports_tracking_and_measured_energy(tmp_path):
    code = main(["simulate", "--mission", "paper", "--speed", "8", "--duration", "1.0", "--out", str(tmp_path),
                 "--no-progress", "--no-animation", "--backend", "osqp"])
    assert code == 0
    r = json.loads((tmp_path / "simulate.json").read_text())
    assert r["feedforward"] == "rigid" and r["physics_rate_hz"] >= 1000
    assert r["tracking"]["position_rms_mm"] < 1.0
    assert abs(r["energy"]["prediction_error"]) < 0.01
    assert r["energy"]["measured_j"] > 0 and (tmp_path / "twin_paper_k8.png").is_file()
    assert set(r["targets"]) == {"twin_tracking_rms_mm", "twin_energy_prediction_error"}


def test_rigid_model_predicts_the_energy_mujoco_measures_and_the_paper_model_does_not():
    """The plant has the URDF's bodies (caster 3.4 kg on the axis): the energy the rigid model predicts along
    the reference is within 1 % of the energy measured in MuJoCo with feedback; the paper model's prediction,
    whose dynamics miss the casters' sideways and yaw inertia, is off by ten times more, and its feed-forward
    tracks worse (the first seconds, from rest, are mostly acceleration, where the two models agree to 0.5 %:
    the run needs the casters swinging)."""
    robot = load_robot(ROBOT)
    error, rms = {}, {}
    for kind in ("rigid", "paper"):
        model = feedforward(robot, kind)
        run = simulate(robot, FAST, InProcess(Allocator(robot, "energy", "osqp")),
                       TaskSpaceController(model, Gains(20.0)), control_period=0.01, duration=4.0)
        predicted = predicted_energy(model, FAST, InProcess(Allocator(robot, "energy", "osqp")), duration=4.0)
        error[kind] = abs(predicted - run.energy) / run.energy
        rms[kind] = float(np.sqrt(np.mean(run.position_error ** 2)))
    assert error["rigid"] < 0.01 and error["paper"] > 10 * error["rigid"], error
    assert rms["rigid"] < 0.5 * rms["paper"], rms  # the PD makes up what the paper feed-forward misses


def test_energy_is_measured_from_what_mujoco_applied():
    """The measured energy is docs/spec.md section 3's motor model over MuJoCo's actuator torques and joint velocities:
    with the same torques held, it equals the allocator's exact power times the time to 1e-9, and it is not
    the allocator's power integrated along the run where the feedback changes the torques."""
    from allocator.energy import power_split

    robot = load_robot(ROBOT)
    tau = np.array([0.5, -0.2, 0.4, 0.1, -0.3, 0.2, 0.6, -0.1])

    class Hold:
        def __call__(self, steering, wrench, joint_velocity, acceleration):
            from twin.control import Allocation

            return Allocation(tau, "optimal", np.zeros(8, dtype=int), 0.0, 0.0)

    run = simulate(robot, PaperTrajectory(1.0), Hold(), TaskSpaceController(robot), control_period=0.001,
                   duration=0.2)
    # rebuild the measurement from the recorded joint velocities (one control tick per physics step)
    qd = run.data["joint_velocity"]
    expected = sum(power_split(tau, q, robot.kappa_a, robot.kappa_b).total for q in qd[1:]) * run.timestep
    loss = float((robot.kappa_a * np.abs(tau) + robot.kappa_b * tau ** 2).sum()) * 0.2
    assert run.energy_loss == pytest.approx(loss, rel=1e-9)
    assert run.energy == pytest.approx(expected, rel=0.02)  # the last step's velocity is not recorded


def test_a_simulated_run_is_recorded_as_mcap_and_replayed(tmp_path):
    from studies.mcap_io import read_topic

    rec, out = tmp_path / "run.mcap", tmp_path / "replayed.mcap"
    robot_json = tmp_path / "robot.json"
    robot_json.write_text(json.dumps(load_robot(ROBOT).to_description()))
    assert main(["simulate", "--mission", "paper", "--speed", "8", "--duration", "0.3", "--out", str(tmp_path),
                 "--no-progress", "--no-animation", "--backend", "clarabel", "--mcap", str(rec)]) == 0
    inputs = read_topic(rec, "/pcw/input")
    recorded = read_topic(rec, "/pcw/torques")
    assert len(inputs) == len(recorded) == 30 and len(read_topic(rec, "/pcw/pose")) == 30
    assert main(["replay", str(rec), "--robot", str(robot_json), "--backend", "clarabel", "--out", str(out),
                 "--no-progress"]) == 0
    replayed = read_topic(out, "/pcw/torques")
    a = np.array([m["torques"] for m in recorded])
    b = np.array([m["torques"] for m in replayed])
    assert np.abs(a - b).max() < 1e-6 * (1 + np.abs(a).max())


def test_the_loop_runs_over_a_real_service_stream():
    from api.client import StreamClient
    from studies.servers import Server

    robot = load_robot(ROBOT)
    ctrl = TaskSpaceController(robot, Gains(20.0))
    local = simulate(robot, FAST, InProcess(Allocator(robot, "energy", "clarabel")), ctrl, control_period=0.01,
                     duration=0.3)
    with Server() as server, StreamClient(server.url, robot=robot.to_description(), criterion="energy",
                                          backend="clarabel") as client:
        remote = simulate(robot, FAST, OverStream(client), ctrl, control_period=0.01, duration=0.3)
    assert np.abs(remote.data["torques"] - local.data["torques"]).max() < 1e-5
    assert remote.energy == pytest.approx(local.energy, rel=1e-5)


def test_bench_twin_targets_are_named_and_skipped_without_mujoco(monkeypatch):
    """The bench's twin section: both targets by name; without MuJoCo, not measured with the reason."""
    import builtins

    from studies import bench_twin

    real_import = builtins.__import__

    def no_mujoco(name, *args, **kwargs):
        if name == "mujoco":
            raise ModuleNotFoundError("No module named 'mujoco'", name="mujoco")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_mujoco)
    r = bench_twin.measure(quick=True)
    assert "MuJoCo is not installed" in r["skipped"]
    assert {t["name"] for t in r["targets"]} == {"twin_tracking_rms_mm", "twin_energy_prediction_error"}
    assert all(t["value"] is None and t["met"] is None for t in r["targets"])


def test_bad_simulate_arguments_are_refused_naming_the_option(tmp_path, capsys):
    """A PD too fast for its control rate (measured: omega T = 1 diverges, energy x 500), a physics rate
    below 1 kHz and a mission file with a bad entry are refused before anything runs, naming what is wrong."""
    base = ["simulate", "--out", str(tmp_path), "--no-progress", "--no-animation"]
    assert main([*base, "--control-rate", "20", "--gain", "20"]) == 2
    assert "--gain" in capsys.readouterr().err
    assert main([*base, "--rate", "500"]) == 2
    assert "--rate" in capsys.readouterr().err
    bad = tmp_path / "m.toml"
    bad.write_text('[trajectory]\nkind = "waypoints"\ntime = [0, 1]\nx = [0, 1, 2]\ny = [0, 0]\ntheta = [0, 0]\n')
    assert main([*base, "--mission", str(bad)]) == 2
    assert "trajectory.x" in capsys.readouterr().err


def test_a_waypoint_mission_file_is_tracked(tmp_path):
    good = tmp_path / "aisle.toml"
    good.write_text('name = "aisle"\n[trajectory]\nkind = "waypoints"\ntime = [0.0, 1.5, 3.0]\n'
                    'x = [0.0, 0.6, 0.6]\ny = [0.0, 0.0, 0.4]\ntheta = [0.0, 0.0, 0.8]\n')
    assert main(["simulate", "--mission", str(good), "--out", str(tmp_path), "--no-progress",
                 "--no-animation"]) == 0
    r = json.loads((tmp_path / "simulate.json").read_text())
    assert r["mission"] == "aisle" and r["tracking"]["position_rms_mm"] < 1.0
