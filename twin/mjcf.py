"""MJCF (MuJoCo's model format) of a Robot: the platform as a free body, per PCW a caster body on a vertical
steering hinge and a wheel body on a horizontal rolling hinge, point contacts with a floor plane.

The model is the one the allocator's dynamics describe (twin/bodies.py), in docs/spec.md section 1's geometry: the
caster frame's x axis is the rolling direction e_i (steering angle 0 rolls along the platform's +x), the
wheel centre trails the steering axis by b_i and sits r_i above the floor, the rolling hinge is the caster's
+y axis (a positive rolling rate moves the wheel centre along +e_i). Each joint has a motor actuator (gear 1,
unbounded: the allocator keeps the torques within the limits and the twin records what it applied), in
docs/spec.md section 1's joint order; with a transmission each motor drives a fixed tendon of the wheel's two joints
whose coefficients are its row of G (the motors' torques reach the joints as G^T tau_m). Why each contact
setting is what it is: docs/twin.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from xml.sax.saxutils import quoteattr

import numpy as np

from allocator import Robot
from allocator.robot import GRAVITY

from .bodies import PcwBodies, robot_bodies

MIN_MASS = 1e-9  # kg: MuJoCo needs every moving body to have mass; a massless body of the model gets this
MIN_INERTIA = 1e-12  # kg m^2: likewise for a zero principal inertia


@dataclass(frozen=True)
class ContactSettings:
    """The floor contact and the solver (docs/twin.md justifies every default).

    timestep: s; solref: MuJoCo's (time constant, damping ratio), the time constant None for 2 timesteps
    (the stiffest MuJoCo integrates stably); solimp: impedance (d0, d_width, width, midpoint, power);
    friction: mu of the floor (None: the robot's, see friction_coefficient); cone: "elliptic" (a friction
    circle, as the circle traction model) or "pyramidal"; impratio: frictional over normal impedance;
    noslip_iterations: MuJoCo's post-solve that removes the soft contacts' creep; iterations and tolerance
    of the main solver."""

    timestep: float = 1e-3
    solref: tuple[float | None, float] = (None, 1.0)
    solimp: tuple[float, float, float, float, float] = (0.99, 0.999, 1e-3, 0.5, 2.0)
    friction: float | None = None
    cone: str = "elliptic"
    impratio: float = 10.0
    noslip_iterations: int = 20
    iterations: int = 100
    tolerance: float = 1e-10
    integrator: str = "Euler"

    def time_constant(self) -> float:
        return 2.0 * self.timestep if self.solref[0] is None else float(self.solref[0])


def friction_coefficient(robot: Robot, settings: ContactSettings) -> float:
    """The floor's mu: the settings' if given, else the circle model's mu, else the rolling Coulomb
    coefficient of Eq. 33 (the one whose limit is a contact force along the rolling direction)."""
    if settings.friction is not None:
        return float(settings.friction)
    if robot.traction_model == "circle":
        return float(robot.mu)
    return float(robot.traction_coulomb[0])


@dataclass(frozen=True)
class Layout:
    """Heights of the MJCF model (m): the platform frame's origin above the floor (the highest axle), and the
    platform body's mass centre height that puts the whole robot's mass centre at its com_height."""

    platform_height: float
    platform_com_height: float


def layout(robot: Robot, bodies: tuple[PcwBodies, ...]) -> Layout:
    """Platform frame at the highest axle; the platform's own mass centre placed so that the robot's mass
    centre (platform, casters halfway down, wheels at their centres) is at robot.com_height (the height the
    load transfer of the traction model uses)."""
    H = float(np.max(robot.radius))
    moment = 0.0
    for i, b in enumerate(bodies):
        r = float(robot.radius[i])
        moment += b.caster.mass * 0.5 * (H + r) + b.wheel.mass * r
    total = robot.platform_mass + sum(b.caster.mass + b.wheel.mass for b in bodies)
    hp = (total * robot.com_height - moment) / robot.platform_mass
    return Layout(H, hp)


def _v(*values: float) -> str:
    return " ".join(repr(float(v)) for v in values)


def _inertia(*principal: float) -> str:
    return _v(*(max(v, MIN_INERTIA) for v in principal))


def _inertial(pos: tuple[float, ...], mass: float, principal: tuple[float, float, float]) -> str:
    return f'<inertial pos="{_v(*pos)}" mass="{max(mass, MIN_MASS)!r}" diaginertia="{_inertia(*principal)}"/>'


def _pcw(robot: Robot, i: int, b: PcwBodies, H: float, names: tuple[str, ...]) -> str:
    r, off = float(robot.radius[i]), float(robot.offset[i])
    roll, steer = names[2 * i], names[2 * i + 1]
    c, w = b.caster, b.wheel
    # planar motion turns the caster only about z, so its other principal inertias never act. The wheel
    # turns about its axle too: it must be axisymmetric (ixx = izz = yaw inertia), or its yaw inertia would
    # change with the rolling angle. An axle inertia above 2 yaw (no rigid body has one, and MuJoCo's
    # triangle inequality refuses it: the paper model's wheel has no yaw inertia) goes to the rolling
    # joint's armature, which is the same 1/2 I rhodot^2 of kinetic energy.
    caster_inertial = _inertial((c.com[0], c.com[1], 0.5 * (r - H)), c.mass,
                                (c.yaw_inertia, c.yaw_inertia, c.yaw_inertia))
    axle = min(w.axle_inertia, 2.0 * w.yaw_inertia)
    rolling_armature = b.rotor[0] + w.axle_inertia - axle
    wheel_inertial = _inertial((0.0, 0.0, 0.0), w.mass, (w.yaw_inertia, axle, w.yaw_inertia))
    return f"""
      <body name="caster_{i + 1}" pos="{_v(robot.x[i], robot.y[i], 0.0)}">
        <joint name={quoteattr(steer)} type="hinge" axis="0 0 1" armature="{b.rotor[1]!r}"/>
        {caster_inertial}
        <geom class="visual" type="capsule" fromto="{_v(0, 0, 0, -off, 0, r - H)}" size="{0.15 * r!r}"/>
        <body name="wheel_{i + 1}" pos="{_v(-off, 0.0, r - H)}">
          <joint name={quoteattr(roll)} type="hinge" axis="0 1 0" armature="{rolling_armature!r}"/>
          {wheel_inertial}
          <geom name="tyre_{i + 1}" class="tyre" type="sphere" size="{r!r}"/>
          <geom class="visual" type="cylinder" size="{_v(r, 0.2 * r)}" euler="1.5707963267948966 0 0"/>
        </body>
      </body>"""


def _drives(robot: Robot, names: tuple[str, ...]) -> tuple[str, str]:
    """(tendon block, motors) of the actuators, in joint (motor) order. Without a transmission a motor on each
    joint (gear 1); with one (allocator.transmission), motor k of wheel i on a fixed tendon of length
    G_k,rolling rho_i + G_k,steering phi_i, so that its speed is row k of q_dot_m = G q_dot (Eq. G1) and MuJoCo
    applies its torque tau_m,k to the joints as G_k^T tau_m,k (Eq. G2)."""
    if robot.transmission is None:
        return "", "\n    ".join(f'<motor name={quoteattr("motor_" + j)} joint={quoteattr(j)} gear="1"/>'
                                  for j in names)
    fixed, motors = [], []
    for i, G in enumerate(robot.transmission.gears):
        for k in range(2):
            tendon = f"drive_{i + 1}_{k + 1}"
            joints = "".join(f'<joint joint={quoteattr(names[2 * i + c])} coef="{float(G[k, c])!r}"/>'
                             for c in range(2) if G[k, c] != 0)
            fixed.append(f"<fixed name={quoteattr(tendon)}>{joints}</fixed>")
            motors.append(f'<motor name={quoteattr("motor_" + names[2 * i + k])} tendon={quoteattr(tendon)} '
                          f'gear="1"/>')
    return "  <tendon>\n    " + "\n    ".join(fixed) + "\n  </tendon>\n", "\n    ".join(motors)


def build_mjcf(robot: Robot, settings: ContactSettings | None = None) -> str:
    """The MJCF text of the robot on a floor (module docstring)."""
    settings = settings or ContactSettings()
    bodies = robot_bodies(robot)
    lay = layout(robot, bodies)
    H = lay.platform_height
    names = robot.joint_labels()
    mu = friction_coefficient(robot, settings)
    solref = _v(settings.time_constant(), settings.solref[1])
    solimp = _v(*settings.solimp)
    izz = robot.platform_inertia
    half = 0.5 * max(float(np.ptp(robot.x)), float(np.ptp(robot.y)), 0.1)
    pcws = "".join(_pcw(robot, i, b, H, names) for i, b in enumerate(bodies))
    tendons, motors = _drives(robot, names)
    return f"""<mujoco model={quoteattr(robot.name)}>
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>
  <option timestep="{settings.timestep!r}" gravity="0 0 {-GRAVITY!r}" integrator="{settings.integrator}"
          cone="{settings.cone}" impratio="{settings.impratio!r}" noslip_iterations="{settings.noslip_iterations}"
          iterations="{settings.iterations}" tolerance="{settings.tolerance!r}"/>
  <size memory="8M"/>
  <default>
    <default class="tyre">
      <geom condim="3" friction="{mu!r} 0 0" solref="{solref}" solimp="{solimp}" contype="1" conaffinity="2"
            rgba="0.1 0.1 0.1 1"/>
    </default>
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1" mass="0" rgba="0.6 0.6 0.7 1"/>
    </default>
  </default>
  <worldbody>
    <light pos="0 0 5" dir="0 0 -1"/>
    <geom name="floor" type="plane" size="0 0 1" condim="3" friction="{mu!r} 0 0" solref="{solref}"
          solimp="{solimp}" contype="2" conaffinity="1" rgba="0.8 0.8 0.8 1"/>
    <body name="platform" pos="{_v(0, 0, H)}">
      <freejoint name="platform"/>
      {_inertial((robot.com[0], robot.com[1], lay.platform_com_height - H), robot.platform_mass,
                 (0.5 * izz, 0.5 * izz, izz))}
      <geom class="visual" type="box" size="{_v(half, half, 0.01)}"/>{pcws}
    </body>
  </worldbody>
{tendons}  <actuator>
    {motors}
  </actuator>
</mujoco>
"""
