"""`joint_saturation` (docs/spec.md section 8): -1 / 0 / +1 per joint, against hand-derived cases.

Hand derivation for paper-4pcw with every steering angle 0: every wheel rolls along +x, so only the rolling
joints produce f_x, each at most u_roll / r = 5.2974 / 0.05 = 105.9 N (rest limits, Eq. 33), 423.8 N in all.
A wrench f_x = +-1000 N is beyond that: the closest in-limit torques hold every rolling joint at its upper
(lower) limit, while f_y = m_z = 0 are met with the steering joints inside their limits. f_x = 300 N is
within: by symmetry the energy optimum shares it equally, 300 * 0.05 / 4 = 3.75 N m per rolling joint,
inside the limits, so nothing is flagged.
"""

from __future__ import annotations

import numpy as np
import pytest

from allocator import Allocator, allocate, load_robot
from allocator.problem import SATURATION_TOL, joint_saturation

BACKENDS = ["osqp", "clarabel", "gpm", "newton", "cvxpy", "daqp"]
ZERO = [0.0, 0.0, 0.0, 0.0]


@pytest.fixture(scope="module")
def robot():
    return load_robot("paper-4pcw")


def test_pure_function_hand_cases():
    lo = np.array([-1.0, -2.0, -100.0, 0.0])
    up = np.array([1.0, 2.0, 100.0, 0.0])  # the last joint fixed at 0 (lower == upper)
    tau = np.array([1.0, -2.0, 50.0, 0.0])
    assert joint_saturation(tau, lo, up).tolist() == [1, -1, 0, -1]
    assert joint_saturation(tau, lo, up).dtype.kind == "i"


def test_tolerance_is_relative_to_the_limit():
    lo, up = np.array([-100.0, -100.0]), np.array([100.0, 100.0])
    tol = SATURATION_TOL * (1 + 100.0)
    assert joint_saturation([100.0 - 0.5 * tol, -100.0 + 0.5 * tol], lo, up).tolist() == [1, -1]
    assert joint_saturation([100.0 - 2.0 * tol, -100.0 + 2.0 * tol], lo, up).tolist() == [0, 0]


def test_shape_mismatch_is_refused():
    with pytest.raises(ValueError):
        joint_saturation([0.0, 0.0], [-1.0], [1.0])


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("sign", [1, -1])
def test_wrench_beyond_the_limits_saturates_the_rolling_joints(robot, backend, sign):
    a = allocate(robot, steering=ZERO, wrench=[sign * 1000.0, 0.0, 0.0], backend=backend)
    assert a.status == "saturated"
    assert a.joint_saturation.tolist() == [sign, 0] * 4
    np.testing.assert_allclose(a.torques[0::2], sign * robot.torque_limits()[1][0::2], rtol=0, atol=1e-9)


@pytest.mark.parametrize("backend", BACKENDS)
def test_wrench_inside_the_limits_saturates_nothing(robot, backend):
    a = allocate(robot, steering=ZERO, wrench=[300.0, 0.0, 0.0], backend=backend)
    assert a.status == "optimal"
    np.testing.assert_allclose(a.torques[0::2], 3.75, atol=1e-4)
    assert a.joint_saturation.tolist() == [0] * 8


def test_per_step_limits_are_the_ones_flagged(robot):
    """A limits override: rolling joint 0 capped at 1 N m while the symmetric share of f_x = 300 N is
    3.75 N m per rolling joint: the optimum puts joint 0 on its cap (the flags follow the step's limits,
    not the robot's)."""
    lo, up = robot.torque_limits()
    up = up.copy()
    up[0] = 1.0
    r = Allocator(robot, backend="osqp").step(ZERO, [300.0, 0.0, 0.0], limits=(lo, up))
    assert r.status == "optimal"
    assert r.joint_saturation[0] == 1
    assert r.joint_saturation.tolist() == joint_saturation(r.torques, lo, up).tolist()
    assert allocate(robot, steering=ZERO, wrench=[300.0, 0.0, 0.0]).joint_saturation[0] == 0


def test_in_to_dict(robot):
    a = allocate(robot, steering=ZERO, wrench=[1000.0, 0.0, 0.0], backend="osqp")
    assert a.to_dict()["joint_saturation"] == [1, 0] * 4
