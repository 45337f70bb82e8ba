"""One sweep task: one Allocator stepped over one trajectory, reduced to one row (issue 16).

Runs on a Dask worker (or in-process): `run_batch(tasks, resources)` runs a batch of tasks and returns their
rows; a task that fails returns a row with its `error` and NaN metrics, so the batch and the sweep go on.
Robots and the caster-ODE solution are built once per worker process (module-level caches), not per step
and not per task.
"""

from __future__ import annotations

import json
import os
import socket
import time
import traceback
from collections import OrderedDict

import numpy as np

METRICS = ("energy_total_J", "energy_loss_J", "energy_output_J", "util_peak", "util_peak_rolling",
           "util_mean_rolling", "util_peak_steering", "util_mean_steering", "steps", "steps_saturated",
           "steps_fallback", "steps_unconverged", "unallocated_max", "unallocated_integral", "peak_positive_torque",
           "peak_negative_torque", "steps_over_limit", "solve_time_ms_total", "solve_time_ms_mean",
           "iterations_total", "iterations_mean", "task_time_s", "duration_s")
LIMIT_TOL = 1e-9

_ROBOTS: OrderedDict = OrderedDict()  # description JSON -> Robot, per worker process
_STEERING: OrderedDict = OrderedDict()  # (geometry, trajectory, times) -> steering angles along it
_CACHE_SIZE = 64
STATS = {"robots_built": 0, "odes_solved": 0}


def _cached(cache, key, make):
    if key in cache:
        cache.move_to_end(key)
        return cache[key]
    value = make()
    cache[key] = value
    if len(cache) > _CACHE_SIZE:
        cache.popitem(last=False)
    return value


def robot_for(desc: dict):
    """The Robot of a description, built once per process."""
    from allocator.robot import load_robot

    def make():
        STATS["robots_built"] += 1
        return load_robot(desc)

    return _cached(_ROBOTS, json.dumps(desc, sort_keys=True), make)


class SampledTrajectory:
    """A user-supplied trajectory: world poses (x, y, theta) at times t, cubic-splined (not-a-knot), run at
    speed factor k (t -> k t), like PaperTrajectory."""

    def __init__(self, t, pose, speed: float = 1.0):
        from scipy.interpolate import CubicSpline

        t, pose = np.asarray(t, float), np.asarray(pose, float)
        if t.ndim != 1 or pose.shape != (len(t), 3) or len(t) < 4:
            raise ValueError("trajectory file: need at least 4 samples of t and (x, y, theta)")
        if np.any(np.diff(t) <= 0):
            raise ValueError("trajectory file: t must be increasing")
        self._spline = CubicSpline(t - t[0], pose, axis=0)
        self._d1, self._d2 = self._spline.derivative(1), self._spline.derivative(2)
        self.speed = float(speed)
        self._span = float(t[-1] - t[0])

    @property
    def duration(self) -> float:
        return self._span / self.speed

    def pose(self, t):
        return self._spline(np.asarray(t, float) * self.speed)

    def velocity(self, t):
        return self._d1(np.asarray(t, float) * self.speed) * self.speed

    def acceleration(self, t):
        return self._d2(np.asarray(t, float) * self.speed) * self.speed ** 2


def read_trajectory_file(path: str) -> dict:
    """{'t': (T,), 'pose': (T, 3)} from a CSV (header t,x,y,theta) or an NPZ (arrays t and pose)."""
    if path.endswith(".npz"):
        d = np.load(path)
        return {"t": np.asarray(d["t"], float), "pose": np.asarray(d["pose"], float)}
    data = np.genfromtxt(path, delimiter=",", names=True)
    names = [n.lower() for n in data.dtype.names]
    try:
        cols = [data.dtype.names[names.index(c)] for c in ("t", "x", "y", "theta")]
    except ValueError:
        raise ValueError(f"{path}: a trajectory CSV needs the columns t, x, y, theta") from None
    return {"t": np.asarray(data[cols[0]], float), "pose": np.stack([data[c] for c in cols[1:]], axis=1)}


