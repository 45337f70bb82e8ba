"""The load split at the contact points (issue 25 item 4, allocator.loads): a rigid robot's normal forces from
its tyres' contact points p_i - b_i e_i(phi_i) and its bodies' masses where they are, against hand-built
balances; the paper's model keeps its static N per wheel."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from allocator import Allocator, build_problem, load_robot
from allocator.errors import AllocationInputError
from allocator.presets import preset
from allocator.robot import build_robot

G = 9.81


def weights_and_points(desc: dict, phi: np.ndarray) -> list[tuple[float, np.ndarray]]:
    """Every body's weight (N) and where it acts, worked out from the description by hand."""
    out = [(desc["platform"]["mass"] * G, np.array(desc["platform"].get("com", [0.0, 0.0]), dtype=float))]
    for w, a in zip(desc["wheels"], phi):
        p, e, n = np.array([w["x"], w["y"]]), np.array([np.cos(a), np.sin(a)]), np.array([-np.sin(a), np.cos(a)])
        along, across = w["bodies"]["caster"]["com"]
        out.append((w["bodies"]["caster"]["mass"] * G, p + along * e + across * n))
        out.append((w["bodies"]["wheel"]["mass"] * G, p - w["offset"] * e))
    return out


def contacts(desc: dict, phi: np.ndarray) -> np.ndarray:
    return np.array([[w["x"] - w["offset"] * np.cos(a), w["y"] - w["offset"] * np.sin(a)]
                     for w, a in zip(desc["wheels"], phi)])


def three_wheeler() -> dict:
    bodies = {"caster": {"mass": 2.0, "com": [-0.01, 0.004], "yaw_inertia": 0.003}, "wheel": {"mass": 1.2},
              "rotor": {}}
    wheels = [{"x": 0.3, "y": 0.0, "radius": 0.06, "offset": 0.05},
              {"x": -0.2, "y": 0.25, "radius": 0.06, "offset": 0.04},
              {"x": -0.2, "y": -0.25, "radius": 0.06, "offset": 0.06}]
    return {"wheels": [{**w, "bodies": copy.deepcopy(bodies)} for w in wheels],
            "platform": {"mass": 30.0, "com": [0.02, -0.01], "inertia": 1.5}}


def test_three_wheels_balance_the_bodies_weights_at_the_contact_points():
    """Statically determinate: N solves the force and the two moment balances about the contact points."""
    desc = three_wheeler()
    robot = build_robot(desc)
    for phi in (np.zeros(3), np.array([0.7, -2.0, 3.0]), np.array([np.pi, np.pi / 2, -np.pi / 2])):
        c = contacts(desc, phi)
        loads = weights_and_points(desc, phi)
        W = sum(wt for wt, _ in loads)
        moment = sum(wt * pt for wt, pt in loads)
        N = np.linalg.solve(np.vstack([np.ones(3), c[:, 0], c[:, 1]]), np.concatenate([[W], moment]))
        np.testing.assert_allclose(robot.static_normal_forces(phi), N, rtol=1e-12)
        np.testing.assert_allclose(robot.normal_forces(steering=phi)[0], N, rtol=1e-12)


def rigid_4pcw(com=(0.0, 0.0)) -> dict:
    d = preset("paper-4pcw-rigid")
    d["platform"]["com"] = list(com)
    return d


def test_four_wheels_least_norm_split_is_springs_under_a_rigid_plate():
    """More than three wheels: the balance plus N affine in the contact point's coordinates (identical
    springs under a rigid platform, N_i = k (z + a x_i + b y_i)), the least-norm choice."""
    desc = rigid_4pcw((0.03, -0.02))
    robot = build_robot(desc)
    rng = np.random.default_rng(4)
    for _ in range(10):
        phi = rng.uniform(-np.pi, np.pi, 4)
        N = robot.static_normal_forces(phi)
        c = contacts(desc, phi)
        loads = weights_and_points(desc, phi)
        assert N.sum() == pytest.approx(sum(wt for wt, _ in loads), rel=1e-12)
        np.testing.assert_allclose(N @ c, sum(wt * pt for wt, pt in loads), rtol=1e-12, atol=1e-9)
        design = np.column_stack([np.ones(4), c])
        coef, *_ = np.linalg.lstsq(design, N, rcond=None)
        np.testing.assert_allclose(design @ coef, N, rtol=1e-10)


