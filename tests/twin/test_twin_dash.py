"""The traction study's dash in closed loop (issue 25, item 4): the normal forces the allocator uses against
MuJoCo's along the dash within 1 % of the static load, and with circle traction no loaded wheel slipping.

Two defects made the closed loop fail there (docs/twin.md, "The dash"): the loop gave circle traction's load
transfer the derivative of the body-frame twist instead of the platform's true acceleration R^T a (off by
omega z x v, 3.2 m/s^2 in the middle of the dash: the loads 120 N off), and it allocated commands the floor
cannot give (at the stop: saturation, then the PD's demand beyond tipping, wheels bouncing and sliding).
The demand limit (twin.demand) asks only for what the contact model can deliver.

The load split (docs/model.md T4-T5) for more than three wheels is the least-norm one: identical unilateral
springs at the tyres' contact points under a rigid platform, MuJoCo's soft contacts being such springs.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco")

from scipy.spatial import ConvexHull  # noqa: E402

from allocator import Allocator  # noqa: E402
from allocator.traction import GRAVITY  # noqa: E402
from allocator.trajectory import platform_acceleration, platform_twist, trajectory_states  # noqa: E402
from studies.simulate_missions import dash_mission  # noqa: E402
from twin.control import Gains, InProcess, TaskSpaceController  # noqa: E402
from twin.demand import DEFAULT_LIMIT, DemandLimit, limited_demand, load_acceleration  # noqa: E402
from twin.simulation import CONTACT_TRANSIENT, SLIDING, simulate  # noqa: E402

SLIP_FLOOR = 5e-3  # m/s: above MuJoCo's contact creep (the launch creeps at ~1 mm/s), a tyre that slides


def dash_run(duration=None, hold=0.0, limit=DEFAULT_LIMIT):
    m = dash_mission()
    robot = m.robot
    run = simulate(robot, m.trajectory, InProcess(Allocator(robot, "energy", "clarabel")),
                   TaskSpaceController(robot, Gains(20.0)), control_period=0.01, duration=duration, hold=hold,
                   limit=limit)
    return robot, run


def static_load(robot):
    return robot.total_mass * GRAVITY / robot.n


def normal_force_error(run):
    d = run.data
    return np.abs(d["model_normal_force"] - d["contact_force"][..., 2]).max(axis=1)


def loaded_wheels_sliding(run, robot):
    """Ticks where a wheel carrying >= 5 % of the static load is at its friction circle or slides."""
    d = run.data
    loaded = d["contact_force"][..., 2] > 0.05 * static_load(robot)
    return ((run.utilisation() >= SLIDING) | (d["slip"] > SLIP_FLOOR)) & loaded


def test_load_acceleration_is_the_platforms_true_acceleration():
    """The load transfer's input from the body twist's derivative: R^T a_world and theta_ddot, against the
    reference's own world acceleration rotated into the platform frame."""
    tr = dash_mission().trajectory
    for t in np.linspace(0.05, 1.35, 9):
        pose, v, a = tr.pose(t), tr.velocity(t), tr.acceleration(t)
        got = load_acceleration(platform_twist(pose, v), platform_acceleration(pose, v, a))
        assert np.allclose(got, platform_twist(pose, a), atol=1e-12)


def test_dash_launch_and_middle_normal_forces_match_mujoco_and_no_loaded_wheel_slides():
    """The fast sample: the first 0.8 s (launch at 0.41 g, then the middle at full speed, where omega z x v is
    largest). Every tick after the contacts' first 20 ms: the allocator's load split within 1 % of the static
    load of MuJoCo's normal forces (the old loop, with the twist's derivative as the acceleration: 126 N off
    at t = 0.6 s); no loaded wheel at its friction circle or sliding."""
    robot, run = dash_run(duration=0.8)
    t = run.data["time"]
    err = normal_force_error(run)[t >= CONTACT_TRANSIENT - 1e-9]
    assert np.isfinite(err).all()
    assert err.max() < 0.01 * static_load(robot), err.max()
    assert not loaded_wheels_sliding(run, robot).any()


