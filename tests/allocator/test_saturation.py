"""Saturation, failed motors and rank-deficient statics as results (issues 13 and 14), checked against
independent routes: LPs (scipy's HiGHS) for reachability and the largest scale, every backend against the
others, hand-derived geometry for lost directions."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog

from allocator import AllocationInputError, Allocator, allocate, load_robot
from allocator.feasibility import closest_wrench, polish, reachable_scale
from allocator.kinematics import constraint_matrix

PHI = [0.1, 0.2, 0.3, 0.4]
QD = [1, 0, 1, 0, 1, 0, 1, 0]
BACKENDS = ["osqp", "clarabel", "cvxpy", "newton", "gpm", "daqp", "qpsolvers:daqp", "qpsolvers:quadprog"]


def reachable(C, F, lo, up) -> bool:
    """An LP's verdict: some lo <= tau <= up meets C^T tau = F."""
    res = linprog(np.zeros(C.shape[0]), A_eq=C.T, b_eq=F, bounds=list(zip(lo, up)), method="highs")
    return res.status == 0


@pytest.fixture(scope="module")
def robot():
    return load_robot("paper-4pcw")


# --- failed and stuck motors -------------------------------------------------------------------------------
@pytest.mark.parametrize("criterion", ["energy", "min_norm", "energy_zone", "feasible_zone"])
def test_failed_motors_give_exactly_zero_and_all_backends_agree(robot, criterion):
    ref = None
    for backend in BACKENDS:
        r = allocate(robot, PHI, [20.0, -10.0, 3.0], QD, criterion=criterion, backend=backend, failed_joints=[0, 3])
        assert r.torques[0] == 0.0 and r.torques[3] == 0.0 and r.fixed_joints == (0, 3)
        assert r.status == "optimal" and r.wrench_residual <= 1e-8
        if ref is None:
            ref = r
        assert abs(r.objective - ref.objective) <= 1e-5 * (1 + abs(ref.objective)), backend
        assert np.max(np.abs(r.torques - ref.torques)) <= 1e-3, backend


def test_a_stuck_motor_holds_its_torque_and_the_rest_compensate(robot):
    lo, up = (np.array(v) for v in robot.torque_limits())
    lo[2] = up[2] = 1.5
    for backend in ("osqp", "newton", "clarabel"):
        r = allocate(robot, PHI, [20.0, -10.0, 3.0], QD, backend=backend, limits=(lo, up))
        assert r.torques[2] == 1.5 and r.status == "optimal" and r.wrench_residual <= 1e-8


def test_failed_joints_are_checked():
    with pytest.raises(AllocationInputError) as e:
        Allocator("paper-4pcw", failed_joints=[8])
    assert e.value.field == "failed_joints[0]"
    with pytest.raises(AllocationInputError) as e:
        Allocator("paper-4pcw").step(PHI, [1.0, 0, 0], failed_joints="0")
    assert e.value.field == "failed_joints"


def test_failed_joints_per_step_override_the_allocator(robot):
    alloc = Allocator(robot, failed_joints=[1])
    assert alloc.step(PHI, [5.0, 0, 0]).torques[1] == 0.0
    r = alloc.step(PHI, [5.0, 0, 0], failed_joints=[4])
    assert r.torques[4] == 0.0 and r.torques[1] != 0.0


@pytest.mark.parametrize("backend", ["osqp", "clarabel", "newton", "gpm", "cvxpy"])
def test_lost_directions_are_a_result_not_an_error(robot, backend):
    """Three casters failed: one wheel is left, C^T has rank 2. The lost direction is orthogonal to what
    the wheel produces (C_i's rows), the result is saturated with at least F's component along it missing."""
    failed = [0, 1, 2, 3, 4, 5]
    F = np.array([20.0, -10.0, 3.0])
    r = allocate(robot, PHI, F, backend=backend, failed_joints=failed)
    assert r.status == "saturated" and r.lost_directions.shape == (1, 3)
    Ci = robot.constraint_matrix(PHI)[6:]
    assert np.max(np.abs(Ci @ r.lost_directions[0])) <= 1e-9
    along = float(r.lost_directions[0] @ F)
    assert abs(float(r.lost_directions[0] @ r.unallocated_wrench) - along) <= 1e-8 * (1 + abs(along))
    assert np.all(r.torques[:6] == 0.0)


@pytest.mark.parametrize("backend", ["newton", "gpm", "osqp", "clarabel"])
def test_coincident_wheel_centres_no_linalg_error(backend):
    """Issue 13, item 1: seven casters whose wheel centres coincide (every wheel steered to the common
    centre): C has rank 2, and F = (1, 0, 0) is within reach. Once a LinAlgError escaped newton and gpm."""
    n, b = 7, 0.05
    ang = 2 * np.pi * np.arange(n) / n
    desc = {"wheels": [{"x": float(b * np.cos(a)), "y": float(b * np.sin(a)), "radius": 0.05, "offset": b,
                        "mass": 1.0} for a in ang], "platform": {"mass": 20.0}}
    robot = load_robot(desc)
    C = robot.constraint_matrix(ang)
    assert np.linalg.matrix_rank(C) == 2
    r = allocate(robot, ang, [1.0, 0.0, 0.0], backend=backend)
    lo, up = robot.torque_limits()
    assert reachable(C, np.array([1.0, 0, 0]), lo, up)
    assert r.status == "optimal" and r.wrench_residual <= 1e-8


