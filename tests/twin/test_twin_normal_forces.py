"""Normal forces against MuJoCo's (issue 25, item 4): at random steering at rest, within 1 % of the static
load. MuJoCo's soft contacts under the rigid platform share the load as identical springs would: the
least-norm split of the vertical force and the two moments, at the tyres' contact points p_i - b_i e_i
(their steering-dependent position) with the mass centre of the bodies where they are."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco")

from allocator.robot import GRAVITY  # noqa: E402
from studies.traction_study import study_robot  # noqa: E402
from twin.engine import Twin  # noqa: E402

SETTLE_STEPS = 200


def mujoco_normal_forces(twin, steering) -> np.ndarray:
    twin.set_state([0.0, 0.0, 0.0], steering, np.zeros(3))
    twin.step(SETTLE_STEPS)
    return twin.contacts().force[:, 2]


def least_norm_at_contacts(robot, steering) -> np.ndarray:
    """The least-norm N with sum N = M g and the moments of the bodies' weights, at the contact points."""
    e = np.stack([np.cos(steering), np.sin(steering)])
    px, py = robot.x - robot.offset * e[0], robot.y - robot.offset * e[1]
    b = robot.bodies
    m = np.concatenate([[robot.platform_mass], b.caster_mass, b.wheel_mass])
    cx = np.concatenate([[robot.com[0]], robot.x, px]) @ m / m.sum()
    cy = np.concatenate([[robot.com[1]], robot.y, py]) @ m / m.sum()
    A = np.vstack([np.ones(robot.n), px, py])
    return A.T @ np.linalg.solve(A @ A.T, m.sum() * GRAVITY * np.array([1.0, cx, cy]))


def test_mujocos_load_split_is_the_least_norm_split_at_the_contact_points():
    robot = study_robot("circle", 0.5, base="paper-4pcw-rigid")
    twin = Twin(robot)
    static = robot.total_mass * GRAVITY / robot.n
    rng = np.random.default_rng(0)
    for _ in range(5):
        phi = rng.uniform(-np.pi, np.pi, robot.n)
        assert np.abs(mujoco_normal_forces(twin, phi) - least_norm_at_contacts(robot, phi)).max() < 0.01 * static


def test_model_normal_forces_match_mujoco_at_random_steering_at_rest():
    robot = study_robot("circle", 0.5, base="paper-4pcw-rigid")
    twin = Twin(robot)
    static = robot.total_mass * GRAVITY / robot.n
    rng = np.random.default_rng(1)
    for _ in range(5):
        phi = rng.uniform(-np.pi, np.pi, robot.n)
        N_model = np.asarray(robot.normal_forces(steering=phi)[0])
        assert np.abs(mujoco_normal_forces(twin, phi) - N_model).max() < 0.01 * static

