"""Transmissions (docs/spec.md section 9, issue 30): the allocation on the motors, checked by routes that share no
code with allocator/transmission.py: the power balance, an independent convex program on the hand-built
motor problem, the joint-side traction box, ros2_control's published formulas, and today's results."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest
from scipy.linalg import block_diag

from allocator import AllocationInputError, Allocator, allocate, load_robot
from allocator.presets import preset

PHI = [0.1, 0.2, 0.3, 0.4]


def _robot(transmissions, **extra):
    d = preset("paper-4pcw")
    for w, t in zip(d["wheels"], transmissions):
        if t is not None:
            w["transmission"] = t
    d.update(extra)
    return load_robot(d)


def _gears(kind_matrices):
    """The block-diagonal G written by hand from per-wheel 2x2 lists."""
    return block_diag(*[np.array(g, dtype=float) for g in kind_matrices])


COUPLED = {"kind": "coupled", "coupling": 0.8, "rolling_ratio": 12.0, "steering_ratio": 15.0}
COUPLED_G = [[12.0, 12.0 * 0.8], [0.0, 15.0]]
DIFFERENTIAL = {"kind": "differential", "actuator_reduction": [10.0, 10.0], "joint_reduction": [1.0, 0.5]}
MOTOR = {"rolling_torque": 0.5, "steering_torque": 0.5}


def test_direct_and_identity_transmissions_give_todays_results_bit_for_bit():
    """A robot whose every G is I (kind direct, the identity matrix, geared 1:1) is today's robot: the same
    torques, objective and power, bit for bit, on every backend and criterion tried (a run against main's
    own code, before this change, gave the same 420 results: docs/model.md)."""
    plain = load_robot("paper-4pcw")
    direct = _robot([{"kind": "direct"}, {"matrix": [[1, 0], [0, 1]]}, {"kind": "geared"},
                     {"kind": "geared", "rolling_ratio": 1, "steering_ratio": 1}])
    assert direct.transmission is None
    rng = np.random.default_rng(3)
    for backend in ("osqp", "clarabel", "gpm", "newton"):
        for criterion in ("energy", "min_norm", "feasible_zone"):
            a, b = Allocator(plain, criterion, backend), Allocator(direct, criterion, backend)
            for _ in range(4):
                phi, F, qd = rng.uniform(-3, 3, 4), rng.normal(size=3) * [40, 40, 10], rng.normal(size=8) * 3
                ra, rb = a.step(phi, F, qd), b.step(phi, F, qd)
                assert np.array_equal(ra.torques, rb.torques)
                assert ra.objective == rb.objective or (np.isnan(ra.objective) and np.isnan(rb.objective))
                assert ra.power == rb.power
                assert rb.joint_torques is None and "joint_torques" not in rb.to_dict()


def test_kinds_give_the_documented_matrices():
    """Each kind's G against its formula written out here (docs/model.md, "Transmissions")."""
    robot = _robot([{"kind": "geared", "rolling_ratio": 20, "steering_ratio": -30}, COUPLED, DIFFERENTIAL,
                    {"matrix": [[2.0, 1.0], [-1.0, 3.0]]}])
    G = robot.transmission.gears
    assert np.array_equal(G[0], [[20, 0], [0, -30]])
    assert np.array_equal(G[1], COUPLED_G)
    assert np.array_equal(G[2], [[10 * 1.0, 10 * 0.5], [10 * 1.0, -10 * 0.5]])
    assert np.array_equal(G[3], [[2, 1], [-1, 3]])


def test_differential_follows_ros2_controls_published_formulas():
    """ros2_control's DifferentialTransmission (transmission_interface/differential_transmission.hpp):
    tau_j1 = n_j1 (n_a1 tau_a1 + n_a2 tau_a2), tau_j2 = n_j2 (n_a1 tau_a1 - n_a2 tau_a2) and
    qdot_a1 = n_a1 (n_j1 qdot_j1 + n_j2 qdot_j2), qdot_a2 = n_a2 (n_j1 qdot_j1 - n_j2 qdot_j2)."""
    a1, a2, j1, j2 = 8.0, -6.0, 1.5, 0.5
    t = {"kind": "differential", "actuator_reduction": [a1, a2], "joint_reduction": [j1, j2]}
    robot = _robot([t] * 4)
    rng = np.random.default_rng(0)
    tau_a, qd_j = rng.normal(size=8), rng.normal(size=8)
    tau_j = robot.transmission.joint_torques(tau_a)
    qd_a = robot.transmission.motor_velocity(qd_j)
    for i in range(4):
        ta1, ta2 = tau_a[2 * i:2 * i + 2]
        assert tau_j[2 * i] == pytest.approx(j1 * (a1 * ta1 + a2 * ta2))
        assert tau_j[2 * i + 1] == pytest.approx(j2 * (a1 * ta1 - a2 * ta2))
        qj1, qj2 = qd_j[2 * i:2 * i + 2]
        assert qd_a[2 * i] == pytest.approx(a1 * (j1 * qj1 + j2 * qj2))
        assert qd_a[2 * i + 1] == pytest.approx(a2 * (j1 * qj1 - j2 * qj2))