def test_rigid_loads_follow_the_steering_paper_loads_do_not():
    """The regression of the issue: N used to sit at the steering axes whatever the steering. Casters trailing
    backwards (phi = 0) load the front wheels; turned round (phi = pi) the rear ones."""
    robot = load_robot("paper-4pcw-rigid")
    back, round_ = robot.static_normal_forces(np.zeros(4)), robot.static_normal_forces(np.full(4, np.pi))
    front, rear = [0, 3], [1, 2]  # counter-clockwise from front-left
    assert back[front].min() > back[rear].max() + 30.0
    np.testing.assert_allclose(round_[rear], back[front], rtol=1e-12)
    paper = load_robot("paper-4pcw")
    np.testing.assert_array_equal(paper.normal_forces(steering=np.zeros(4))[0],
                                  paper.normal_forces(steering=np.full(4, np.pi))[0])
    assert paper.normal_force == pytest.approx([72 * G / 4] * 4)


def test_box_limits_of_a_rigid_robot_are_eq33_at_this_steering():
    robot = load_robot("paper-4pcw-rigid")
    phi = np.array([0.3, 2.0, -1.0, 3.0])
    p = build_problem(robot, phi, [10.0, 0.0, 0.0])
    N = robot.static_normal_forces(phi)
    np.testing.assert_allclose(p.upper[0::2], np.minimum(6.0, 0.6 * N * 0.05), rtol=1e-12)
    np.testing.assert_allclose(p.upper[1::2], np.minimum(8.0, 0.5663 * N * 0.046), rtol=1e-12)
    np.testing.assert_allclose(p.lower, -p.upper)
    # and an Allocator's step uses them
    r = Allocator(robot, "energy", "clarabel").step(phi, [150.0, 0.0, 0.0])
    assert np.all(np.abs(r.torques) <= p.upper * (1 + 1e-9))


def test_paper_robot_limits_do_not_move():
    robot = load_robot("paper-4pcw")
    a = build_problem(robot, np.zeros(4), [1.0, 0.0, 0.0])
    b = build_problem(robot, np.full(4, 2.0), [1.0, 0.0, 0.0])
    np.testing.assert_array_equal(a.upper, b.upper)
    assert a.upper[0] == pytest.approx(5.2974) and a.upper[1] == pytest.approx(4.59987, abs=1e-5)


def test_a_wheel_lifts_off_where_its_contact_point_moves_in():
    """Mass centre toward the rear left: at zero steering (tyres behind their axes) every wheel carries load;
    turned round (tyres ahead) the support moves forward and the front-right wheel lifts (the least-norm
    N >= 0); its joints get no traction, and the other three still balance the weight."""
    desc = rigid_4pcw((-0.16, 0.16))
    robot = build_robot(desc)
    assert robot.static_normal_forces(np.zeros(4)).min() > 40.0
    phi = np.full(4, np.pi)
    N = robot.static_normal_forces(phi)
    assert N[3] == 0.0 and N[:3].min() > 100.0
    p = build_problem(robot, phi, [5.0, 0.0, 0.0])
    assert p.upper[6] == p.upper[7] == 0.0
    c = contacts(desc, phi)
    loads = weights_and_points(desc, phi)
    assert N.sum() == pytest.approx(sum(wt for wt, _ in loads), rel=1e-12)
    np.testing.assert_allclose(N @ c, sum(wt * pt for wt, pt in loads), rtol=1e-9, atol=1e-8)
    # the old split (supports at the axes) kept all four wheels on the floor
    assert load_robot({**desc, "dynamics": "paper"}).normal_force.min() > 0