# --- direction-preserving and weighted saturation -------------------------------------------------------
@pytest.mark.parametrize("backend", ["osqp", "clarabel", "newton", "gpm", "daqp", "qpsolvers:daqp"])
def test_preserve_direction_scales_the_wrench(robot, backend):
    """Issue 14: [2000, -10, 3] came back bent ([1504, 162, -48] unallocated). Under preserve_direction the
    unallocated part is (1 - alpha) F with alpha the largest reachable scale, checked by bisection on an LP."""
    F = np.array([2000.0, -10.0, 3.0])
    r = allocate(robot, PHI, F, backend=backend, saturation="preserve_direction")
    assert r.status == "saturated"
    u = r.unallocated_wrench
    assert np.linalg.norm(np.cross(u, F)) <= 1e-6 * np.linalg.norm(F) * np.linalg.norm(u)
    alpha = 1 - float(u @ F) / float(F @ F)
    C = robot.constraint_matrix(PHI)
    lo, up = robot.torque_limits()
    a, b = 0.0, 1.0
    for _ in range(40):
        mid = 0.5 * (a + b)
        a, b = (mid, b) if reachable(C, mid * F, lo, up) else (a, mid)
    assert abs(alpha - a) <= 1e-6
    least = allocate(robot, PHI, F, backend=backend)  # the default bends it
    assert np.linalg.norm(np.cross(least.unallocated_wrench, F)) > 1e-3 * np.linalg.norm(F) ** 2


def test_wrench_weights_shift_the_misfit(robot):
    F = [2000.0, -10.0, 300.0]
    plain = allocate(robot, PHI, F).unallocated_wrench
    heavy_z = allocate(robot, PHI, F, wrench_weights=[1.0, 1.0, 100.0]).unallocated_wrench
    heavy_x = allocate(robot, PHI, F, wrench_weights=[100.0, 1.0, 1.0]).unallocated_wrench
    assert abs(heavy_z[2]) < abs(plain[2]) and abs(heavy_x[0]) < abs(plain[0])
    with pytest.raises(AllocationInputError) as e:
        Allocator(robot, wrench_weights=[1.0, 0.0, 1.0])
    assert e.value.field == "options.wrench_weights"
    with pytest.raises(AllocationInputError) as e:
        Allocator(robot, saturation="clip")
    assert e.value.field == "options.saturation"


def test_saturated_torques_are_the_cheapest_way_to_the_reached_wrench(robot):
    """The saturated answer produces the closest wrench, and at no more energy than BVLS's arbitrary
    minimiser of the misfit (the reached wrench is allocated again at least criterion cost)."""
    F = np.array([900.0, -400.0, 60.0])
    r = allocate(robot, PHI, F, QD, backend="clarabel")
    assert r.status == "saturated"
    C = robot.constraint_matrix(PHI)
    lo, up = robot.torque_limits(QD)
    tau_ls, miss = closest_wrench(C, F, lo, up)
    assert np.allclose(r.unallocated_wrench, miss, atol=1e-6)
    crit_energy = allocate(robot, PHI, F - miss, QD, backend="clarabel").objective
    assert r.objective <= crit_energy + 1e-6


def test_a_tiny_wrench_missed_is_reported(robot):
    """Issue 13, item 7: |F| ~ 4.5e-4 missed by ~4.6e-7 was reported met (an absolute 1e-6 tolerance)."""
    C = robot.constraint_matrix(PHI)
    lo, up = np.full(8, -1e-5), np.full(8, 1e-5)
    d = np.array([1.0, 0.0, 0.0])
    alpha, _ = reachable_scale(C, d, lo, up)  # the largest reachable |F| along x
    F = (alpha + 4.6e-7) * d
    r = allocate(robot, PHI, F, limits=(lo, up))
    _, miss = closest_wrench(C, F, lo, up)  # the least-squares miss, a little under 4.6e-7 (y and m_z help)
    assert r.status == "saturated" and np.linalg.norm(r.unallocated_wrench) > 1e-7
    assert np.allclose(r.unallocated_wrench, miss, atol=1e-10)


def test_polish_never_makes_the_residual_worse():
    rng = np.random.default_rng(3)
    robot = load_robot("paper-4pcw")
    for _ in range(300):
        phi = rng.uniform(-np.pi, np.pi, 4)
        C = constraint_matrix(robot.x, robot.y, robot.radius, robot.offset, phi)
        lo = -rng.uniform(1e-9, 5, 8)
        up = rng.uniform(1e-9, 5, 8)
        F = rng.normal(0, 30, 3)
        tau0 = rng.uniform(lo, up)
        _, r = polish(C, F, lo, up, tau0)
        assert np.abs(r).max() <= np.abs(F - C.T @ np.clip(tau0, lo, up)).max() + 1e-12


def test_closest_wrench_is_certified_against_an_lp():
    """Where an LP says the wrench is reachable, the closest wrench misses nothing (no false saturation)."""
    rng = np.random.default_rng(5)
    robot = load_robot("paper-4pcw")
    checked = 0
    for _ in range(200):
        phi = rng.uniform(-np.pi, np.pi, 4)
        C = constraint_matrix(robot.x, robot.y, robot.radius, robot.offset, phi)
        lo, up = -rng.uniform(0.01, 5, 8), rng.uniform(0.01, 5, 8)
        F = rng.normal(0, 20, 3)
        tau, miss = closest_wrench(C, F, lo, up)
        assert np.all(np.isfinite(tau)) and np.all(tau >= lo) and np.all(tau <= up)
        if reachable(C, F, lo, up):
            checked += 1
            assert np.abs(miss).max() <= 1e-7 * (1 + np.abs(F).max())
    assert checked > 20