@pytest.mark.parametrize("backend", ["osqp", "clarabel", "gpm", "newton", "cvxpy"])
@pytest.mark.parametrize("transmission", [COUPLED, DIFFERENTIAL], ids=["coupled", "differential"])
def test_power_balance_on_the_motor_side(backend, transmission):
    """tau_m^T qdot_m = F^T xdot at random states (the motors' power is the platform's), with qdot_m = G qdot
    from the kinematics; and the joints' torques G^T tau_m carry the same power, tau^T qdot = F^T xdot."""
    robot = _robot([transmission] * 4, motor=MOTOR)
    G = _gears([robot.transmission.gears[i].tolist() for i in range(4)])
    rng = np.random.default_rng(11)
    alloc = Allocator(robot, "energy", backend)
    for _ in range(6):
        phi, twist = rng.uniform(-np.pi, np.pi, 4), rng.normal(size=3) * [0.5, 0.5, 0.8]
        F = rng.normal(size=3) * [15, 15, 4]
        r = alloc.step(phi, F, twist=twist)
        assert r.status == "optimal"
        qd = robot.joint_velocity(phi, twist)
        assert r.torques @ (G @ qd) == pytest.approx(F @ twist, rel=1e-6, abs=1e-6)
        assert r.joint_torques @ qd == pytest.approx(F @ twist, rel=1e-6, abs=1e-6)
        assert np.allclose(r.joint_torques, G.T @ r.torques)


def _hand_limits(robot_desc, G, qd):
    """The motors' limits of Eq. G4 computed here: the joints' traction bound t = N mu_c lever (Eq. 33 at
    mu_v = 0), the rated motor torque u, w_k = u_k min(1, min_j t_j / (|G^T| u)_j over the joints k drives)."""
    N = (52.0 + 4 * 5.0) * 9.81 / 4
    t = np.tile([N * 0.6 * 0.05, N * 0.5663 * 0.046], 4)
    u = np.tile([robot_desc["motor"]["rolling_torque"], robot_desc["motor"]["steering_torque"]], 4)
    A = np.abs(G.T)
    ratio = t / (A @ u)
    w = np.array([u[k] * min(1.0, min(ratio[j] for j in range(8) if A[j, k] > 0)) for k in range(8)])
    return -w, w, t


@pytest.mark.parametrize("transmission", [COUPLED, DIFFERENTIAL], ids=["coupled", "differential"])
def test_allocation_equals_an_independent_program_on_the_transformed_problem(transmission):
    """A coupled (differential) robot's energy-optimal motor torques equal those of a convex program written
    here with cvxpy on the hand-built motor problem: C_m = G C, qdot_m = G qdot, the motors' kappas and the
    limits of Eq. G4 (exact energy, delta = 0)."""
    d = preset("paper-4pcw")
    d["motor"] = MOTOR
    for w in d["wheels"]:
        w["transmission"] = transmission
    robot = load_robot(d)
    G = _gears([robot.transmission.gears[i].tolist() for i in range(4)])
    lo, up, _ = _hand_limits(d, G, None)
    ka, kb = np.tile([3.39, 2.98], 4), np.tile([2.31, 1.40], 4)
    rng = np.random.default_rng(5)
    for _ in range(4):
        phi, twist = rng.uniform(-np.pi, np.pi, 4), rng.normal(size=3) * 0.4
        F = rng.normal(size=3) * [10, 10, 3]
        C = robot.constraint_matrix(phi)
        Cm, qdm = G @ C, G @ (C @ twist)
        tau = cp.Variable(8)
        cost = cp.sum(cp.multiply(kb, cp.square(tau)) + cp.multiply(ka, cp.abs(tau))
                      + cp.pos(cp.multiply(qdm, tau)))
        prob = cp.Problem(cp.Minimize(cost), [Cm.T @ tau == F, tau >= lo, tau <= up])
        prob.solve(solver=cp.CLARABEL)
        assert prob.status == "optimal"
        r = allocate(robot, phi, F, twist=twist, backend="clarabel", delta=0.0)
        assert r.status == "optimal"
        assert np.allclose(r.lower, lo) and np.allclose(r.upper, up)
        assert r.objective == pytest.approx(prob.value, rel=1e-6, abs=1e-7)
        assert np.allclose(r.torques, tau.value, atol=2e-5)