def trajectory_for(params: dict, resources: dict):
    from allocator.trajectory import PaperTrajectory

    if params["trajectory"] is None:
        return PaperTrajectory(params["speed"]), ("paper", params["speed"])
    sha = params["trajectory"]["sha256"]
    data = resources.get(sha) if resources else None
    if data is None:  # in-process, or a worker that shares the file system
        data = read_trajectory_file(params["trajectory"]["path"])
    return SampledTrajectory(data["t"], data["pose"], params["speed"]), ("file", sha, params["speed"])


def states_for(robot, params: dict, resources: dict):
    """The trajectory's states for this robot, by allocator.trajectory.trajectory_states. The caster ODE
    depends on the geometry (x, y, offset) only and is solved once per process per geometry and trajectory
    (allocator.trajectory.caster_steering); the rest (twist, joint velocities, wrench) is evaluated for this
    robot."""
    from allocator.trajectory import caster_steering, sample_times, trajectory_states

    traj, tkey = trajectory_for(params, resources)
    duration = traj.duration if params["duration"] is None else min(float(params["duration"]), traj.duration)
    times = sample_times(traj, float(params["step"]), duration)
    if len(times) < 2:
        raise ValueError("the trajectory has fewer than 2 steps")
    geometry = (tuple(robot.x), tuple(robot.y), tuple(robot.offset))

    def ode():
        STATS["odes_solved"] += 1
        return caster_steering(robot, traj, times)

    steering = _cached(_STEERING, (geometry, tkey, len(times), float(params["step"])), ode)
    return trajectory_states(robot, traj, times=times, steering=steering)


