"""What the service's page (GET /ui) shows beside the allocators' answers: the paper's baselines (Scheme 1,
Eq. 28, and Scheme 2, Eq. 29) at a state, the missions' states, and a URDF read into an inline description.

Each is the library's own computation (allocator.schemes, allocator.missions, allocator.urdf) as JSON; the
errors are the service's (a 422 naming the field)."""

from __future__ import annotations

import functools
import tempfile
from pathlib import Path

import numpy as np

from allocator import AllocationInputError, Robot, load_robot
from allocator.energy import power_split
from allocator.missions import MISSION_MU, MISSIONS, body_acceleration
from allocator.schemes import contact_scaling, scheme1, scheme2
from allocator.trajectory import trajectory_states
from allocator.urdf import urdf_description

from .errors import InputError
from .models import BatchItem, State

SCHEMES = {  # name -> (equation, torques of C and F for a robot)
    "scheme1": ("Eq. 28", lambda robot, C, F: scheme1(C, F)),
    "scheme2": ("Eq. 29", lambda robot, C, F: scheme2(C, F, contact_scaling(robot))),
}


def _checked(fn, field: str):  # noqa: ANN202  (fn's value, or the library's error as one naming `field`)
    try:
        return fn()
    except AllocationInputError as e:
        raise InputError(field, e.message) from None


def beyond_limits(tau: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> list[int]:
    """Per joint: -1 below its lower limit, +1 above its upper limit, 0 within (a baseline ignores limits)."""
    return [(-1 if t < lo else 1 if t > up else 0) for t, lo, up in zip(tau.tolist(), lower.tolist(), upper.tolist())]


def scheme_item(robot: Robot, item: BatchItem, k: int) -> dict:
    """Scheme 1 and Scheme 2 at one item of POST /v1/schemes (`schemes_at`)."""
    return schemes_at(robot, item.state, item.wrench, f"items[{k}].state", tuple(SCHEMES))


def schemes_at(robot: Robot, st: State, wrench: list[float], where: str, names: tuple[str, ...]) -> dict:
    """The baselines `names` (of SCHEMES) at one state: torques, exact power (when the joint velocities are
    known), the wrench residual, the robot's limits at that velocity and which joints the baseline drives
    beyond them. Errors name the state's fields under `where`."""
    if st.joint_velocity is not None and st.twist is not None:
        raise InputError(where, "give joint_velocity or twist, not both")
    C = _checked(lambda: robot.constraint_matrix(st.steering), f"{where}.steering")
    qd = None
    if st.twist is not None:
        qd = C @ np.asarray(st.twist, dtype=float)
    elif st.joint_velocity is not None:
        qd = _checked(lambda: robot._per_joint(st.joint_velocity, "joint_velocity"), f"{where}.joint_velocity")
    F = np.asarray(wrench, dtype=float)
    lower, upper = robot.torque_limits(qd)
    gear = robot.transmission
    if gear is not None:  # the baselines on the motors (Eq. G3): C_m = G C, q_dot_m = G q_dot, motor limits
        C, qd = gear.motor_matrix(C), None if qd is None else gear.motor_velocity(qd)
    out = {}
    for name in names:
        equation, torques = SCHEMES[name]
        tau = np.asarray(torques(robot, C, F), dtype=float)
        flags = beyond_limits(tau, lower, upper)
        d: dict = {"equation": equation, "torques": tau.tolist(),
                   "wrench_residual": float(np.abs(C.T @ tau - F).max()), "beyond_limits": flags,
                   "within_limits": not any(flags), "limits": {"lower": lower.tolist(), "upper": upper.tolist()},
                   "joint_torques": None, "power": None}  # the fields of routers/explain.SchemeResult, all
        if gear is not None:
            d["joint_torques"] = gear.joint_torques(tau).tolist()
        if qd is not None:
            p = power_split(tau, qd, robot.kappa_a, robot.kappa_b, 0.0)
            d["power"] = {"output": float(p.output), "loss": float(p.loss), "total": float(p.total)}
        out[name] = d
    return out


def mission_robot_description(name: str) -> dict:
    """The robot a mission is driven with: paper-4pcw with the mission's mass-centre height."""
    from allocator.presets import preset

    mission = MISSIONS[name]
    desc = dict(preset("paper-4pcw"))
    desc["platform"] = dict(desc["platform"], com_height=mission.com_height)
    return desc


@functools.lru_cache(maxsize=len(MISSIONS))
def mission_states(name: str) -> dict:
    """A mission's steps as plain JSON values (computed once per process): time, world pose, platform twist,
    body-frame acceleration, steering, joint velocities, required wrench, and the normal forces with load
    transfer at MISSION_MU (against which the page judges a slip, ||f_i|| > mu N_i)."""
    mission = MISSIONS[name]
    desc = mission_robot_description(name)
    robot = load_robot(desc)
    states = trajectory_states(robot, mission.trajectory, step=mission.step)
    acc = body_acceleration(states.pose, mission.trajectory.acceleration(states.time))
    circle = load_robot({**desc, "traction": {**desc.get("traction", {}), "model": "circle", "mu": MISSION_MU}})
    normal = np.array([circle.normal_forces(acceleration=a)[0] for a in acc])
    return {"name": name, "title": mission.title, "step": mission.step, "steps": len(states.time),
            "robot": desc, "mu": MISSION_MU, "time": states.time.tolist(), "pose": states.pose.tolist(),
            "twist": states.twist.tolist(), "acceleration": acc.tolist(), "steering": states.steering.tolist(),
            "joint_velocity": states.joint_velocity.tolist(), "wrench": states.wrench.tolist(),
            "normal_forces": normal.tolist()}


def urdf_field(field: str) -> str:
    """The request field an error of the URDF reader or the robot's checks is about: `options.<entry>` for
    the side file's entries, else `urdf` (the geometry and inertias come from the URDF's text)."""
    from allocator.urdf import SIDE_KEYS

    if field.startswith("side_file."):
        return "options." + field.split(".", 1)[1]
    head = field.split(".", 1)[0].split("[", 1)[0]
    if head in SIDE_KEYS or head == "options":
        return field if head == "options" else "options." + field
    return "urdf"


def urdf_to_description(text: str, options: dict | None) -> dict:
    """The inline description of a URDF's text (allocator.urdf: geometry and inertias from the URDF, the
    rest, motor and energy at least, from `options`: the side file's entries), checked by building it."""
    with tempfile.TemporaryDirectory(prefix="pcw-urdf-") as tmp:
        path = Path(tmp) / "robot.urdf"
        path.write_text(text)
        try:
            desc = urdf_description(path, options or {})
            load_robot(desc)
        except AllocationInputError as e:
            field = urdf_field(e.field)
            message = e.message.replace(repr(str(path)), "the URDF").replace(str(path), "the URDF")
            if field == "urdf" and e.field not in ("robot", "side_file"):
                message = f"{e.field}: {message}"
            raise InputError(field, message) from None
    return desc
