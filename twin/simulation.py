"""The closed loop: the robot in MuJoCo, the task-space controller, an allocator (docs/twin.md).

Every physics step (the MJCF's timestep, >= 1 kHz) MuJoCo integrates with the motor torques held since the
last control tick; every control tick (a whole number of physics steps) the controller reads the twin's
state (pose, twist, steering, joint velocities), commands an acceleration, limits it to what the contact
model can deliver (twin.demand), asks the model for its wrench and the allocator for the torques. After the
trajectory's end the reference holds its last pose at rest for `hold` seconds (the robot settles).

The energy is measured from what the simulator applied: each physics
step's actuator torques and the joint velocities it integrated with, through docs/spec.md section 3's motor model
(allocator.energy.joint_power, exact), summed over the steps.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from allocator import Robot
from allocator.trajectory import Trajectory, initial_steering

from .control import Allocate, Allocation, TaskSpaceController
from .demand import DEFAULT_LIMIT, DemandLimit, limited_demand, load_acceleration
from .engine import Twin
from .mjcf import ContactSettings

SETTLE_TIME = 0.05  # s at rest with zero torque before t = 0: the contacts settle (a fresh state is far off)
CONTACT_TRANSIENT = 0.02  # s: MuJoCo's soft contacts carry a step in load within ~10 ms (5 time constants)
SLIDING = 0.99  # a loaded wheel whose friction force is at this fraction of mu N or more is sliding


@dataclass
class Record:
    """Per control tick (T rows): what the loop saw and did."""

    time: list = field(default_factory=list)
    reference: list = field(default_factory=list)  # (3,) world pose
    pose: list = field(default_factory=list)
    twist: list = field(default_factory=list)
    steering: list = field(default_factory=list)
    joint_velocity: list = field(default_factory=list)
    acceleration: list = field(default_factory=list)  # commanded (after the demand limit): d/dt body twist
    load_acceleration: list = field(default_factory=list)  # the same as R^T a and omega_dot (load transfer)
    demand_scale: list = field(default_factory=list)  # the fraction of the controller's command allocated
    model_normal_force: list = field(default_factory=list)  # (n,) the model's load split at it (N; NaN: tips)
    measured_acceleration: list = field(default_factory=list)  # MuJoCo's, body frame, with this tick's torques
    wrench: list = field(default_factory=list)
    torques: list = field(default_factory=list)
    status: list = field(default_factory=list)
    joint_saturation: list = field(default_factory=list)
    model_power: list = field(default_factory=list)  # the allocator's exact power at the measured qdot (W)
    solve_time_ms: list = field(default_factory=list)
    contact_force: list = field(default_factory=list)  # (n, 3): along, across, normal (N)
    slip: list = field(default_factory=list)  # (n,) tyre slip speed (m/s)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in self.__dict__.items()}


@dataclass(frozen=True)
class Run:
    """A finished closed-loop run: the per-tick arrays and the measured energy (J)."""

    robot: Robot
    mu: float
    timestep: float
    control_period: float
    data: dict[str, np.ndarray]
    energy: float  # measured: actuator torques and joint velocities of every physics step, docs/spec.md section 3
    energy_loss: float  # its kappa terms
    energy_output: float  # its [tau qdot]+ term
    reference_end: float = np.inf  # s: the trajectory's end (after it, the reference holds its last pose)

    @property
    def position_error(self) -> np.ndarray:
        """|p_ref - p| per tick (m)."""
        e = self.data["reference"][:, :2] - self.data["pose"][:, :2]
        return np.hypot(e[:, 0], e[:, 1])

    @property
    def heading_error(self) -> np.ndarray:
        """|theta_ref - theta| per tick (rad), wrapped."""
        e = self.data["reference"][:, 2] - self.data["pose"][:, 2]
        return np.abs(np.remainder(e + np.pi, 2 * np.pi) - np.pi)

    def utilisation(self) -> np.ndarray:
        """(T, n) |friction force| / (mu N) per wheel (0 for a wheel off the floor)."""
        f = self.data["contact_force"]
        t = np.hypot(f[..., 0], f[..., 1])
        with np.errstate(divide="ignore", invalid="ignore"):
            u = t / (self.mu * f[..., 2])
        return np.where(f[..., 2] > 0, u, 0.0)


def reference(trajectory: Trajectory, t: float, end: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pose, velocity, acceleration) of the reference at t; after `end` its pose there, at rest."""
    if t <= end:
        return trajectory.pose(t), trajectory.velocity(t), trajectory.acceleration(t)
    return trajectory.pose(end), np.zeros(3), np.zeros(3)


