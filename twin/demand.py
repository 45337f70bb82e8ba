"""The controller's demand limited to what the contact model can deliver (docs/twin.md, "The dash").

A commanded acceleration the floor cannot give is not one the robot follows: allocated anyway, the torques
saturate, the acceleration the robot gets is not the one whose load transfer the circles were drawn with,
the tracking error grows and the PD asks for more, until the command would tip the robot (issue 25's
closed-loop dash). So every control tick the controller asks for the largest fraction s in [0, 1] of its
commanded acceleration that

1. does not tip the robot: the load split has N >= 0 (the zero-moment point inside the polygon of the
   tyres' contact points, docs/model.md T1-T5);
2. keeps every wheel on the floor: N_i >= min_load * M g / n (a wheel that lifts leaves the no-slip
   kinematics the allocation assumes, and lands sliding);
3. is allocated as asked: the allocation is not saturated (the wrench met within the friction circles with
   that load transfer, and the motor limits).

The scaled quantity is the platform's true acceleration (R^T a_world, omega_dot): s = 0 coasts (keeps the
world velocity), s = 1 is the command. The feasible set of s need not be an interval, so the bisection finds
a feasible s, the largest to 2^-iterations where it is one (the full command first: it is one probe when it
is feasible). The acceleration that is allocated is then the one the robot gets, and the load transfer the
allocator uses is the one the floor carries.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from allocator import Robot
from allocator.traction import GRAVITY, TippingError

from .control import Allocate, Allocation, TaskSpaceController


@dataclass(frozen=True)
class DemandLimit:
    """min_load: the fraction of the static load M g / n every wheel keeps; iterations: bisection steps on s."""

    min_load: float = 0.05
    iterations: int = 12

    def __post_init__(self) -> None:
        if not 0.0 <= self.min_load < 1.0:
            raise ValueError(f"min_load: must be in [0, 1), got {self.min_load}")
        if self.iterations < 1:
            raise ValueError(f"iterations: must be >= 1, got {self.iterations}")


DEFAULT_LIMIT = DemandLimit()


@dataclass(frozen=True)
class Demand:
    """What one control tick asks for and gets: the body-twist derivative xddot the wrench is computed for,
    the true body-frame acceleration (R^T a, omega_dot) the load transfer uses, the wrench, its allocation,
    the scale s of the command (1: as commanded) and the model's normal forces at that acceleration (N per
    wheel; NaN where it tips)."""

    acceleration: np.ndarray
    load_acceleration: np.ndarray
    wrench: np.ndarray
    allocation: Allocation
    scale: float
    normal_forces: np.ndarray


def load_acceleration(twist: np.ndarray, twist_rate: np.ndarray) -> np.ndarray:
    """The platform's true acceleration in its own frame, R^T a_world = vdot + omega z x v, and omega_dot,
    from the derivative of the body-frame twist (the inverse of allocator.trajectory.platform_acceleration):
    what the load transfer (docs/model.md T1-T3) needs; the twist's derivative alone misses the centripetal
    omega z x v (3.2 m/s^2 in the middle of the dash)."""
    v, d = np.asarray(twist, dtype=float), np.asarray(twist_rate, dtype=float)
    return np.array([d[0] - v[2] * v[1], d[1] + v[2] * v[0], d[2]])


def twist_rate(twist: np.ndarray, acceleration: np.ndarray) -> np.ndarray:
    """The body-frame twist's derivative for a true body-frame acceleration (load_acceleration's inverse)."""
    v, a = np.asarray(twist, dtype=float), np.asarray(acceleration, dtype=float)
    return np.array([a[0] + v[2] * v[1], a[1] - v[2] * v[0], a[2]])


def model_loads(robot: Robot, steering: np.ndarray, acceleration: np.ndarray) -> np.ndarray | None:
    """The load split of `robot` at this steering and true acceleration (N per wheel), None when it tips."""
    try:
        return np.asarray(robot.normal_forces(acceleration=acceleration, steering=steering)[0], dtype=float)
    except TippingError:
        return None


def limited_demand(robot: Robot, controller: TaskSpaceController, allocate: Allocate, steering: np.ndarray,
                   twist: np.ndarray, joint_velocity: np.ndarray, command: np.ndarray,
                   limit: DemandLimit | None) -> Demand:
    """The tick's demand (module docstring): `command` is the controller's body-twist derivative; `robot` the
    one whose loads the allocator uses (the plant's description); limit None allocates the command as it is."""
    full = load_acceleration(twist, command)
    floor = -np.inf if limit is None else limit.min_load * robot.total_mass * GRAVITY / robot.n

    def probe(s: float, force: bool = False) -> Demand | None:
        a = s * full
        N = model_loads(robot, steering, a)
        if not force and (N is None or N.min() < floor):
            return None
        xdd = twist_rate(twist, a)
        F = controller.wrench(steering, twist, xdd)
        alloc = allocate(steering, F, joint_velocity, a)
        if not force and alloc.status in ("saturated", "failed"):
            return None
        loads = np.full(robot.n, np.nan) if N is None else N
        return Demand(xdd, a, F, alloc, s, loads)

    best = probe(1.0, force=limit is None)
    if best is not None:
        return best
    assert limit is not None
    lo, hi = 0.0, 1.0
    for _ in range(limit.iterations):
        mid = 0.5 * (lo + hi)
        got = probe(mid)
        if got is None:
            hi = mid
        else:
            lo, best = mid, got
    if best is None:  # nothing feasible down to s = 2^-iterations: coast (s = 0), allocated as it comes
        best = probe(0.0) or probe(0.0, force=True)
    assert best is not None
    return best
