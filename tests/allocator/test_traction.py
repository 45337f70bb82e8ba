"""Circle traction's model layer (issue 15): load transfer, the least-norm split, lift-off, the polygon."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from allocator import AllocationInputError, allocate, load_robot
from allocator.presets import preset
from allocator.robot import GRAVITY, static_normal_forces
from allocator.traction import (
    balance_matrix,
    com_acceleration,
    load_balance_rhs,
    polygon_normals,
)
from tests.robotgen import random_description


def circle(desc: dict, mu: float = 0.6, h: float = 0.0) -> dict:
    d = copy.deepcopy(desc)
    d["traction"] = dict(d.get("traction") or {}, model="circle", mu=mu)
    d["platform"] = dict(d["platform"], com_height=h)
    return d


def balance(robot, N, a):
    """(sum N - M g, sum x N - M (g c_x - h a_x), sum y N - M (g c_y - h a_y))."""
    M, (cx, cy), h = robot.total_mass, robot.total_com, robot.com_height
    return np.array([N.sum() - M * GRAVITY, robot.x @ N - M * (GRAVITY * cx - h * a[0]),
                     robot.y @ N - M * (GRAVITY * cy - h * a[1])])


def test_box_is_the_default_and_described():
    r = load_robot("paper-4pcw")
    assert r.traction_model == "box"
    d = r.to_description()
    assert d["traction"]["model"] == "box" and d["platform"]["com_height"] == 0.0
    assert load_robot(d).traction_model == "box"


@pytest.mark.parametrize("seed", range(8))
def test_no_height_no_acceleration_gives_the_static_forces(seed):
    rng = np.random.default_rng(seed)
    desc = random_description(rng)
    try:
        r = load_robot(circle(desc, h=0.0))
    except AllocationInputError:
        pytest.skip("random robot not loadable")
    static = static_normal_forces(r.x, r.y, r.total_mass, r.total_com)
    if static.min() <= 0:  # today's split clips a negative load (no redistribution): not a balance
        pytest.skip("a wheel carries no load at rest")
    N, lifted = r.normal_forces()
    np.testing.assert_allclose(N, static, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(N, r.normal_force, rtol=1e-12, atol=1e-9)
    assert lifted == ()
    # com_height = 0: any acceleration leaves the load where it is
    N2, _ = r.normal_forces([3.0, -2.0, 1.0])
    np.testing.assert_allclose(N2, static, rtol=1e-12, atol=1e-9)


def test_hand_derived_three_wheels():
    # wheels at (0.4, 0), (-0.2, +-0.3); M = 30 kg at the origin, h = 0.5 m, a = (2, 0):
    # sum N = M g; 0.4 N1 - 0.2 (N2 + N3) = -M h a_x = -30; 0.3 (N2 - N3) = 0
    # => N2 = N3 = n, N1 = n - 75, 3 n - 75 = M g
    desc = {"wheels": [{"x": 0.4, "y": 0.0, "radius": 0.05, "offset": 0.02},
                       {"x": -0.2, "y": 0.3, "radius": 0.05, "offset": 0.02},
                       {"x": -0.2, "y": -0.3, "radius": 0.05, "offset": 0.02}],
            "platform": {"mass": 30.0}}
    r = load_robot(circle(desc, h=0.5))
    N, lifted = r.normal_forces([2.0, 0.0, 0.0])
    n = (30 * GRAVITY + 75) / 3
    np.testing.assert_allclose(N, [n - 75, n, n], rtol=1e-12)
    assert lifted == ()
    np.testing.assert_allclose(balance(r, N, [2.0, 0.0]), 0, atol=1e-9)
    # without an acceleration: the wrench's force over the total mass (60 N / 30 kg = 2 m/s^2)
    Nw, _ = r.normal_forces(None, wrench=[60.0, 0.0, 5.0])
    np.testing.assert_allclose(Nw, N, rtol=1e-12)


@pytest.mark.parametrize("seed", range(6))
def test_more_wheels_balance_and_least_norm(seed):
    rng = np.random.default_rng(100 + seed)
    desc = random_description(rng, n=int(rng.integers(4, 7)))
    try:
        r = load_robot(circle(desc, h=float(rng.uniform(0.0, 0.2))))
    except AllocationInputError:
        pytest.skip("random robot not loadable")
    if r.normal_force.min() <= 0:
        pytest.skip("a wheel carries no load at rest (the mass centre on the support's edge)")
    a = rng.normal(size=3) * 0.3
    N, lifted = r.normal_forces(a)
    ac = com_acceleration(a, r.total_com)
    np.testing.assert_allclose(balance(r, N, ac), 0, atol=1e-8 * r.total_mass * GRAVITY)
    assert np.all(N >= 0)
    if not lifted:  # the least-norm split: N in the row space of A = [1; x; y] (identical springs)
        A = balance_matrix(r.x, r.y)
        lam = np.linalg.lstsq(A.T, N, rcond=None)[0]
        np.testing.assert_allclose(A.T @ lam, N, atol=1e-9 * N.max())


def test_lift_off_when_the_acceleration_tips_a_wheel():
    # 4 wheels on a 0.6 x 0.4 rectangle, a high mass centre, a hard diagonal acceleration: the front-left
    # wheel unloads first; the others carry M g and balance the moments; its torques are 0
    r = load_robot(circle(preset("paper-4pcw"), mu=0.8, h=0.6))
    a = np.array([-3.0, -2.0, 0.0])
    N, lifted = r.normal_forces(a)
    A = balance_matrix(r.x, r.y)
    linear = np.linalg.pinv(A) @ load_balance_rhs(r.total_mass, r.total_com, r.com_height, a[:2])
    assert linear.min() < 0  # the linear split would pull on the floor
    assert len(lifted) == 1 and N[lifted[0]] == 0.0 and linear[lifted[0]] < 0
    np.testing.assert_allclose(balance(r, N, a[:2]), 0, atol=1e-8 * r.total_mass * GRAVITY)
    assert np.all(N >= 0)
    res = allocate(r, [0.0] * 4, [5.0, 3.0, 0.5], backend="clarabel", acceleration=a)
    assert list(res.lifted_wheels) == list(lifted)
    w = lifted[0]
    assert res.torques[2 * w] == 0.0 and res.torques[2 * w + 1] == 0.0
    np.testing.assert_allclose(res.normal_forces, N)


@pytest.mark.parametrize("h", [0.3, 0.6])
def test_tipping_is_decided_as_a_linear_program_decides_it(h):
    # regression: the dual Newton iteration of the load split stopped on an Armijo test at the rounding floor
    # of the dual (its value ~ M g times the multipliers) with the residual A N - b a hair above its tolerance,
    # and after max_iterations steps without progress called a balanced robot tipped (12 of 400 of these
    # accelerations at h = 0.3, e.g. (5, 5, 0), on an AMD EPYC host). Independent truth: scipy's LP for
    # "some N >= 0 with A N = b", and the balance of the N returned.
    from scipy.optimize import linprog

    from allocator.traction import TippingError

    r = load_robot(circle(preset("paper-4pcw"), h=h))
    A = balance_matrix(r.x, r.y)

    def balanced(a):  # some N >= 0 with A N = b
        b = load_balance_rhs(r.total_mass, r.total_com, r.com_height, com_acceleration(a, r.total_com))
        return linprog(np.zeros(r.n), A_eq=A, b_eq=b, bounds=[(0, None)] * r.n, method="highs").status == 0

    rng = np.random.default_rng(1)
    wrong, tipped = [], 0
    for _ in range(300):
        a = np.append(rng.uniform(-10, 10, 2), rng.uniform(-2, 2))
        try:
            N, _ = r.normal_forces(a)
        except TippingError:
            tipped += 1
            if balanced(1.02 * a):  # balanced even 2 % harder: not at the verge of tipping
                wrong.append(tuple(a))
            continue
        assert balanced(0.98 * a)  # a robot we call balanced is (up to the verge)
        assert np.all(N >= 0)
        np.testing.assert_allclose(balance(r, N, com_acceleration(a, r.total_com)), 0,
                                   atol=1e-8 * r.total_mass * GRAVITY)
    assert not wrong, f"called tipped, but an LP balances them: {wrong[:5]}"
    assert tipped >= 5  # the sweep reaches beyond the verge too


def test_tipping_over_is_an_input_error():
    r = load_robot(circle(preset("paper-4pcw"), h=0.6))
    with pytest.raises(AllocationInputError) as e:
        allocate(r, [0.0] * 4, [1.0, 0.0, 0.0], backend="clarabel", acceleration=[-30.0, 0.0, 0.0])
    assert e.value.field == "acceleration"
    # a wrench's acceleration is capped at mu g (the floor gives no more) and, if that tips the robot, at the
    # verge of tipping: the result saturates, it is not an error
    res = allocate(r, [0.0] * 4, [r.total_mass * 30.0, 0.0, 0.0], backend="clarabel")
    assert res.status == "saturated"
    high = load_robot(circle(preset("paper-4pcw"), mu=0.9, h=2.0))
    res = allocate(high, [0.0] * 4, [high.total_mass * 30.0, 0.0, 0.0], backend="clarabel")
    assert res.status == "saturated"
    assert np.all(res.normal_forces[[0, 3]] <= 1e-6 * high.total_mass * GRAVITY)  # the front wheels unloaded


def test_description_errors_name_the_field():
    d = circle(preset("paper-4pcw"))
    del d["traction"]["mu"]
    with pytest.raises(AllocationInputError) as e:
        load_robot(d)
    assert e.value.field == "traction.mu"
    d = circle(preset("paper-4pcw"))
    d["traction"]["model"] = "ellipse"
    with pytest.raises(AllocationInputError) as e:
        load_robot(d)
    assert e.value.field == "traction.model"
    d = circle(preset("paper-4pcw"), h=-1.0)
    with pytest.raises(AllocationInputError) as e:
        load_robot(d)
    assert e.value.field == "platform.com_height"


@pytest.mark.parametrize("k", [3, 4, 7, 16, 64])
def test_polygon_is_inscribed(k):
    normals, apothem = polygon_normals(k)
    assert apothem == pytest.approx(np.cos(np.pi / k))
    # vertices on the unit circle satisfy every facet (with equality on two)
    ang = 2 * np.pi * np.arange(k) / k
    V = np.column_stack([np.cos(ang), np.sin(ang)])
    assert np.all(V @ normals.T <= apothem + 1e-12)
    # every point of the polygon is inside the circle: its extreme points are the vertices
    rng = np.random.default_rng(k)
    w = rng.dirichlet(np.ones(k), size=200)
    P = w @ V
    assert np.all(np.linalg.norm(P, axis=1) <= 1 + 1e-12)
    # and the polygon holds the circle of radius cos(pi/k)
    th = rng.uniform(0, 2 * np.pi, 500)
    Q = apothem * np.column_stack([np.cos(th), np.sin(th)])
    assert np.all(Q @ normals.T <= apothem + 1e-12)