@pytest.mark.parametrize("backend", ["osqp", "clarabel", "gpm", "daqp"])
def test_limits_never_exceeded_at_the_motors_nor_traction_at_the_joints(backend):
    """For wrenches within and far beyond reach: every motor torque within the motor limits computed here,
    and every joint torque G^T tau_m within the joint's traction bound (the ground's, Eq. 33)."""
    pytest.importorskip("daqp") if backend == "daqp" else None
    d = preset("paper-4pcw")
    d["motor"] = MOTOR
    for w in d["wheels"]:
        w["transmission"] = COUPLED
    robot = load_robot(d)
    G = _gears([COUPLED_G] * 4)
    lo, up, t = _hand_limits(d, G, None)
    alloc = Allocator(robot, "energy", backend)
    rng = np.random.default_rng(2)
    saturated = 0
    for k in range(30):
        F = rng.normal(size=3) * ([20, 20, 5] if k % 2 else [400, 400, 100])
        r = alloc.step(rng.uniform(-np.pi, np.pi, 4), F, rng.normal(size=8))
        saturated += r.status == "saturated"
        tol = 1e-9 * (1 + np.abs(up))
        assert np.all(r.torques >= lo - tol) and np.all(r.torques <= up + tol)
        assert np.all(np.abs(G.T @ r.torques) <= t * (1 + 1e-9))
    assert saturated >= 10  # the large wrenches were beyond reach


def test_torque_speed_curve_limits_depend_on_the_motor_speed():
    """Eq. M1 from the electrical data: tau_s = k_t V / R, w_0 = V / k_e; the upper limit of a motor turning
    forward at w is tau_s (1 - w / w_0), the lower -tau_s (1 + w / w_0), each within the rated torque; the
    motor speed is G qdot; kappa_b = 'motor' is R / k_t^2."""
    V, kt, ke, R = 24.0, 0.05, 0.05, 1.2  # tau_s = 1.0 N m, w_0 = 480 rad/s
    d = preset("paper-4pcw")
    d["motor"] = {"rolling_torque": 0.8, "steering_torque": 0.8,
                  "rolling_curve": {"voltage": V, "torque_constant": kt, "back_emf_constant": ke, "resistance": R}}
    d["energy"] = {"rolling_kappa_b": "motor"}
    for w in d["wheels"]:
        w["transmission"] = {"kind": "geared", "rolling_ratio": 5.0, "steering_ratio": 5.0}
    robot = load_robot(d)
    assert robot.kappa_b[0] == pytest.approx(R / kt**2) and robot.kappa_b[1] == pytest.approx(1.40)
    qd = np.zeros(8)
    qd[0], qd[2] = 48.0, -72.0  # joint rates; motor speeds 240 and -360 rad/s
    lo, up = robot.torque_limits(qd)
    ts, w0 = kt * V / R, V / ke
    assert up[0] == pytest.approx(ts * (1 - 240 / w0)) and lo[0] == pytest.approx(-0.8)  # rated wins below
    assert up[2] == pytest.approx(0.8) and lo[2] == pytest.approx(-ts * (1 - 360 / w0))
    # the traction bounds 5.3 / 5 and 4.6 / 5 N m are above: the steering motors (no curve) keep their rated 0.8
    assert up[1] == pytest.approx(0.8)
    r = allocate(robot, PHI, [200.0, 0.0, 0.0], qd, backend="clarabel")
    assert np.all(r.torques <= up + 1e-9) and np.all(r.torques >= lo - 1e-9)
    # beyond the no-load speed the motor gives no driving torque (coasting), never a limit that excludes 0
    qd[0] = 120.0  # 600 rad/s > w_0
    lo, up = robot.torque_limits(qd)
    assert up[0] == 0.0 and lo[0] == pytest.approx(-0.8)


