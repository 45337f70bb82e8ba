"""The traction study (issue 15 item 4) on its own scenario of a high mass centre (the dash: 71 steps)."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest

from studies import traction_study as S


def test_dash_trajectory_is_rest_to_rest_and_its_derivatives_match():
    tr = S.DashTrajectory()
    t = np.linspace(0.0, tr.duration, 57)
    h = 1e-6
    np.testing.assert_allclose(tr.velocity(t), (tr.pose(t + h) - tr.pose(t - h)) / (2 * h), atol=1e-6)
    np.testing.assert_allclose(tr.acceleration(t), (tr.velocity(t + h) - tr.velocity(t - h)) / (2 * h), atol=1e-5)
    np.testing.assert_allclose(tr.velocity(np.array([0.0, tr.duration])), 0.0, atol=1e-12)
    end = tr.pose(tr.duration)
    assert math.hypot(end[0], end[1]) == pytest.approx(S.DASH["distance_m"])
    assert end[2] == pytest.approx(S.DASH["turn_rad"])
    assert tr.peak_acceleration == pytest.approx(np.hypot(*tr.acceleration(0.0)[:2]))


def test_study_robots_share_mu_and_the_static_load():
    box, circle = S.study_robot("box", 0.5), S.study_robot("circle", 0.5)
    assert box.traction_model == "box" and circle.traction_model == "circle" and circle.mu == S.MU
    np.testing.assert_allclose(box.normal_force, circle.normal_force)
    lo, up = box.torque_limits()  # Eq. 33 with mu on both joints: mu N r and mu N b, within the motors
    np.testing.assert_allclose(up, np.minimum(box.motor_limit, S.MU * np.repeat(box.normal_force, 2) * box.lever))
    assert S.circle_kind("clarabel") == "exact" and S.circle_kind("osqp") == "polygon"
    if not _circles("gpm"):  # until gpm solves circles (the registry says which backends do)
        with pytest.raises(ValueError):
            S.circle_kind("gpm")


def _circles(name):
    from allocator.backends import backend_spec

    return bool(backend_spec(name).circle)


@pytest.fixture(scope="module")
def dash_run():
    (sc,) = S.scenarios(("dash",))
    return S.run_scenario(sc)


def test_dash_lifts_a_wheel_and_the_box_would_slip(dash_run):
    s = S.summary(dash_run)
    assert s["normal_forces"]["lift_off_steps"] > 0
    box, circle, poly = (s["models"][m] for m in S.MODELS)
    assert box["slip_steps"] > 0 and box["slip_steps_on_lifted_wheels"] > 0
    assert circle["slip_steps"] == 0 and poly["slip_steps"] == 0  # every returned solution in its circles
    assert float(dash_run.utilisation("circle").max()) <= 1 + S.SLIP_TOL
    assert s["polygon_vs_exact"]["max_polygon_utilisation"] <= 1 + S.SLIP_TOL
    # the circle model's N balances the weight at every step, as the box's static split does
    np.testing.assert_allclose(dash_run.normal_forces.sum(axis=1), dash_run.static_forces.sum(axis=1), rtol=1e-9)
    np.testing.assert_allclose(dash_run.static_forces.sum(axis=1), 72.0 * 9.81, rtol=1e-12)


def test_study_loads_are_at_the_contact_points(dash_run):
    """The study's robot is rigid: the box's static N at each step is the split at that step's steering
    (regression: it used to be one steering-independent 176.6 N per wheel)."""
    robot = S.study_robot("box", 0.5)
    assert robot.dynamics == "rigid"
    for k in (0, 20, 40, 70):
        np.testing.assert_array_equal(dash_run.static_forces[k],
                                      robot.static_normal_forces(dash_run.states.steering[k]))
    assert np.ptp(dash_run.static_forces, axis=0).max() > 10.0  # the casters turn, the loads follow


def test_cli_writes_json_and_figures(tmp_path):
    p = argparse.ArgumentParser()
    S.configure(p)
    args = p.parse_args(["--out", str(tmp_path / "out"), "--figures", str(tmp_path / "fig"), "--scenarios", "dash",
                         "--no-progress"])
    assert S.run(args) == 0
    res = json.loads((tmp_path / "out" / "traction_study.json").read_text())
    assert set(res["scenarios"]) == {"dash"} and res["mu"] == S.MU
    names = {f.name for f in (tmp_path / "fig").iterdir()}
    assert names == {"traction_utilisation_dash.png", "traction_energy.png", "traction_normal_forces_dash.png"}


def test_traction_study_is_a_subcommand():
    from studies.cli import SUBCOMMANDS, build_parser

    assert SUBCOMMANDS["traction-study"][0] == "studies.traction_study"
    args = build_parser().parse_args(["traction-study", "--scenarios", "dash"])
    assert args.scenarios == "dash"
