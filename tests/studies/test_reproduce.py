"""Issue 6: the reproduction of the paper's Section 5 (studies.reproduce, studies.sensitivity).

Budget: the end-to-end run uses the first 10 s of the trajectory; the full-trajectory limit checks use the
exact energy optimum through a convex backend (fast), at k = 1 and at a speed where the schemes break the
limits (k = 13: the schemes exceed the limits, the problem is still feasible at every step).
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from studies.cli import main
from studies.reproduce import FIGURES, SCHEMES, STARTS, make_robot, run_scenario, scheme_summary

KEYS = ("energy_loss_J", "energy_output_J", "energy_total_J", "peak_positive_torque", "peak_negative_torque",
        "steps_over_limit")
TOL = 1e-9


def _independent_power(tau, qd, ka, kb):
    """Eq. 22 written out again (no allocator.energy): sum_j kb tau^2 + ka |tau| + max(tau qdot, 0)."""
    out = np.where(tau * qd > 0, tau * qd, 0.0).sum(axis=1)
    loss = (kb * tau * tau + ka * np.abs(tau)).sum(axis=1)
    return out, loss


def _trapezoid(y, t):
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    assert main(["reproduce", "--out", str(out), "--duration", "10", "--no-progress",
                 "--tolerance", "1e-6"]) == 0
    with open(out / "results.json") as fh:
        res = json.load(fh)
    return out, res, dict(np.load(out / "series.npz"))


def test_outputs_exist(reproduced):
    out, res, _ = reproduced
    for name in FIGURES:
        path = out / name
        assert path.exists() and path.stat().st_size > 5000, name
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert set(res["schemes"]) == set(SCHEMES)
    for s in SCHEMES:
        for k in KEYS:
            assert k in res["schemes"][s], (s, k)
            assert np.isfinite(res["schemes"][s][k]), (s, k)
    assert set(res["iterations"]) == set(STARTS)
    for st in STARTS:
        assert res["iterations"][st] is not None and res["iterations"][st] >= 0
    assert res["scenario"]["steps"] == 101


def test_energy_is_integral_of_reported_power(reproduced):
    _, res, ser = reproduced
    t, qd, ka, kb = ser["time"], ser["joint_velocity"], ser["kappa_a"], ser["kappa_b"]
    for s in SCHEMES:
        tau, power = ser[f"torques_{s}"], ser[f"power_{s}"]
        out, loss = _independent_power(tau, qd, ka, kb)
        np.testing.assert_allclose(power[:, 0], out, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(power[:, 1], loss, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(power[:, 2], out + loss, rtol=1e-12, atol=1e-12)
        r = res["schemes"][s]
        assert r["energy_output_J"] == pytest.approx(_trapezoid(power[:, 0], t), rel=1e-10)
        assert r["energy_loss_J"] == pytest.approx(_trapezoid(power[:, 1], t), rel=1e-10)
        assert r["energy_total_J"] == pytest.approx(_trapezoid(power[:, 2], t), rel=1e-10)
        assert r["energy_total_J"] == pytest.approx(r["energy_output_J"] + r["energy_loss_J"], rel=1e-12)


def test_values_are_sane(reproduced):
    _, res, ser = reproduced
    sch = res["schemes"]
    # the exact energy optimum spends less exact energy than both schemes (and than the GPM runs)
    for other in ("scheme1", "scheme2", "paper_gpm", "energy_zone"):
        assert sch["energy_optimum"]["energy_total_J"] < sch[other]["energy_total_J"] * (1 + 1e-9), other
    lo, up = ser["lower"], ser["upper"]
    robot = make_robot()
    C = np.array([robot.constraint_matrix(p) for p in ser["steering"]])
    for s in SCHEMES:
        tau = ser[f"torques_{s}"]
        # every distribution meets the same wrench (F + C^T tau_f)
        np.testing.assert_allclose(np.einsum("tmk,tm->tk", C, tau), ser["demand"], atol=1e-6)
        assert sch[s]["peak_positive_torque"] == pytest.approx(tau.max())
        assert sch[s]["peak_negative_torque"] == pytest.approx(tau.min())
        over = ((tau > up + TOL) | (tau < lo - TOL)).any(axis=1).sum()
        assert sch[s]["steps_over_limit"] == over
    for s in ("paper_gpm", "energy_zone", "energy_optimum"):
        tau = ser[f"torques_{s}"]
        assert np.all(tau <= up + TOL) and np.all(tau >= lo - TOL), s
        assert sch[s]["steps_over_limit"] == 0
    # output power is set by the motion: nearly the same for every distribution at k = 1
    outs = [sch[s]["energy_output_J"] for s in SCHEMES]
    assert max(outs) - min(outs) < 0.05 * max(outs)
    # the three GPM starts reach the same (local) optimum of the paper criterion
    for st in STARTS:
        assert res["iterations_detail"][st]["max_abs_torque_difference_to_warm_start"] < 1e-4


def _full_run(speed, schemes=("scheme1", "scheme2", "energy_optimum")):
    robot = make_robot()
    run = run_scenario(robot, speed, schemes=schemes, iterations=False, progress=False, tolerance=1e-6)
    return run, {s: scheme_summary(run, s) for s in run.torques}


def test_full_trajectory_optimum_within_limits():
    run, s = _full_run(1.0, ("scheme1", "scheme2", "paper_gpm", "energy_optimum"))
    assert len(run.time) == 1257
    for opt in ("paper_gpm", "energy_optimum"):
        tau = run.torques[opt]
        assert np.all(tau <= run.upper + TOL) and np.all(tau >= run.lower - TOL), opt
        assert s[opt]["steps_over_limit"] == 0
        assert s[opt]["max_wrench_residual"] < 1e-6, opt
    assert s["energy_optimum"]["energy_total_J"] < min(s["scheme1"]["energy_total_J"], s["scheme2"]["energy_total_J"])


def test_full_trajectory_fast_schemes_break_limits_optimum_does_not():
    """At k = 13 the pseudo-inverse schemes exceed the traction limits (the situation of the paper's Fig. 10);
    the optimum keeps every torque within them at every step while meeting the wrench."""
    run, s = _full_run(13.0, ("scheme1", "scheme2", "paper_gpm", "energy_optimum"))
    assert s["scheme1"]["steps_over_limit"] > 0 and s["scheme2"]["steps_over_limit"] > 0
    for opt in ("paper_gpm", "energy_optimum"):
        assert run.status[opt].get("saturated", 0) == 0, opt
        tau = run.torques[opt]
        assert np.all(tau <= run.upper + TOL) and np.all(tau >= run.lower - TOL), opt
        assert s[opt]["steps_over_limit"] == 0
        assert s[opt]["max_wrench_residual"] < 1e-6, opt
    # the paper's Fig. 10 claim in kind: the GPM lowers the positive peak below both schemes'
    assert s["paper_gpm"]["peak_positive_torque"] < min(s["scheme1"]["peak_positive_torque"],
                                                        s["scheme2"]["peak_positive_torque"])


def test_schemes_carry_joint_friction():
    robot = make_robot(rolling_coulomb=0.2, steering_viscous=0.01)
    run = run_scenario(robot, 1.0, 2.0, schemes=("scheme1", "scheme2", "energy_optimum"), iterations=False,
                       progress=False)
    for k, phi in enumerate(run.states.steering):
        C = robot.constraint_matrix(phi)
        target = run.states.wrench[k] + C.T @ robot.joint_friction(run.joint_velocity[k])
        for sch in run.torques:
            np.testing.assert_allclose(C.T @ run.torques[sch][k], target, atol=1e-8)


def test_sensitivity_smoke(tmp_path):
    from studies import sensitivity as S

    study = S.sweep(sweeps=["rolling_coulomb"], duration=3.0, progress=False)
    pts = study["rolling_coulomb"]
    assert [p["value"] for p in pts] == S.SWEEPS["rolling_coulomb"][0]
    e = [p["scheme1_total_J"] for p in pts]
    assert all(b > a for a, b in zip(e, e[1:]))  # friction costs energy
    for p in pts:
        assert p["energy_optimum"]["saving_vs_scheme2_percent"] >= -1e-6
    cal = S.calibrate("rolling_coulomb", 100.0, duration=3.0)
    assert cal["reached"] and cal["scheme1_total_J"] == pytest.approx(100.0, rel=1e-3)
    S.figure(study, os.path.join(tmp_path, "s.png"))
    assert os.path.getsize(os.path.join(tmp_path, "s.png")) > 5000