def test_circle_traction_loads_of_a_rigid_robot_at_this_steering():
    """Circle traction with load transfer uses the same contact points: at rest it is the static split, and
    accelerating forward moves load to the rear by M a h over the contact points' wheelbase."""
    desc = rigid_4pcw()
    desc["traction"] = {"model": "circle", "mu": 0.6}
    desc["platform"]["com_height"] = 0.3
    robot = build_robot(desc)
    phi = np.array([0.5, -0.5, 2.5, -2.5])
    r = Allocator(robot, "energy", "clarabel").step(phi, [0.0, 0.0, 0.0], acceleration=[0.0, 0.0, 0.0])
    np.testing.assert_allclose(r.normal_forces, robot.static_normal_forces(phi), rtol=1e-12)
    N, _ = robot.normal_forces([2.0, 0.0, 0.0], steering=phi)
    c = contacts(desc, phi)
    loads = weights_and_points(desc, phi)
    M = sum(wt for wt, _ in loads) / G
    # moment about the y axis: sum x_i N_i = sum x_b W_b - M a h
    assert N @ c[:, 0] == pytest.approx(sum(wt * pt[0] for wt, pt in loads) - M * 2.0 * 0.3, rel=1e-12)


def test_tipping_at_a_steering_names_it():
    """Mass centre far back: held at zero steering (the rear tyres trail behind the rear axes), tipping with
    the casters turned round (every tyre ahead of its axis): an error naming the steering, not a limit."""
    desc = rigid_4pcw((-0.32, 0.0))
    robot = build_robot(desc)
    assert robot.static_normal_forces(np.zeros(4)).min() >= 0
    with pytest.raises(AllocationInputError) as e:
        build_problem(robot, np.full(4, np.pi), [1.0, 0.0, 0.0])
    assert e.value.field == "steering" and "tips" in str(e.value)
    with pytest.raises(AllocationInputError) as e:
        build_robot(rigid_4pcw((0.32, 0.0)))  # at zero steering already: the front tyres are behind the axes
    assert e.value.field.startswith("wheels[")


def test_step_batch_of_a_rigid_robot_uses_each_states_limits():
    """The batch path must not take a rigid robot's zero-steering limits for every state (its loads, and so its
    Eq. 33 box, move with the steering): each state's answer is the one `step` gives it."""
    from allocator.backends import installed_backends

    robot = load_robot("paper-4pcw-rigid")
    rng = np.random.default_rng(9)
    # casters turned round (tyres ahead of their axes: the rear wheels carry the load, the front ones' Eq. 33
    # limit is 4.4 N m instead of zero steering's 6) and a wrench that needs more than 4.4 N m per wheel
    phi = np.pi + rng.uniform(-0.05, 0.05, (6, 4))
    F = np.column_stack([rng.uniform(-390, -370, 6), rng.uniform(-5, 5, 6), rng.uniform(-1, 1, 6)])
    for backend in [b for b in ("dual", "clarabel") if b in installed_backends()]:
        a = Allocator(robot, "energy", backend)
        batch = a.step_batch(phi, F)
        for k in range(6):
            one = Allocator(robot, "energy", backend).step(phi[k], F[k])
            np.testing.assert_allclose(batch.torques[k], one.torques, atol=1e-6)
            upper = build_problem(robot, phi[k], F[k]).upper
            assert np.all(np.abs(batch.torques[k]) <= upper * (1 + 1e-9))


def test_load_split_is_the_pseudo_inverse():
    """The per-step split (Cholesky of A A^T) against numpy's pseudo-inverse and rank, for contact points in
    general position and on a line (two wheels: the pseudo-inverse path)."""
    from allocator.loads import load_split

    rng = np.random.default_rng(2)
    for n in (3, 4, 7):
        A = np.vstack([np.ones(n), rng.normal(size=(2, n))])
        split, full = load_split(A)
        ref = np.linalg.pinv(A)  # both are exact to rounding times the conditioning of A A^T
        np.testing.assert_allclose(split, ref, atol=1e-14 * np.linalg.cond(A @ A.T) * np.abs(ref).max())
        assert full
    line = np.vstack([np.ones(2), [0.3, -0.3], [0.1, -0.1]])
    split, full = load_split(line)
    np.testing.assert_allclose(split, np.linalg.pinv(line), rtol=1e-12)
    assert not full
