"""Robot descriptions: validation with field names, presets, limits (Eq. 33), property tests."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from allocator import RobotDescriptionError, load_robot
from allocator.presets import preset
from allocator.robot import traction_limits

BASE = {"wheels": [{"x": 0.3, "y": 0.0, "radius": 0.05, "offset": 0.04},
                   {"x": -0.3, "y": 0.1, "radius": 0.05, "offset": 0.04},
                   {"x": -0.3, "y": -0.1, "radius": 0.05, "offset": 0.04}],
        "platform": {"mass": 30.0}}


def test_paper_preset_limits_match_the_paper(paper_robot):
    lower, upper = paper_robot.torque_limits()
    np.testing.assert_allclose(upper[0::2], 5.3, atol=0.005)  # rolling
    np.testing.assert_allclose(upper[1::2], 4.6, atol=0.005)  # steering
    np.testing.assert_allclose(lower, -upper)
    assert paper_robot.total_mass == pytest.approx(72.0)
    np.testing.assert_allclose(paper_robot.normal_force, 72.0 * 9.81 / 4)


def test_traction_limits_follow_eq33():
    lower, upper = traction_limits(np.array([6.0, 8.0]), np.array([100.0, 100.0]), np.array([0.5, 0.5]), 0.1,
                                   np.array([0.05, 0.04]), np.array([20.0, 0.0]))
    # rolling: contact speed 0.05 * 20 = 1 m/s, 100 N * (0.5 + 0.1 * 1) * 0.05 = 3.0 N m < 6;
    # steering: 100 * 0.5 * 0.04 = 2 < 8
    np.testing.assert_allclose(upper, [3.0, 2.0])
    np.testing.assert_allclose(lower, [-3.0, -2.0])
    _, upper = traction_limits(np.array([1.0]), np.array([1000.0]), np.array([1.0]), 0.0, np.array([0.05]),
                               np.array([0.0]))
    assert upper[0] == 1.0  # the motor is the tighter limit


def test_normal_forces_balance_weight_and_moments():
    d = copy.deepcopy(BASE)
    d["platform"]["com"] = [0.05, 0.02]
    robot = load_robot(d)
    N = robot.normal_force
    assert N.sum() == pytest.approx(robot.total_mass * 9.81)
    cx, cy = robot.total_com
    assert N @ robot.x == pytest.approx(robot.total_mass * 9.81 * cx)
    assert N @ robot.y == pytest.approx(robot.total_mass * 9.81 * cy)


@pytest.mark.parametrize("path,value,field", [
    (("wheels", 0, "offset"), 0.0, "wheels[0].offset"),
    (("wheels", 1, "offset"), -0.1, "wheels[1].offset"),
    (("wheels", 2, "radius"), 0.0, "wheels[2].radius"),
    (("wheels", 0, "x"), float("nan"), "wheels[0].x"),
    (("wheels", 1, "mass"), -1.0, "wheels[1].mass"),
    (("wheels", 0, "radius"), "big", "wheels[0].radius"),
    (("platform", "mass"), 0.0, "platform.mass"),
    (("platform", "inertia"), float("inf"), "platform.inertia"),
    (("platform", "com"), [0.0], "platform.com"),
])
def test_invalid_fields_are_named(path, value, field):
    d = copy.deepcopy(BASE)
    target = d
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    with pytest.raises(RobotDescriptionError) as exc:
        load_robot(d)
    assert exc.value.field == field
    assert field in str(exc.value)


def test_structural_errors():
    with pytest.raises(RobotDescriptionError, match="at least 2"):
        load_robot({"wheels": BASE["wheels"][:1], "platform": {"mass": 1.0}})
    d = copy.deepcopy(BASE)
    d["wheels"][2]["x"], d["wheels"][2]["y"] = d["wheels"][0]["x"], d["wheels"][0]["y"]
    with pytest.raises(RobotDescriptionError, match="coincides") as exc:
        load_robot(d)
    assert exc.value.field == "wheels[2]"
    d = copy.deepcopy(BASE)
    d["limits"] = {"lower": [-1.0] * 5, "upper": [1.0] * 6}
    with pytest.raises(RobotDescriptionError) as exc:
        load_robot(d)
    assert exc.value.field == "limits.lower"
    d["limits"] = {"lower": [-1.0] * 6, "upper": [1.0] * 5 + [-2.0]}
    with pytest.raises(RobotDescriptionError) as exc:
        load_robot(d)
    assert exc.value.field == "limits.lower[5]"
    with pytest.raises(RobotDescriptionError, match="unknown preset"):
        load_robot("no-such-robot")
    with pytest.raises(RobotDescriptionError, match="unknown field") as exc:
        load_robot({**BASE, "colour": "red"})
    assert exc.value.field == "colour"
    with pytest.raises(RobotDescriptionError) as exc:
        load_robot({"wheels": BASE["wheels"], "platform": {}})
    assert exc.value.field == "platform.mass"


def test_wrong_lengths_at_evaluation(paper_robot):
    with pytest.raises(ValueError, match="steering"):
        paper_robot.constraint_matrix([0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="steering"):
        paper_robot.constraint_matrix([0.0, 0.0, 0.0, float("nan")])
    with pytest.raises(ValueError, match="twist"):
        paper_robot.joint_velocity([0.0] * 4, [1.0, 2.0])


def test_preset_round_trips_through_its_description(paper_robot):
    again = load_robot(paper_robot.to_description())
    phi = [0.3, -1.0, 2.0, 0.1]
    np.testing.assert_allclose(again.mass_matrix(phi), paper_robot.mass_matrix(phi))
    np.testing.assert_allclose(again.torque_limits()[1], paper_robot.torque_limits()[1])
    assert preset("paper-4pcw")["platform"]["mass"] == 52.0


finite = st.floats(-1.0, 1.0, allow_nan=False)


@st.composite
def wheel_lists(draw):
    n = draw(st.integers(2, 8))
    wheels = []
    for k in range(n):
        ang = 2 * np.pi * k / n + draw(st.floats(0, 0.5))
        rad = draw(st.floats(0.1, 1.0))
        wheels.append({"x": rad * np.cos(ang), "y": rad * np.sin(ang),
                       "radius": draw(st.floats(0.01, 0.3)), "offset": draw(st.floats(0.005, 0.2)),
                       "mass": draw(st.floats(0.0, 10.0))})
    return wheels


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(wheels=wheel_lists(), mass=st.floats(1.0, 200.0), data=st.data())
def test_random_robots_have_consistent_shapes(wheels, mass, data):
    n = len(wheels)
    robot = load_robot({"wheels": wheels, "platform": {"mass": mass},
                        "limits": {"lower": [-5.0] * (2 * n), "upper": [5.0] * (2 * n)}})
    phi = np.array(data.draw(st.lists(st.floats(-np.pi, np.pi), min_size=n, max_size=n)))
    twist = np.array(data.draw(st.lists(finite, min_size=3, max_size=3)))
    C = robot.constraint_matrix(phi)
    assert C.shape == (2 * n, 3)
    assert robot.joint_velocity(phi, twist).shape == (2 * n,)
    L = robot.mass_matrix(phi)
    assert L.shape == (3, 3) and np.all(np.linalg.eigvalsh(L) > 0)
    assert robot.required_wrench(phi, twist, twist).shape == (3,)
    # qdot's steering entries are the caster rates
    np.testing.assert_allclose((C @ twist)[1::2], robot.steering_rates(phi, twist), atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(wheels=wheel_lists(), k=st.integers(0, 7), key=st.sampled_from(["radius", "offset"]),
       bad=st.sampled_from([0.0, -0.5, float("nan"), float("inf")]))
def test_random_invalid_wheel_rejected_with_its_field(wheels, k, key, bad):
    k = k % len(wheels)
    wheels[k][key] = bad
    with pytest.raises(RobotDescriptionError) as exc:
        load_robot({"wheels": wheels, "platform": {"mass": 10.0}})
    assert exc.value.field == f"wheels[{k}].{key}"


def test_absurd_magnitudes_are_rejected_by_field():
    d = copy.deepcopy(BASE)
    d["wheels"][1]["radius"] = 1e300
    with pytest.raises(RobotDescriptionError) as exc:
        load_robot(d)
    assert exc.value.field == "wheels[1].radius"
    d = copy.deepcopy(BASE)
    d["platform"]["mass"] = 10**400
    with pytest.raises(RobotDescriptionError) as exc:
        load_robot(d)
    assert exc.value.field == "platform.mass"


def test_backend_returning_nan_is_a_failure(paper_robot):
    from allocator import BackendFailure, Solution, build_problem, solve_with

    class Broken:
        name = "broken"

        def solve(self, problem):
            return Solution(np.full(problem.m, np.nan), "optimal")

    problem = build_problem(paper_robot, [0.0] * 4, [1.0, 0.0, 0.0])
    with pytest.raises(BackendFailure, match="broken"):
        solve_with(Broken(), "broken", problem)
