"""The task-space controller of the closed loop and the allocators it hands its wrench to.

The controller (computed torque in task space): the commanded world acceleration is the reference's plus a
PD on the pose error, a_cmd = a_ref + K_d (v_ref - v) + K_p (p_ref - p) per world coordinate (x, y, theta),
turned into the body-frame acceleration of the model (allocator.trajectory.platform_acceleration), and the
wrench is the model's required_wrench(phi, xdot, xddot_cmd) at the measured state: the feed-forward of the
model (`rigid` or `paper` dynamics) plus its feedback. The allocator turns the wrench into torques, in
process (an Allocator) or over /v1/stream (api.client.StreamClient).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from allocator import Allocator, Robot
from allocator.trajectory import platform_acceleration


@dataclass(frozen=True)
class Gains:
    """PD gains on the world pose error, critically damped at the natural frequency `frequency` (rad/s):
    K_p = frequency^2 (1/s^2), K_d = 2 frequency (1/s)."""

    frequency: float = 20.0

    @property
    def kp(self) -> float:
        return self.frequency ** 2

    @property
    def kd(self) -> float:
        return 2.0 * self.frequency


def wrap_angle(a: float) -> float:
    """a in (-pi, pi]."""
    return math.remainder(a, 2.0 * math.pi)


def pose_error(reference: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """p_ref - p in the world frame, the heading error wrapped."""
    e = np.asarray(reference, dtype=float) - np.asarray(pose, dtype=float)
    e[2] = wrap_angle(e[2])
    return e


def world_velocity(pose: np.ndarray, twist: np.ndarray) -> np.ndarray:
    """(xdot, ydot, thetadot) in the world frame from the body-frame twist."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.array([c * twist[0] - s * twist[1], s * twist[0] + c * twist[1], twist[2]])


@dataclass(frozen=True)
class TaskSpaceController:
    """The commanded acceleration and wrench of one control tick (module docstring)."""

    model: Robot  # the model whose required_wrench is the feed-forward (its `dynamics`)
    gains: Gains = Gains()

    def acceleration(self, pose, twist, ref_pose, ref_velocity, ref_acceleration) -> np.ndarray:
        """The body-frame acceleration the controller commands (the PD acts on world coordinates)."""
        v = world_velocity(pose, twist)
        a = (np.asarray(ref_acceleration, dtype=float) + self.gains.kd * (np.asarray(ref_velocity) - v)
             + self.gains.kp * pose_error(ref_pose, pose))
        return platform_acceleration(pose, v, a)

    def wrench(self, steering, twist, acceleration) -> np.ndarray:
        return self.model.required_wrench(steering, twist, acceleration)


@dataclass(frozen=True)
class Allocation:
    """What the loop keeps of one allocation: torques (joint order), status, joint_saturation, the model's
    exact electrical power at the measured joint velocities (W) and the solve time (ms)."""

    torques: np.ndarray
    status: str
    joint_saturation: np.ndarray
    power: float
    solve_time_ms: float
    raw: Any = None  # what the allocator returned (an AllocationResult in process, the JSON answer over a stream)


class Allocate(Protocol):
    """An allocator the loop calls once per control tick (or a few times, twin.demand): `acceleration` is the
    platform's true body-frame acceleration (R^T a_world, omega_dot), what circle traction's load transfer
    uses (twin.demand.load_acceleration; not the body twist's derivative the wrench is computed for)."""

    def __call__(self, steering: np.ndarray, wrench: np.ndarray, joint_velocity: np.ndarray,
                 acceleration: np.ndarray) -> Allocation: ...


class InProcess:
    """An Allocator in this process; the true body-frame acceleration goes to the circle model's load
    transfer. An acceleration that would tip the robot (no N >= 0 balances it; the loop's demand limit,
    twin.demand, never asks for one) is not one the floor can give: that call's normal forces are then the
    wrench's, capped at the verge of tipping (Robot.normal_forces without an acceleration), and it is
    counted in `tipping_ticks`. A tick whose backend fails
    (BackendFailure) holds the previous torques, as a motor controller holds its last command, with status
    "failed"."""

    def __init__(self, allocator: Allocator) -> None:
        self.allocator = allocator
        self.circle = allocator.robot.traction_model == "circle"
        self.tipping_ticks = 0
        self.previous = np.zeros(allocator.robot.m)

    def __call__(self, steering, wrench, joint_velocity, acceleration) -> Allocation:
        from allocator import AllocationInputError, BackendFailure

        try:
            try:
                r = self.allocator.step(steering, wrench, joint_velocity,
                                        acceleration=acceleration if self.circle else None)
            except AllocationInputError as e:
                if not self.circle or e.field != "acceleration":
                    raise
                self.tipping_ticks += 1
                r = self.allocator.step(steering, wrench, joint_velocity)
        except BackendFailure:
            return Allocation(self.previous.copy(), "failed", np.zeros(len(self.previous), dtype=int), 0.0, 0.0)
        self.previous = np.asarray(r.torques, dtype=float)
        power = 0.0 if r.power is None else float(r.power.total)
        return Allocation(np.asarray(r.torques, dtype=float), str(r.status), np.asarray(r.joint_saturation),
                          power, float(r.solve_time_ms), r)


class OverStream:
    """The service's /v1/stream through api.client.StreamClient (one Allocator per connection on the server,
    warm-started, as in process)."""

    def __init__(self, client: Any, circle: bool = False) -> None:
        self.client = client
        self.circle = circle

    def __call__(self, steering, wrench, joint_velocity, acceleration) -> Allocation:
        state: dict[str, Any] = {"steering": steering, "joint_velocity": joint_velocity}
        if self.circle:
            state["acceleration"] = acceleration
        r = self.client.step(state, wrench)
        power = r.get("power") or {}
        return Allocation(np.asarray(r["torques"], dtype=float), str(r["status"]),
                          np.asarray(r["joint_saturation"]), float(power.get("total", 0.0)),
                          float(r.get("solve_time_ms", 0.0)), r)


class Scheme:
    """The paper's Scheme 1 (Eq. 28) or Scheme 2 (Eq. 29): closed forms that ignore the limits, as the paper
    runs them (allocator.schemes); the power is docs/spec.md section 3's, exact."""

    def __init__(self, robot: Robot, which: int) -> None:
        if which not in (1, 2):
            raise ValueError(f"scheme: 1 or 2, got {which}")
        self.robot, self.which = robot, which

    def __call__(self, steering, wrench, joint_velocity, acceleration) -> Allocation:
        from allocator.energy import power_split
        from allocator.schemes import contact_scaling, scheme1, scheme2

        r = self.robot
        C = r.constraint_matrix(steering)
        tau = scheme1(C, wrench) if self.which == 1 else scheme2(C, wrench, contact_scaling(r))
        lower, upper = r.torque_limits(joint_velocity)
        sat = np.where(tau >= upper, 1, 0) - np.where(tau <= lower, 1, 0)
        p = power_split(tau, joint_velocity, r.kappa_a, r.kappa_b).total
        return Allocation(tau, "saturated" if sat.any() else "optimal", sat, p, 0.0)
