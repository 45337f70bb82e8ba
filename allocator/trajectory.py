"""The paper's trajectory (Eq. 41) and the robot's states along it (docs/spec.md section 5)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike
from scipy.integrate import solve_ivp

from .robot import Robot

PAPER_DURATION = 40.0 * np.pi  # s, out to the end point and back
PAPER_STEP = 0.1  # s


@dataclass(frozen=True)
class PaperTrajectory:
    """x = 4 - 4 cos(k t/20), y = 3 - 3 cos(k t/10), theta = 3 - 3 cos(k t/15) (Eq. 41, speed factor k).

    k = 1 is the paper's; k > 1 runs the same path faster, over t in [0, 40 pi / k].
    """

    speed: float = 1.0
    amplitude = np.array([4.0, 3.0, 3.0])
    period = np.array([20.0, 10.0, 15.0])

    @property
    def duration(self) -> float:
        return PAPER_DURATION / self.speed

    def _arg(self, t):
        t = np.asarray(t, dtype=float)
        return (self.speed * t[..., None]) / self.period, self.speed / self.period

    def pose(self, t: ArrayLike) -> np.ndarray:
        """World pose (x, y, theta), shape t.shape + (3,)."""
        a, _ = self._arg(t)
        return self.amplitude * (1.0 - np.cos(a))

    def velocity(self, t: ArrayLike) -> np.ndarray:
        """World-frame velocity (xdot, ydot, thetadot), analytic."""
        a, w = self._arg(t)
        return self.amplitude * w * np.sin(a)

    def acceleration(self, t: ArrayLike) -> np.ndarray:
        """World-frame acceleration, analytic."""
        a, w = self._arg(t)
        return self.amplitude * w * w * np.cos(a)

    def jerk(self, t: ArrayLike) -> np.ndarray:
        """World-frame jerk, analytic (for the platform-frame acceleration's derivative in tests)."""
        a, w = self._arg(t)
        return -self.amplitude * w**3 * np.sin(a)


class Trajectory(Protocol):
    """What trajectory_states needs of a trajectory: world pose, velocity and acceleration (analytic) over
    [0, duration]. PaperTrajectory is one; studies define others (studies/traction_study.py)."""

    @property
    def duration(self) -> float: ...

    def pose(self, t: ArrayLike) -> np.ndarray: ...

    def velocity(self, t: ArrayLike) -> np.ndarray: ...

    def acceleration(self, t: ArrayLike) -> np.ndarray: ...


def platform_twist(pose: np.ndarray, world_velocity: np.ndarray) -> np.ndarray:
    """Twist in the platform frame: v = R(theta)^T (xdot, ydot), omega = thetadot."""
    pose, wv = np.asarray(pose, float), np.asarray(world_velocity, float)
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    vx = c * wv[..., 0] + s * wv[..., 1]
    vy = -s * wv[..., 0] + c * wv[..., 1]
    return np.stack([vx, vy, wv[..., 2]], axis=-1)


def platform_acceleration(pose: np.ndarray, world_velocity: np.ndarray,
                          world_acceleration: np.ndarray) -> np.ndarray:
    """Time derivative of the platform-frame twist: vdot = R^T a - omega z x v, omegadot = thetaddot."""
    twist = platform_twist(pose, world_velocity)
    rotated = platform_twist(pose, world_acceleration)  # R^T a, and thetaddot
    w = twist[..., 2]
    return np.stack([rotated[..., 0] + w * twist[..., 1], rotated[..., 1] - w * twist[..., 0],
                     rotated[..., 2]], axis=-1)


def initial_steering(robot: Robot, trajectory: Trajectory, t0: float = 0.0, probe: float = 1e-3) -> np.ndarray:
    """Steering angles aligned with each caster's initial direction of travel.

    At rest (t = 0 on Eq. 41) the velocity is zero; the direction of travel is the limit of v_p(t)/|v_p(t)|
    as t -> t0+, taken from the twist a short time `probe` later.
    """
    t = t0 + probe
    twist = platform_twist(trajectory.pose(t), trajectory.velocity(t))
    vp_x = twist[0] - twist[2] * robot.y
    vp_y = twist[1] + twist[2] * robot.x
    return np.arctan2(vp_y, vp_x)


@dataclass(frozen=True)
class TrajectoryStates:
    """Per-step states along a trajectory; arrays are indexed by step first."""

    time: np.ndarray  # (T,)
    pose: np.ndarray  # (T, 3) world
    twist: np.ndarray  # (T, 3) platform frame
    acceleration: np.ndarray  # (T, 3) d/dt of the platform-frame twist
    steering: np.ndarray  # (T, n)
    steering_rate: np.ndarray  # (T, n)
    joint_velocity: np.ndarray  # (T, 2n)
    wrench: np.ndarray  # (T, 3) required wrench F = Lambda xddot + mu

    def __len__(self) -> int:
        return len(self.time)


def sample_times(trajectory: Trajectory, step: float = PAPER_STEP, duration: float | None = None) -> np.ndarray:
    """0, step, 2 step, ... up to `duration` (default: the trajectory's), the end included."""
    duration = trajectory.duration if duration is None else float(duration)
    return np.arange(0.0, duration + 1e-9, step)


def caster_steering(robot: Robot, trajectory: Trajectory, times: ArrayLike, rtol: float = 1e-10,
                    atol: float = 1e-12) -> np.ndarray:
    """The steering angles (T, n) at `times`: the caster ODE phidot = f(phi, xdot) integrated with solve_ivp
    from t = 0, each caster aligned with its initial direction of travel.

    The caster aligns with time constant b/|v|, so a fixed 0.1 s Euler step would be wrong: DOP853 at tight
    tolerances is used instead. It depends on the geometry (x, y, offset) and the trajectory only, so callers
    that vary inertias or friction may solve it once and pass it to `trajectory_states(steering=...)`.
    """
    times = np.asarray(times, dtype=float)

    def rhs(t, phi):
        tw = platform_twist(trajectory.pose(t), trajectory.velocity(t))
        return robot.steering_rates(phi, tw)

    phi0 = initial_steering(robot, trajectory)
    sol = solve_ivp(rhs, (0.0, max(times[-1], 1e-12)), phi0, method="DOP853", t_eval=times, rtol=rtol, atol=atol)
    if not sol.success:
        raise RuntimeError(f"caster ODE integration failed: {sol.message}")
    return sol.y.T


def trajectory_states(robot: Robot, trajectory: Trajectory | None = None, step: float = PAPER_STEP,
                      duration: float | None = None, rtol: float = 1e-10, atol: float = 1e-12,
                      times: ArrayLike | None = None, steering: ArrayLike | None = None) -> TrajectoryStates:
    """The states along a trajectory sampled every `step` seconds over [0, duration] (or at the given
    increasing `times`): the caster angles from `caster_steering` (or the given `steering` at those times,
    solved before for the same geometry), then the twist, acceleration, steering rates, joint velocities and
    the required wrench of this robot.
    """
    trajectory = trajectory or PaperTrajectory()
    times = sample_times(trajectory, step, duration) if times is None else np.asarray(times, dtype=float)
    if times.ndim != 1 or times[0] < 0 or np.any(np.diff(times) <= 0):
        raise ValueError("times: must be increasing and start at t >= 0")
    if steering is None:
        steering = caster_steering(robot, trajectory, times, rtol, atol)
    steering = np.asarray(steering, dtype=float)
    if steering.shape != (len(times), robot.n):
        raise ValueError(f"steering: expected shape {(len(times), robot.n)}, got {steering.shape}")
    pose = trajectory.pose(times)
    wv, wa = trajectory.velocity(times), trajectory.acceleration(times)
    twist = platform_twist(pose, wv)
    acc = platform_acceleration(pose, wv, wa)
    rates = np.array([robot.steering_rates(p, tw) for p, tw in zip(steering, twist)])
    qdot = np.array([robot.joint_velocity(p, tw) for p, tw in zip(steering, twist)])
    wrench = np.array([robot.required_wrench(p, tw, a) for p, tw, a in zip(steering, twist, acc)])
    return TrajectoryStates(times, pose, twist, acc, steering, rates, qdot, wrench)