def test_stall_torque_form_and_its_copper_loss():
    """{stall_torque, no_load_speed}: Eq. M1 directly; kappa_b = w_0 / tau_s (R / (k_t k_e))."""
    d = preset("paper-4pcw")
    d["motor"] = {"rolling_torque": 6.0, "steering_torque": 8.0,
                  "steering_curve": {"stall_torque": 5.0, "no_load_speed": 10.0}}
    d["energy"] = {"steering_kappa_b": "motor"}
    robot = load_robot(d)
    assert robot.transmission is None and robot.kappa_b[1] == pytest.approx(10.0 / 5.0)
    qd = np.zeros(8)
    qd[1] = 4.0
    lo, up = robot.torque_limits(qd)
    assert up[1] == pytest.approx(5.0 * (1 - 0.4)) and lo[1] == pytest.approx(-4.6, rel=1e-4)  # traction 4.6
    assert robot.to_description()["motor"]["steering_curve"] == {"stall_torque": 5.0, "no_load_speed": 10.0}


@pytest.mark.parametrize("transmission, field", [
    ({"matrix": [[1.0, 2.0], [2.0, 4.0]]}, "wheels[1].transmission.matrix"),
    ({"kind": "geared", "rolling_ratio": 0.0}, "wheels[1].transmission.rolling_ratio"),
    ({"kind": "coupled"}, "wheels[1].transmission.coupling"),
    ({"kind": "spur"}, "wheels[1].transmission.kind"),
    ({"kind": "geared", "ratio": 3}, "wheels[1].transmission.ratio"),
    ({"kind": "differential", "actuator_reduction": [1.0]}, "wheels[1].transmission.actuator_reduction"),
    ({"matrix": [[1.0, float("nan")], [0.0, 1.0]]}, "wheels[1].transmission.matrix[0][1]"),
    ({"matrix": [[1.0, 0.0]]}, "wheels[1].transmission.matrix"),
    ("geared", "wheels[1].transmission"),
])
def test_bad_transmissions_name_the_field(transmission, field):
    with pytest.raises(AllocationInputError) as e:
        _robot([None, transmission, None, None])
    assert e.value.field == field


@pytest.mark.parametrize("motor, energy, field", [
    ({"rolling_curve": {"stall_torque": 1.0}}, None, "motor.rolling_curve.no_load_speed"),
    ({"rolling_curve": {"stall_torque": 1.0, "voltage": 2.0}}, None, "motor.rolling_curve"),
    ({"rolling_curve": {"stall_torque": -1.0, "no_load_speed": 3.0}}, None, "motor.rolling_curve.stall_torque"),
    ({"rolling_curve": {"stall": 1.0}}, None, "motor.rolling_curve.stall"),
    ({}, {"rolling_kappa_b": "motor"}, "energy.rolling_kappa_b"),
])
def test_bad_motor_curves_name_the_field(motor, energy, field):
    d = preset("paper-4pcw")
    d["motor"] = motor
    if energy:
        d["energy"] = energy
    with pytest.raises(AllocationInputError) as e:
        load_robot(d)
    assert e.value.field == field


def test_circle_traction_needs_a_diagonal_transmission_and_works_with_gears():
    """Friction circles stay circles in the motor torques only for a diagonal G: a coupled wheel is refused
    naming it; with gears the contact force of each wheel stays in its circle (tau = G^T tau_m)."""
    traction = {"model": "circle", "mu": 0.5}
    with pytest.raises(AllocationInputError) as e:
        _robot([None, None, COUPLED, None], traction=traction)
    assert e.value.field == "wheels[2].transmission"
    robot = _robot([{"kind": "geared", "rolling_ratio": 10.0, "steering_ratio": -12.0}] * 4, traction=traction,
                   motor=MOTOR)
    r = allocate(robot, PHI, [600.0, 200.0, 20.0], backend="clarabel")
    tau = r.joint_torques
    f = np.hypot(tau[0::2] / 0.05, tau[1::2] / 0.046)
    assert np.all(f <= 0.5 * r.normal_forces * (1 + 1e-6))
    assert r.status == "saturated" and np.allclose(tau, np.tile([10.0, -12.0], 4) * r.torques)
    for backend in ("osqp", "gpm"):  # the polygons (QP backends) and the interior method on the same circles
        r = allocate(robot, PHI, [300.0, 100.0, 20.0], backend=backend)
        f = np.hypot(r.joint_torques[0::2] / 0.05, r.joint_torques[1::2] / 0.046)
        assert r.status == "optimal" and np.all(f <= 0.5 * r.normal_forces * (1 + 1e-6)), backend
        assert np.max(f / (0.5 * r.normal_forces)) > 0.99  # a circle binds: the test reaches the traction


