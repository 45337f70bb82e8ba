"""The robot in MuJoCo: the model and its data, read and written in the allocator's terms (docs/spec.md section 1).

MuJoCo's free joint holds the platform's linear velocity in the world frame and its angular velocity in the
body frame; the allocator's twist (v_x, v_y, omega) is the body-frame velocity of the reference point. The
body-frame acceleration is the derivative of the body-frame twist, vdot = R^T a_world - omega z x v: read
without the omega z x v term it is wrong by the centripetal acceleration (what allocator.trajectory's
platform_acceleration does the other way round).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from allocator import Robot

from .bodies import robot_bodies
from .mjcf import ContactSettings, build_mjcf, friction_coefficient, layout


@dataclass(frozen=True)
class Contacts:
    """The tyres' contacts at one instant, per wheel (n rows): the floor's force on the tyre along e_i, across
    (n_i, to e_i's left) and normal (N), and the velocity of the tyre's material point at the contact (m/s,
    along and across): zero when the wheel rolls without slipping. A wheel off the floor has zeros."""

    force: np.ndarray  # (n, 3): along, across, normal
    slip: np.ndarray  # (n, 2)
    touching: np.ndarray  # (n,) bool


class Twin:
    """A Robot as a MuJoCo model and data (twin/mjcf.py), with the allocator's state read and set."""

    def __init__(self, robot: Robot, settings: ContactSettings | None = None) -> None:
        self.robot = robot
        self.settings = settings or ContactSettings()
        self.mjcf = build_mjcf(robot, self.settings)
        self.model = mujoco.MjModel.from_xml_string(self.mjcf)
        self.data = mujoco.MjData(self.model)
        self.mu = friction_coefficient(robot, self.settings)
        self.height = layout(robot, robot_bodies(robot)).platform_height
        m, names = self.model, robot.joint_labels()
        joints = [m.joint(name) for name in names]
        self.qpos_index = np.array([int(j.qposadr[0]) for j in joints])  # joint order of docs/spec.md section 1
        self.dof_index = np.array([int(j.dofadr[0]) for j in joints])
        self.wheel_body = np.array([m.body(f"wheel_{i + 1}").id for i in range(robot.n)])
        self.tyre_geom = {m.geom(f"tyre_{i + 1}").id: i for i in range(robot.n)}
        self.platform_body = m.body("platform").id

    # --- state ------------------------------------------------------------------------------------------
    def set_state(self, pose, steering, twist, rolling=None) -> None:
        """Put the robot at a world pose (x, y, theta) with the given steering angles and body-frame twist,
        every joint at the velocity the no-slip constraints give (qdot = C xdot), the platform level at its
        height with the tyres just touching. Contacts settle in a few steps from here (see settle)."""
        d, r = self.data, self.robot
        x, y, th = (float(v) for v in pose)
        phi = np.asarray(steering, dtype=float)
        tw = np.asarray(twist, dtype=float)
        mujoco.mj_resetData(self.model, d)
        d.qpos[0:3] = (x, y, self.height)
        d.qpos[3:7] = (np.cos(th / 2), 0.0, 0.0, np.sin(th / 2))
        d.qpos[self.qpos_index[1::2]] = phi
        d.qpos[self.qpos_index[0::2]] = 0.0 if rolling is None else rolling
        c, s = np.cos(th), np.sin(th)
        d.qvel[0:6] = (c * tw[0] - s * tw[1], s * tw[0] + c * tw[1], 0.0, 0.0, 0.0, tw[2])
        d.qvel[self.dof_index] = r.constraint_matrix(phi) @ tw
        mujoco.mj_forward(self.model, d)

    def pose(self) -> np.ndarray:
        """World pose (x, y, theta) of the reference point (the platform frame's origin)."""
        q = self.data.qpos
        w, z = q[3], q[6]
        return np.array([q[0], q[1], 2.0 * np.arctan2(z, w)])

    def heading_rotation(self) -> np.ndarray:
        th = self.pose()[2]
        c, s = np.cos(th), np.sin(th)
        return np.array([[c, -s], [s, c]])

    def steering(self) -> np.ndarray:
        return self.data.qpos[self.qpos_index[1::2]].copy()

    def joint_velocity(self) -> np.ndarray:
        return self.data.qvel[self.dof_index].copy()

    def twist(self) -> np.ndarray:
        """Body-frame twist (v_x, v_y, omega) of the reference point."""
        v = self.heading_rotation().T @ self.data.qvel[0:2]
        return np.array([v[0], v[1], self.data.qvel[5]])

    def acceleration(self) -> np.ndarray:
        """Body-frame acceleration d/dt (v_x, v_y, omega) from data.qacc (module docstring: omega z x v)."""
        tw = self.twist()
        a = self.heading_rotation().T @ self.data.qacc[0:2]
        return np.array([a[0] + tw[2] * tw[1], a[1] - tw[2] * tw[0], self.data.qacc[5]])

    # --- acting -----------------------------------------------------------------------------------------
    def apply(self, torques) -> None:
        """Motor torques in joint order (the actuators follow docs/spec.md section 1's joint order; with a
        transmission, the motors' order, as an allocation's `torques`)."""
        self.data.ctrl[:] = torques

    def step(self, n: int = 1) -> None:
        mujoco.mj_step(self.model, self.data, nstep=n)

    def forward(self) -> None:
        mujoco.mj_forward(self.model, self.data)

    def joint_torques(self) -> np.ndarray:
        """The torques the actuators apply now at the joints, joint order (N m): the motors' own without a
        transmission, G^T tau_m (MuJoCo's actuator forces on the joints) with one."""
        if self.robot.transmission is None:
            return self.data.actuator_force.copy()
        return self.data.qfrc_actuator[self.dof_index].copy()

    def motor_torques(self) -> np.ndarray:
        """The motors' torques now, motor order (N m): what `apply` set."""
        return self.data.actuator_force.copy()

    def motor_velocity(self) -> np.ndarray:
        """The motors' speeds now, motor order (rad/s): MuJoCo's actuator velocities (the tendons' rates)."""
        return self.data.actuator_velocity.copy()

    # --- contacts ---------------------------------------------------------------------------------------
    def contact_point(self, i: int) -> np.ndarray:
        """World position of wheel i's contact: below its centre, on the floor."""
        c = self.data.xpos[self.wheel_body[i]]
        return np.array([c[0], c[1], 0.0])

    def contacts(self) -> Contacts:
        """Per-wheel contact forces (in the caster frame) and slip velocities (Contacts)."""
        m, d, n = self.model, self.data, self.robot.n
        force = np.zeros((n, 3))
        touching = np.zeros(n, dtype=bool)
        f6 = np.zeros(6)
        for k in range(d.ncon):
            con = d.contact[k]
            i = self.tyre_geom.get(int(con.geom2), self.tyre_geom.get(int(con.geom1)))
            if i is None:
                continue
            mujoco.mj_contactForce(m, d, k, f6)
            frame = con.frame.reshape(3, 3)
            world = frame.T @ f6[:3]  # the force of geom1 on geom2 (normal from geom1 to geom2)
            if int(con.geom1) in self.tyre_geom:
                world = -world
            force[i] += self._caster_frame(i, world)
            touching[i] = True
        slip = np.zeros((n, 2))
        jac = np.zeros((3, m.nv))
        for i in range(n):
            mujoco.mj_jac(m, d, jac, None, self.contact_point(i), int(self.wheel_body[i]))
            slip[i] = self._caster_frame(i, jac @ d.qvel)[:2]
        return Contacts(force, slip, touching)

    def _caster_frame(self, i: int, world: np.ndarray) -> np.ndarray:
        """A world vector in wheel i's (e_i, n_i, z) frame."""
        ang = self.pose()[2] + self.data.qpos[self.qpos_index[2 * i + 1]]
        c, s = np.cos(ang), np.sin(ang)
        return np.array([c * world[0] + s * world[1], -s * world[0] + c * world[1], world[2]])
