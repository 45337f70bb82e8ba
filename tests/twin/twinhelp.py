"""Shared parts of the twin tests: random robots, and MuJoCo's accelerations in the allocator's terms."""

from __future__ import annotations

import mujoco
import numpy as np
from robotgen import random_description

from allocator import load_robot


def random_robot(n: int, seed: int):
    """A random n-PCW robot with its mass centre off the reference point (so mu_p's terms all act)."""
    rng = np.random.default_rng(seed)
    return load_robot(random_description(rng, n, com=(0.03, -0.02)))


def random_motion(rng, n):
    """Random steering, twist and acceleration of a moving robot (speeds ~0.5 m/s, casters misaligned)."""
    return rng.uniform(-np.pi, np.pi, n), rng.normal(size=3) * 0.5, rng.normal(size=3)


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