def test_failed_joints_and_saturation_flags_are_the_motors():
    """failed_joints names motors (a failed motor gives no torque; the joints it drives may still carry
    torque through the other motor), and joint_saturation flags the motors' limits."""
    robot = _robot([COUPLED] * 4, motor=MOTOR)
    r = allocate(robot, PHI, [20.0, -5.0, 2.0], failed_joints=[1], backend="clarabel")
    assert r.torques[1] == 0.0 and r.joint_torques[1] == pytest.approx(12.0 * 0.8 * r.torques[0])
    big = allocate(robot, PHI, [500.0, 0.0, 0.0], backend="clarabel")
    flags = big.joint_saturation
    assert np.array_equal(flags != 0, (np.isclose(big.torques, big.lower) | np.isclose(big.torques, big.upper)))


@pytest.mark.parametrize("backend", ["dual", "osqp"])
def test_step_batch_on_the_motors_equals_step(backend):
    """Allocator.step_batch (the dual backend's compiled loop, or each state's step) on a coupled robot: the
    same motor torques as `step` state by state, and residuals of the motors' statics C_m^T tau_m = F."""
    from allocator import installed_backends
    if backend not in installed_backends():
        pytest.skip(f"{backend} not installed")
    robot = _robot([COUPLED] * 4, motor=MOTOR)
    rng = np.random.default_rng(9)
    N = 12
    phi = rng.uniform(-np.pi, np.pi, (N, 4))
    F = rng.normal(size=(N, 3)) * [10, 10, 3]
    twist = rng.normal(size=(N, 3)) * 0.4
    alloc = Allocator(robot, "energy", backend)
    batch = alloc.step_batch(phi, F, twist=twist)
    G = _gears([COUPLED_G] * 4)
    for k in range(N):
        one = Allocator(robot, "energy", backend).step(phi[k], F[k], twist=twist[k])
        assert batch.status[k] == one.status
        np.testing.assert_allclose(batch.torques[k], one.torques, atol=1e-7)
        assert batch.wrench_residual[k] == pytest.approx(
            np.abs((G @ robot.constraint_matrix(phi[k])).T @ batch.torques[k] - F[k]).max(), abs=1e-12)


@pytest.mark.parametrize("backend", ["dual", "osqp"])
def test_step_batch_reports_the_joint_torques_as_step_does(backend):
    """BatchResult.joint_torques on a robot with coupled and direct wheels: each row equals `step`'s
    joint_torques, meets the joints' own statics C^T tau = F (Eq. 4's C, no G) and carries the motors' power
    (tau_joint . qd_joint = tau_m . qd_m through the hand-built G); without a transmission it is None."""
    from allocator import installed_backends
    if backend not in installed_backends():
        pytest.skip(f"{backend} not installed")
    robot = _robot([COUPLED, COUPLED, None, COUPLED], motor=MOTOR)
    G = _gears([COUPLED_G, COUPLED_G, np.eye(2), COUPLED_G])
    rng = np.random.default_rng(31)
    N = 10
    phi = rng.uniform(-np.pi, np.pi, (N, 4))
    F = rng.normal(size=(N, 3)) * [10, 10, 3]
    F[3] *= 100  # beyond reach: saturated, through the step path
    qd = rng.normal(size=(N, 8))
    batch = Allocator(robot, "energy", backend).step_batch(phi, F, qd)
    assert batch.joint_torques is not None and batch.joint_torques.shape == (N, 8)
    assert "saturated" in set(batch.status)
    for k in range(N):
        one = Allocator(robot, "energy", backend).step(phi[k], F[k], qd[k])
        np.testing.assert_allclose(batch.joint_torques[k], one.joint_torques, atol=1e-7)
        C = robot.constraint_matrix(phi[k])
        miss = np.zeros(3) if batch.status[k] == "optimal" else batch.unallocated_wrench[k]
        np.testing.assert_allclose(C.T @ batch.joint_torques[k], F[k] - miss, atol=1e-6)
        assert batch.joint_torques[k] @ qd[k] == pytest.approx(batch.torques[k] @ (G @ qd[k]), rel=1e-12, abs=1e-12)
    plain = Allocator("paper-4pcw", "energy", backend).step_batch(phi, F / 10, qd)
    assert plain.joint_torques is None
