"""Missions of `pcw-allocator simulate` (docs/twin.md): the paper's, the traction study's dash, or a file.

A mission is a trajectory (world pose, velocity and acceleration, analytic, over [0, duration]) and the robot
that drives it. A mission file (TOML or JSON) is one of:

    name = "my mission"            # optional
    robot = "paper-4pcw-rigid"     # optional: a preset, a URDF path or an inline description (table)
    [trajectory]
    kind = "paper"                 # Eq. 41;  speed = 13 (the speed factor k, default 1)
    kind = "dash"                  # the traction study's dash: distance (m), time (s), turn (rad)
    kind = "waypoints"             # from rest to rest through timed poses:
    time = [0, 2, 4]               #   s, increasing, from 0
    x = [0, 1, 1]                  #   m
    y = [0, 0, 1]                  #   m
    theta = [0, 0, 1.57]           #   rad (unwrapped: the heading turns through the values as given)

Waypoints are joined by a cubic spline clamped to zero velocity at both ends (scipy's CubicSpline), whose
first and second derivatives are the velocity and acceleration.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

MISSIONS = ("paper", "dash")
DASH_COM_HEIGHT = 0.5  # m: the traction study's dash (docs/traction.md)
DASH_HOLD = 1.0  # s at the goal after the dash: the stop the floor can give ends late (docs/twin.md, "The dash")
# the paper's robot with the mass split of docs/paper-4pcw.urdf (caster 3.4 kg on the steering axis, wheel
# 1.6 kg at its centre): the robot whose physics the twin simulates by default
DEFAULT_ROBOT = "paper-4pcw-rigid"


@dataclass(frozen=True)
class Waypoints:
    """A clamped cubic spline through timed world poses (module docstring)."""

    time: tuple[float, ...]
    poses: tuple[tuple[float, float, float], ...]

    def __post_init__(self) -> None:
        from scipy.interpolate import CubicSpline

        object.__setattr__(self, "_spline", CubicSpline(np.asarray(self.time), np.asarray(self.poses), axis=0,
                                                        bc_type="clamped"))

    @property
    def duration(self) -> float:
        return float(self.time[-1])

    def _at(self, t, nu: int) -> np.ndarray:
        t = np.clip(np.asarray(t, dtype=float), 0.0, self.duration)
        return self._spline(t, nu)  # type: ignore[attr-defined]

    def pose(self, t):
        return self._at(t, 0)

    def velocity(self, t):
        return self._at(t, 1)

    def acceleration(self, t):
        return self._at(t, 2)


@dataclass(frozen=True)
class Mission:
    name: str
    title: str
    trajectory: Any
    robot: Any  # a preset name, a URDF path, an inline description or a Robot
    hold: float = 0.0  # s at the last pose after the trajectory (the robot settles; `simulate --hold`)


def paper_mission(speed: float = 1.0, robot: Any = DEFAULT_ROBOT) -> Mission:
    from allocator.trajectory import PaperTrajectory

    if not speed > 0:
        raise ValueError(f"trajectory.speed: must be > 0, got {speed}")
    name = "paper" if speed == 1.0 else f"paper_k{speed:g}"
    return Mission(name, f"the paper's trajectory (Eq. 41), k = {speed:g}", PaperTrajectory(speed), robot)


def dash_mission(robot: Any = None, distance: float | None = None, time: float | None = None,
                 turn: float | None = None) -> Mission:
    """The traction study's dash, on its robot (circle traction, mu 0.6, mass centre 0.5 m high; the bodies of
    DEFAULT_ROBOT) unless a robot is given."""
    from .traction_study import DASH, DashTrajectory, study_robot

    tr = DashTrajectory(DASH["distance_m"] if distance is None else float(distance),
                        DASH["time_s"] if time is None else float(time),
                        DASH["turn_rad"] if turn is None else float(turn))
    if robot is None:
        robot = study_robot("circle", DASH_COM_HEIGHT, base=DEFAULT_ROBOT)
    return Mission("dash", f"diagonal dash {tr.distance:g} m in {tr.time:g} s, turning {math.degrees(tr.turn):.4g} deg",
                   tr, robot, DASH_HOLD)


def _numbers(raw: dict, key: str) -> list[float]:
    v = raw.get(key)
    if not isinstance(v, list) or not v or not all(isinstance(x, (int, float)) for x in v):
        raise ValueError(f"trajectory.{key}: must be a list of numbers")
    if not all(math.isfinite(x) for x in v):
        raise ValueError(f"trajectory.{key}: must be finite")
    return [float(x) for x in v]


def waypoints(raw: dict) -> Waypoints:
    t = _numbers(raw, "time")
    cols = [_numbers(raw, k) for k in ("x", "y", "theta")]
    for k, c in zip(("x", "y", "theta"), cols):
        if len(c) != len(t):
            raise ValueError(f"trajectory.{k}: must have {len(t)} values (one per time), got {len(c)}")
    if len(t) < 2:
        raise ValueError("trajectory.time: at least 2 waypoints")
    if t[0] != 0.0 or any(b <= a for a, b in zip(t, t[1:])):
        raise ValueError("trajectory.time: must start at 0 and increase")
    return Waypoints(tuple(t), tuple(zip(*cols)))


def load_mission(path: str | Path) -> Mission:
    """A mission file (module docstring); errors name the entry."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"--mission {path}: no such file (or one of {list(MISSIONS)})")
    text = path.read_text()
    try:
        raw = json.loads(text) if path.suffix.lower() == ".json" else tomllib.loads(text)
    except (ValueError, tomllib.TOMLDecodeError) as e:
        raise ValueError(f"{path}: not a readable mission file: {e}") from None
    if not isinstance(raw, dict):
        raise ValueError(f"{path}: must be an object")
    unknown = set(raw) - {"name", "robot", "trajectory"}
    if unknown:
        raise ValueError(f"{path}: unknown entry {sorted(unknown)[0]!r}; expected name, robot, trajectory")
    tr = raw.get("trajectory")
    if not isinstance(tr, dict):
        raise ValueError(f"{path}: trajectory: a table with kind = paper | dash | waypoints is required")
    kind = tr.get("kind")
    robot = raw.get("robot")
    name = str(raw.get("name", path.stem))
    if kind == "paper":
        m = paper_mission(float(tr.get("speed", 1.0)), robot or DEFAULT_ROBOT)
    elif kind == "dash":
        m = dash_mission(robot, tr.get("distance"), tr.get("time"), tr.get("turn"))
    elif kind == "waypoints":
        w = waypoints(tr)
        m = Mission(name, f"{name}: {len(w.time)} waypoints over {w.duration:g} s", w, robot or DEFAULT_ROBOT)
    else:
        raise ValueError(f"{path}: trajectory.kind: must be one of paper, dash, waypoints; got {kind!r}")
    return Mission(name, m.title, m.trajectory, m.robot)


def mission(spec: str, speed: float = 1.0) -> Mission:
    """--mission: paper, dash or a file."""
    if spec == "paper":
        return paper_mission(speed)
    if spec == "dash":
        return dash_mission()
    return load_mission(spec)