def simulate(robot: Robot, trajectory: Trajectory, allocate: Allocate, controller: TaskSpaceController, *,
             settings: ContactSettings | None = None, control_period: float | None = None,
             duration: float | None = None, hold: float = 0.0, limit: DemandLimit | None = DEFAULT_LIMIT,
             on_tick: Callable[[float, Allocation, tuple], None] | None = None,
             progress: Callable[[int], None] | None = None) -> Run:
    """Run the closed loop along `trajectory` (module docstring) and return what it saw.

    robot: the plant (what MuJoCo simulates); controller.model: what the controller believes (the
    feed-forward); control_period: s, default the physics timestep (a multiple of it); on_tick(t, allocation,
    (steering, wrench, joint_velocity, pose)) is called every control tick (recording), progress(k) with the
    number of physics steps done; hold: s at the last pose after the trajectory (or `duration`) ends; limit:
    the demand limit (twin.demand), None to allocate every command as it is."""
    settings = settings or ContactSettings()
    twin = Twin(robot, settings)
    dt = settings.timestep
    period = dt if control_period is None else float(control_period)
    every = max(1, int(round(period / dt)))
    duration = trajectory.duration if duration is None else float(duration)
    steps = int(round((duration + hold) / dt))
    twin.set_state(trajectory.pose(0.0), initial_steering(robot, trajectory), np.zeros(3))
    twin.step(int(round(SETTLE_TIME / dt)))
    twin.data.time = 0.0
    rec = Record()
    kb, ka = robot.kappa_b, robot.kappa_a
    energy_out = energy_loss = 0.0
    for k in range(steps):
        if k % every == 0:
            t = k * dt
            _tick(twin, trajectory, duration, controller, allocate, t, rec, on_tick, limit)
            if progress is not None:
                progress(k)
        twin.step()
        tau, qd = twin.joint_torques(), twin.joint_velocity()  # the velocity this step integrated with
        energy_out += float(np.maximum(tau * qd, 0.0).sum()) * dt
        energy_loss += float((ka * np.abs(tau) + kb * tau * tau).sum()) * dt
    return Run(robot, twin.mu, dt, every * dt, rec.arrays(), energy_out + energy_loss, energy_loss, energy_out,
               duration)


def _tick(twin: Twin, trajectory: Trajectory, end: float, controller: TaskSpaceController, allocate: Allocate, t: float,
          rec: Record, on_tick, limit: DemandLimit | None) -> None:
    pose, twist, phi, qd = twin.pose(), twin.twist(), twin.steering(), twin.joint_velocity()
    ref, ref_velocity, ref_acceleration = reference(trajectory, t, end)
    command = controller.acceleration(pose, twist, ref, ref_velocity, ref_acceleration)
    demand = limited_demand(twin.robot, controller, allocate, phi, twist, qd, command, limit)
    a, xdd, F = demand.allocation, demand.acceleration, demand.wrench
    twin.apply(a.torques)
    twin.forward()
    c = twin.contacts()
    rec.time.append(t)
    rec.reference.append(ref)
    rec.pose.append(pose)
    rec.twist.append(twist)
    rec.steering.append(phi)
    rec.joint_velocity.append(qd)
    rec.acceleration.append(xdd)
    rec.load_acceleration.append(demand.load_acceleration)
    rec.demand_scale.append(demand.scale)
    rec.model_normal_force.append(demand.normal_forces)
    rec.measured_acceleration.append(twin.acceleration())
    rec.wrench.append(F)
    rec.torques.append(a.torques)
    rec.status.append(a.status)
    rec.joint_saturation.append(a.joint_saturation)
    rec.model_power.append(a.power)
    rec.solve_time_ms.append(a.solve_time_ms)
    rec.contact_force.append(c.force)
    rec.slip.append(np.hypot(c.slip[:, 0], c.slip[:, 1]))
    if on_tick is not None:
        on_tick(t, a, (phi, F, qd, pose))


def predicted_energy(model: Robot, trajectory: Trajectory, allocate: Allocate, step: float = 0.01,
                     duration: float | None = None) -> float:
    """The energy the model predicts before the run (J): its states along the reference trajectory every
    `step` s (allocator.trajectory.trajectory_states: the caster ODE, the required wrench of the model's
    dynamics), each allocated by `allocate` (chained, as in the loop; the load transfer at the true
    acceleration, twin.demand.load_acceleration), the exact power integrated (trapezoidal rule)."""
    from scipy.integrate import trapezoid

    from allocator.trajectory import trajectory_states

    states = trajectory_states(model, trajectory, step=step, duration=duration)
    power = np.empty(len(states))
    for k in range(len(states)):
        power[k] = allocate(states.steering[k], states.wrench[k], states.joint_velocity[k],
                            load_acceleration(states.twist[k], states.acceleration[k])).power
    return float(trapezoid(power, states.time))
