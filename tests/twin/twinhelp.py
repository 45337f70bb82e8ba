"""Shared parts of the twin tests: random robots, and MuJoCo's accelerations in the allocator's terms."""

from __future__ import annotations

import mujoco
import numpy as np

from allocator import load_robot
from robotgen import random_description


def random_bodies(rng, radius: float) -> dict:
    """Random bodies of one PCW (docs/spec.md section 9): a caster link with its mass centre off the steering axis, an
    axisymmetric wheel (axle inertia at most twice its yaw inertia, as for any rigid wheel), rotors."""
    wheel_mass = float(rng.uniform(0.5, 2.0))
    yaw = float(0.25 * wheel_mass * radius ** 2 * rng.uniform(1.0, 1.5))
    return {"caster": {"mass": float(rng.uniform(1.0, 4.0)), "com": [float(v) for v in rng.uniform(-0.03, 0.03, 2)],
                       "yaw_inertia": float(rng.uniform(1e-3, 5e-3))},
            "wheel": {"mass": wheel_mass, "axle_inertia": float(rng.uniform(1.0, 2.0) * yaw), "yaw_inertia": yaw},
            "rotor": {"rolling": float(rng.uniform(0, 2e-3)), "steering": float(rng.uniform(0, 5e-3))}}


def random_robot(n: int, seed: int, dynamics: str = "paper"):
    """A random n-PCW robot that stands on all its wheels: the PCWs at evenly spread angles (jittered) around
    the reference point, so that the mass centre, off the reference point (mu_p's terms all act), lies well
    inside the tyres' support polygon; limits wide enough that a random acceleration never saturates.
    dynamics "rigid": every PCW with random bodies (random_bodies) instead of the paper's lumped masses."""
    rng = np.random.default_rng(seed)
    desc = random_description(rng, n, com=(0.03, -0.02))
    if dynamics == "rigid":
        for w in desc["wheels"]:
            for key in ("mass", "rolling_inertia", "steering_inertia"):
                w.pop(key)
            w["bodies"] = random_bodies(rng, w["radius"])
    angles = 2 * np.pi * np.arange(n) / n + rng.uniform(-0.1, 0.1, n) * (2 * np.pi / n)
    for w, a in zip(desc["wheels"], angles):
        rad = rng.uniform(0.25, 0.4)
        w["x"], w["y"] = float(rad * np.cos(a)), float(rad * np.sin(a))
    desc["limits"] = {"lower": [-1e3] * 2 * n, "upper": [1e3] * 2 * n}
    robot = load_robot(desc)
    assert robot.dynamics == dynamics
    assert robot.normal_force.min() > 0.3 * robot.normal_force.mean()  # every wheel well loaded
    return robot


def random_motion(rng, n):
    """Random steering, twist and acceleration of a moving robot (speeds ~0.5 m/s, casters at any angle)."""
    return rng.uniform(-np.pi, np.pi, n), rng.normal(size=3) * 0.5, rng.normal(size=3)


def random_drive(rng, robot):
    """A random state a robot drives through on the floor: twist ~0.3 m/s, each caster within 0.6 rad of its
    direction of travel (so casters swing at a few rad/s, not the tens of rad/s of a caster facing
    backwards, whose swing lifts wheels off the floor), acceleration ~1 m/s^2."""
    xd = rng.normal(size=3) * 0.3
    vp = np.stack([xd[0] - xd[2] * robot.y, xd[1] + xd[2] * robot.x], axis=-1)
    phi = np.arctan2(vp[:, 1], vp[:, 0]) + rng.uniform(-0.6, 0.6, robot.n)
    return phi, xd, rng.normal(size=3)


def no_slip_qacc(twin, acceleration) -> np.ndarray:
    """MuJoCo's qacc of the motion the model describes: the platform's world acceleration
    R (vdot + omega z x v), the joints' qddot = C xddot + Cdot xdot (the no-slip constraints differentiated)."""
    robot, xd = twin.robot, twin.twist()
    phi = twin.steering()
    R = twin.heading_rotation()
    xdd = np.asarray(acceleration, dtype=float)
    qacc = np.zeros(twin.model.nv)
    qacc[0:2] = R @ np.array([xdd[0] - xd[2] * xd[1], xdd[1] + xd[2] * xd[0]])
    qacc[5] = xdd[2]
    C = robot.constraint_matrix(phi)
    qacc[twin.dof_index] = C @ xdd + robot.constraint_matrix_dot(phi, (C @ xd)[1::2]) @ xd
    return qacc


def projected_wrench(twin, generalized_force) -> np.ndarray:
    """G^T f for the velocity map qvel = G xdot of the no-slip motions (G = [R; e_z; C]): the wrench at the
    reference point that a generalized force does work against along every motion the constraints allow."""
    R = twin.heading_rotation()
    C = twin.robot.constraint_matrix(twin.steering())
    f = np.asarray(generalized_force, dtype=float)
    F = np.concatenate([R.T @ f[0:2], [f[5]]])
    return F + C.T @ f[twin.dof_index]


def inverse_dynamics(twin, qacc) -> np.ndarray:
    """MuJoCo's qfrc_inverse at the twin's state and qacc, contacts off (their forces do no work along the
    no-slip motions, which is what projected_wrench keeps)."""
    m, d = twin.model, twin.data
    d.qacc[:] = qacc
    saved = m.opt.disableflags
    m.opt.disableflags = saved | int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    try:
        mujoco.mj_inverse(m, d)
    finally:
        m.opt.disableflags = saved
    return d.qfrc_inverse.copy()