def test_demand_limit_at_the_stop_allocates_what_the_floor_can_give():
    """At the stop's state, a command 1.5 times the reference's deceleration (a PD catching up): alone it is
    not allocatable (saturated or tipping); limited, the wrench is met exactly (C^T tau = F), unsaturated,
    every wheel keeps 5 % of its static load, and the zero-moment point of the allocated acceleration lies
    inside the contact points' polygon (scipy's convex hull, not the load split)."""
    from allocator import AllocationInputError

    m = dash_mission()
    robot, tr = m.robot, m.trajectory
    st = trajectory_states(robot, tr, times=np.array([0.0, 1.2, 1.3]))
    k = 2
    phi, twist, qd = st.steering[k], st.twist[k], st.joint_velocity[k]
    command = 1.5 * st.acceleration[k]
    controller = TaskSpaceController(robot)
    allocator = Allocator(robot, "energy", "clarabel")
    full = load_acceleration(twist, command)
    try:
        unlimited = allocator.step(phi, robot.required_wrench(phi, twist, command), qd, acceleration=full).status
    except AllocationInputError:
        unlimited = "tips"
    assert unlimited in ("saturated", "tips")
    d = limited_demand(robot, controller, InProcess(allocator), phi, twist, qd, command, DemandLimit(0.05))
    assert 0.0 < d.scale < 1.0 and d.allocation.status == "optimal"
    C = robot.constraint_matrix(phi)
    assert np.allclose(C.T @ d.allocation.torques, d.wrench, atol=1e-6 * np.abs(d.wrench).max())
    assert np.allclose(d.load_acceleration, d.scale * full)
    assert d.normal_forces.min() >= 0.05 * static_load(robot) - 1e-9
    (A, _, _), com = robot.support(phi)
    ac = np.array([d.load_acceleration[0] - d.load_acceleration[2] * com[1],
                   d.load_acceleration[1] + d.load_acceleration[2] * com[0]])
    zmp = np.array(com) - robot.com_height * ac / GRAVITY
    hull = ConvexHull(A[1:].T)
    assert (hull.equations[:, :2] @ zmp + hull.equations[:, 2]).max() < 0.0


@pytest.mark.slow
def test_the_whole_dash_normal_forces_and_no_slip_with_the_demand_limit_and_not_without():
    """The whole dash and a second at the goal. With the demand limit: no saturated tick, no tipping, the
    allocator's load split within 1 % of the static load of MuJoCo's at every tick along the dash (after the
    first 20 ms), no loaded wheel at its circle or sliding over the whole run, and the robot at rest at the
    goal (< 1 mm). Without it (the loop as it was, with the load transfer's acceleration fixed) the stop
    saturates and a loaded wheel slides."""
    robot, run = dash_run(hold=1.0)
    d, t = run.data, run.data["time"]
    assert not (np.asarray(d["status"]) == "saturated").any()
    err = normal_force_error(run)
    along = (t >= CONTACT_TRANSIENT - 1e-9) & (t <= run.reference_end + 1e-9)
    assert np.isfinite(err).all()
    assert err[along].max() < 0.01 * static_load(robot), (err[along].max(), t[along][np.argmax(err[along])])
    assert not loaded_wheels_sliding(run, robot).any()
    assert run.position_error[-1] < 1e-3
    assert (d["demand_scale"] < 1).any()  # the stop is limited: the dash as planned is beyond the floor

    robot, free = dash_run(limit=None)
    assert (np.asarray(free.data["status"]) == "saturated").any()
    assert loaded_wheels_sliding(free, robot).any()


def test_simulate_dash_reports_the_demand_limit_and_the_normal_forces(tmp_path):
    import json

    from studies.cli import main

    code = main(["simulate", "--mission", "dash", "--backend", "clarabel", "--duration", "0.3", "--out",
                 str(tmp_path), "--no-progress", "--no-animation"])
    assert code == 0
    r = json.loads((tmp_path / "simulate.json").read_text())
    assert r["duration_s"] == pytest.approx(0.3)  # a cut mission has no hold
    assert r["demand"]["ticks_limited"] == 0 and r["demand"]["min_scale"] == 1.0
    nf = r["normal_forces"]
    assert nf["max_error_of_static"] < 0.01 and nf["static_load_n"] == pytest.approx(72.0 * GRAVITY / 4)
    assert (tmp_path / "twin_dash_loads.png").is_file()


@pytest.mark.slow
def test_a_dash_planned_within_the_floors_limits_is_tracked_as_the_model_predicts():
    """The same dash in 1.8 s (peak 2.46 m/s^2, below the stop's no-lift limit): never limited, tracked to
    < 1 mm, the normal forces within 1 % of the static load of MuJoCo's, no loaded wheel sliding."""
    m = dash_mission(time=1.8)
    robot = m.robot
    run = simulate(robot, m.trajectory, InProcess(Allocator(robot, "energy", "clarabel")),
                   TaskSpaceController(robot, Gains(20.0)), control_period=0.01)
    t = run.data["time"]
    assert (run.data["demand_scale"] == 1.0).all()
    assert run.position_error.max() < 1e-3
    assert normal_force_error(run)[t >= CONTACT_TRANSIENT - 1e-9].max() < 0.01 * static_load(robot)
    assert not loaded_wheels_sliding(run, robot).any()


def test_a_min_load_outside_zero_to_one_is_refused_by_name(tmp_path, capsys):
    from studies.cli import main

    assert main(["simulate", "--mission", "dash", "--min-load", "1.5", "--out", str(tmp_path), "--no-progress",
                 "--no-animation"]) == 2
    assert "--min-load" in capsys.readouterr().err
