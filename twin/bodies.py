"""The bodies of a robot as the physics twin builds them (docs/spec.md section 9's per-wheel `bodies`).

A robot that has its bodies (Robot.bodies: the caster link, the wheel, the rotors) is simulated with them,
whichever dynamics model it uses (the twin is the physics; the model may be the paper's approximation of
it). A robot without bodies is simulated as the multibody system on which the paper's model (docs/spec.md
section 2) is exact: each PCW's
whole mass at its wheel centre (which moves only along the rolling direction, so its kinetic energy is
1/2 m_w (r rhodot)^2), the rolling inertia I_r on the wheel's axle and the steering inertia I_s as a rotor
on the relative steering rate. Either way the twin simulates exactly the system the model describes.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from allocator import Robot


@dataclass(frozen=True)
class CasterBody:
    """The caster link: mass (kg), mass centre (along e_i, across to its left; m from the steering axis),
    yaw inertia about the vertical through its own mass centre (kg m^2)."""

    mass: float
    com: tuple[float, float]
    yaw_inertia: float


@dataclass(frozen=True)
class WheelBody:
    """The wheel, its mass centre at the wheel centre (offset b behind the steering axis): mass (kg), inertia
    about its axle and about the vertical through its centre (kg m^2)."""

    mass: float
    axle_inertia: float
    yaw_inertia: float


@dataclass(frozen=True)
class PcwBodies:
    """One PCW's bodies and its rotor inertias on the joint rates (rolling, steering; kg m^2)."""

    caster: CasterBody
    wheel: WheelBody
    rotor: tuple[float, float]


def paper_bodies(robot: Robot, i: int) -> PcwBodies:
    """The bodies on which docs/spec.md section 2's M_i = diag(I_r + m_w r^2, I_s) is exact (module docstring)."""
    return PcwBodies(CasterBody(0.0, (0.0, 0.0), 0.0),
                     WheelBody(float(robot.wheel_mass[i]), float(robot.rolling_inertia[i]), 0.0),
                     (0.0, float(robot.steering_inertia[i])))


def _from_mapping(d: Mapping[str, Any]) -> PcwBodies:
    c, w, r = d.get("caster", {}), d.get("wheel", {}), d.get("rotor", {})
    com = c.get("com", (0.0, 0.0))
    return PcwBodies(CasterBody(float(c.get("mass", 0.0)), (float(com[0]), float(com[1])),
                                float(c.get("yaw_inertia", 0.0))),
                     WheelBody(float(w.get("mass", 0.0)), float(w.get("axle_inertia", 0.0)),
                               float(w.get("yaw_inertia", 0.0))),
                     (float(r.get("rolling", 0.0)), float(r.get("steering", 0.0))))


def robot_bodies(robot: Robot) -> tuple[PcwBodies, ...]:
    """Every PCW's bodies: the robot's own, else the paper model's (module docstring)."""
    if robot.bodies is not None:
        return tuple(_from_mapping(robot.bodies.wheel(i)) for i in range(robot.n))
    return tuple(paper_bodies(robot, i) for i in range(robot.n))
