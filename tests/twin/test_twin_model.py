"""The allocator's model against MuJoCo (the twin's MJCF of the same robot): kinematics from MuJoCo's contact
Jacobians, the required wrench from MuJoCo's inverse dynamics under the no-slip constraints (issue 25)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

pytest.importorskip("mujoco")

from twinhelp import inverse_dynamics, no_slip_qacc, projected_wrench, random_motion, random_robot  # noqa: E402

from allocator import load_robot  # noqa: E402
from twin.engine import Twin  # noqa: E402

SIZES = (3, 4, 6)
MODELS = ("paper", "rigid")  # the paper's lumped PCWs (docs/spec.md section 2), the bodies of docs/spec.md section 9


def contact_jacobian_joint_velocity(twin) -> np.ndarray:
    """The joint velocities that make every contact's tangential velocity zero, from MuJoCo's own contacts
    (collision detection) and constraint Jacobian rows (efc_J, elliptic cones: normal, tangent, tangent):
    J_joints qdot = -J_platform v_platform, solved for qdot."""
    m, d = twin.model, twin.data
    m.opt.jacobian = mujoco.mjtJacobian.mjJAC_DENSE
    # the tyres 1e-12 m into the floor: a contact at distance 0 makes no constraint row, and MuJoCo puts the
    # contact point halfway into the penetration (a rolling radius that much smaller)
    d.qpos[2] -= 1e-12
    mujoco.mj_forward(m, d)
    J = d.efc_J.reshape(d.nefc, m.nv)
    rows = []
    for k in range(d.ncon):
        a = int(d.contact[k].efc_address)
        rows.extend([a + 1, a + 2])  # the two tangential rows
    assert len(rows) == 2 * twin.robot.n, "every tyre touches the floor"
    Jt = J[rows]
    platform = np.arange(6)
    rhs = -Jt[:, platform] @ d.qvel[platform]
    return np.linalg.solve(Jt[:, twin.dof_index], rhs)


@pytest.mark.parametrize("n", SIZES)
def test_joint_velocities_are_those_of_mujocos_contact_jacobians(n):
    robot = random_robot(n, seed=10 + n, dynamics="rigid")
    twin = Twin(robot)
    rng = np.random.default_rng(n)
    worst = 0.0
    for _ in range(20):
        phi, xd, _ = random_motion(rng, n)
        twin.set_state([rng.normal(), rng.normal(), rng.uniform(-np.pi, np.pi)], phi, xd)
        qd_mj = contact_jacobian_joint_velocity(twin)
        qd = robot.joint_velocity(phi, xd)
        worst = max(worst, np.abs(qd_mj - qd).max() / np.abs(qd).max())
    assert worst <= 1e-9


def test_a_wrong_caster_offset_is_caught_by_the_contact_jacobians():
    """The check has teeth: a model whose caster offsets are 1 % off disagrees with MuJoCo's contacts."""
    robot = random_robot(4, seed=14)
    desc = robot.to_description()
    for w in desc["wheels"]:
        w["offset"] *= 1.01
    wrong = load_robot(desc)
    twin = Twin(robot)
    rng = np.random.default_rng(0)
    phi, xd, _ = random_motion(rng, 4)
    twin.set_state([0, 0, 0.4], phi, xd)
    qd_mj = contact_jacobian_joint_velocity(twin)
    assert np.abs(qd_mj - wrong.joint_velocity(phi, xd)).max() > 1e-4 * np.abs(qd_mj).max()


@pytest.mark.parametrize("dynamics", MODELS)
@pytest.mark.parametrize("n", SIZES)
def test_required_wrench_is_mujocos_inverse_dynamics_under_the_no_slip_constraints(n, dynamics):
    robot = random_robot(n, seed=20 + n, dynamics=dynamics)
    twin = Twin(robot)
    rng = np.random.default_rng(100 + n)
    worst = 0.0
    for _ in range(20):
        phi, xd, xdd = random_motion(rng, n)
        twin.set_state([rng.normal(), rng.normal(), rng.uniform(-np.pi, np.pi)], phi, xd)
        F_mj = projected_wrench(twin, inverse_dynamics(twin, no_slip_qacc(twin, xdd)))
        F = robot.required_wrench(phi, xd, xdd)
        worst = max(worst, np.linalg.norm(F_mj - F) / np.linalg.norm(F))
    assert worst <= 1e-6


def test_platform_acceleration_needs_the_omega_cross_v_term():
    """The pitfall of issue 25: MuJoCo's world acceleration rotated into the body frame is not the derivative
    of the body-frame twist; the inverse dynamics disagree with the model by far more than the 1e-6 tolerance
    without it."""
    robot = random_robot(4, seed=24)
    twin = Twin(robot)
    rng = np.random.default_rng(7)
    phi, xd, xdd = random_motion(rng, 4)
    twin.set_state([0, 0, 0.3], phi, xd)
    qacc = no_slip_qacc(twin, xdd)
    qacc[0:2] = twin.heading_rotation() @ xdd[:2]  # R vdot: the omega z x v term dropped
    F_wrong = projected_wrench(twin, inverse_dynamics(twin, qacc))
    F = robot.required_wrench(phi, xd, xdd)
    assert np.linalg.norm(F_wrong - F) > 1e-4 * np.linalg.norm(F)  # 100 times the tolerance above


def test_the_paper_model_of_a_robot_with_bodies_misses_mujocos_inverse_dynamics():
    """The check has teeth for the dynamics too: the paper's lumped model of a robot with real bodies (caster
    mass off the wheel centre, yaw inertias) is off against MuJoCo by far more than 1e-6 (issue 25: ~14 %)."""
    robot = random_robot(4, seed=24, dynamics="rigid")
    desc = robot.to_description()
    desc["dynamics"] = "paper"
    paper = load_robot(desc)
    twin = Twin(robot)
    rng = np.random.default_rng(3)
    phi, xd, xdd = random_motion(rng, 4)
    twin.set_state([0, 0, 0.3], phi, xd)
    F_mj = projected_wrench(twin, inverse_dynamics(twin, no_slip_qacc(twin, xdd)))
    assert np.linalg.norm(paper.required_wrench(phi, xd, xdd) - F_mj) > 1e-2 * np.linalg.norm(F_mj)