def _trapezoid(y, t):
    y = np.asarray(y, float)
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def run_trajectory(params: dict, resources: dict | None = None) -> dict:
    """Step one Allocator over the task's trajectory (all at once by Allocator.step_batch where the backend
    solves batches: the dual backend); the row's metrics (and the per-step series under '_series' for
    in-process checks)."""
    from allocator import Allocator, BackendFailure
    from allocator.energy import power_split
    from allocator.schemes import scheme1, scheme2

    robot = robot_for(params["robot"])
    st = states_for(robot, params, resources or {})
    alloc = Allocator(robot, params["criterion"], params["backend"], **params["options"])
    fallbacks = [Allocator(robot, params["criterion"], b, **params["options"]) for b in params["fallback"]]
    T, m = len(st.time), robot.m
    tau = np.empty((T, m))
    lower, upper = np.empty((T, m)), np.empty((T, m))
    power = np.empty(T)
    unalloc = np.zeros(T)
    saturated = fallback_steps = unconverged = 0
    solve_ms, iters, have_iters = 0.0, 0, False
    batch = None
    if alloc.solves_batches:  # the trajectory's states at once (their optima do not depend on the order)
        try:
            batch = alloc.step_batch(st.steering, st.wrench, st.joint_velocity)
        except BackendFailure:
            if not fallbacks:
                raise
    if batch is not None:
        tau[:], lower[:], upper[:] = batch.torques, batch.lower, batch.upper
        power[:] = [power_split(t, q, robot.kappa_a, robot.kappa_b).total for t, q in zip(tau, st.joint_velocity)]
        solve_ms = batch.solve_time_ms
        iters, have_iters = int(batch.iterations[batch.iterations >= 0].sum()), bool((batch.iterations >= 0).any())
        hit = batch.status == "saturated"
        saturated = int(hit.sum())
        unalloc[hit] = np.linalg.norm(batch.unallocated_wrench[hit], axis=1)
    for k in range(T if batch is None else 0):
        phi, F, qd = st.steering[k], st.wrench[k], st.joint_velocity[k]
        try:
            res = alloc.step(phi, F, qd)
        except BackendFailure:
            if not fallbacks:
                raise
            res, last = None, None
            for fb in fallbacks:
                try:
                    res = fb.step(phi, F, qd, warm_start=alloc._previous)
                    break
                except BackendFailure as exc:
                    last = exc
            if res is None:
                raise last from None
            fallback_steps += 1
            alloc._previous = res.torques  # the primary backend goes on from the step's answer
        tau[k], lower[k], upper[k] = res.torques, res.lower, res.upper
        power[k] = res.power.total
        solve_ms += res.solve_time_ms
        if res.iterations is not None:
            iters += int(res.iterations)
            have_iters = True
        unconverged += not res.converged  # stopped at its iteration or time cap
        if res.status == "saturated":
            saturated += 1
            if res.unallocated_wrench is not None:
                unalloc[k] = float(np.linalg.norm(res.unallocated_wrench))
    from allocator.energy import trajectory_energy
    from allocator.transmission import motor_rates

    qd_m = motor_rates(robot.transmission, st.joint_velocity)  # the motors' speeds (Eq. G1): energy is the motors'
    e = trajectory_energy(st.time, tau, qd_m, robot.kappa_a, robot.kappa_b, 0.0)
    limit = np.where(tau >= 0, upper, -lower)
    util = np.abs(tau) / limit
    row = {
        "energy_total_J": e.total, "energy_loss_J": e.loss, "energy_output_J": e.output,
        "util_peak": float(util.max()),
        "util_peak_rolling": float(util[:, 0::2].max()), "util_mean_rolling": float(util[:, 0::2].mean()),
        "util_peak_steering": float(util[:, 1::2].max()), "util_mean_steering": float(util[:, 1::2].mean()),
        "steps": T, "steps_saturated": saturated, "steps_fallback": fallback_steps,
        "steps_unconverged": unconverged,
        "unallocated_max": float(unalloc.max()), "unallocated_integral": _trapezoid(unalloc, st.time),
        "peak_positive_torque": float(tau.max()), "peak_negative_torque": float(tau.min()),
        "steps_over_limit": int(np.count_nonzero(((tau > upper + LIMIT_TOL) | (tau < lower - LIMIT_TOL)).any(1))),
        "solve_time_ms_total": solve_ms, "solve_time_ms_mean": solve_ms / T,
        "iterations_total": float(iters) if have_iters else float("nan"),
        "iterations_mean": iters / T if have_iters else float("nan"),
        "duration_s": float(st.time[-1]),
    }
    # the schemes on the motors' statics C_m = G C (Eq. G3): minimum-norm motor torques, and scheme 2 with each
    # motor's lever (Eq. G5); robot.motor_lever is robot.lever without a transmission
    refs = {"scheme1": lambda C, F: scheme1(C, F), "scheme2": lambda C, F: scheme2(C, F, robot.motor_lever)}
    for name in params.get("references") or []:
        if name not in refs:
            raise ValueError(f"references: unknown scheme {name!r}; expected scheme1, scheme2")
        rt = np.empty((T, m))
        for k in range(T):
            C = robot.constraint_matrix(st.steering[k])
            Fd = st.wrench[k]
            if robot.has_friction:
                Fd = Fd + C.T @ robot.joint_friction(st.joint_velocity[k])
            rt[k] = refs[name](C if robot.transmission is None else robot.transmission.motor_matrix(C), Fd)
        re_ = trajectory_energy(st.time, rt, qd_m, robot.kappa_a, robot.kappa_b, 0.0)
        over = (rt > upper + LIMIT_TOL) | (rt < lower - LIMIT_TOL)
        row.update({f"{name}_energy_total_J": re_.total, f"{name}_energy_loss_J": re_.loss,
                    f"{name}_peak_positive_torque": float(rt.max()), f"{name}_peak_negative_torque": float(rt.min()),
                    f"{name}_steps_over_limit": int(np.count_nonzero(over.any(axis=1)))})
    row["_series"] = {"time": st.time, "torques": tau, "power": power}
    return row


def run_task(task: dict, resources: dict | None = None) -> dict:
    """The row of one task ({'task_id', 'params', 'columns'}); an exception becomes the row's error."""
    t0 = time.perf_counter()
    row = {"task_id": task["task_id"], **task["columns"]}
    try:
        metrics = run_trajectory(task["params"], resources)
        metrics.pop("_series", None)
        row.update(metrics)
        row["error"] = None
    except Exception as exc:  # noqa: BLE001 - a task's failure is data: it goes into its row
        row.update({k: float("nan") for k in METRICS})
        row["error"] = f"{type(exc).__name__}: {exc}"
        row["traceback"] = traceback.format_exc(limit=6)
    row["task_time_s"] = time.perf_counter() - t0
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    row["params_json"] = json.dumps(task["params"], sort_keys=True, default=float)
    return row


def run_batch(tasks: list, resources: dict | None = None) -> list:
    """Rows of a batch of tasks, in order (the unit Dask schedules)."""
    return [run_task(t, resources) for t in tasks]
