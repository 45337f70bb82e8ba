"""Missions: named trajectories a robot is driven along (the paper's, Eq. 41, and the traction study's dash),
with the states a mission's steps are allocated at.

- ``paper``: docs/spec.md section 5's scenario, Eq. 41 sampled every 0.1 s (what `reproduce` runs), mass centre at
  the floor (the paper gives no height);
- ``dash``: docs/traction.md's scenario of our own: a diagonal dash of 1.6 m from rest to rest in 1.4 s while
  turning 90 degrees, sampled every 0.02 s, with the mass centre 0.5 m above the floor, where load transfer
  lifts a wheel at launch and at the stop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .trajectory import PAPER_STEP, PaperTrajectory, Trajectory, platform_twist

DASH = {"distance_m": 1.6, "time_s": 1.4, "turn_rad": math.pi / 2, "com_height_m": 0.5, "step_s": 0.02}
MISSION_MU = 0.6  # friction coefficient the missions' slips are judged at (the preset's rolling coefficient)


@dataclass(frozen=True)
class DashTrajectory:
    """From rest to rest: x and y each cover distance / sqrt(2) (a diagonal dash of `distance` m) and the heading
    turns by `turn` rad, all on half a period of Eq. 41's profile a (1 - cos(pi t / T)), t in [0, T]."""

    distance: float = 1.6
    time: float = 1.4
    turn: float = math.pi / 2

    @property
    def duration(self) -> float:
        return self.time

    @property
    def _amplitude(self) -> np.ndarray:
        half = self.distance / (2.0 * math.sqrt(2.0))
        return np.array([half, half, self.turn / 2.0])

    def pose(self, t: ArrayLike) -> np.ndarray:
        return self._amplitude * (1.0 - np.cos(math.pi * np.asarray(t, dtype=float)[..., None] / self.time))

    def velocity(self, t: ArrayLike) -> np.ndarray:
        w = math.pi / self.time
        return self._amplitude * w * np.sin(w * np.asarray(t, dtype=float)[..., None])

    def acceleration(self, t: ArrayLike) -> np.ndarray:
        w = math.pi / self.time
        return self._amplitude * w * w * np.cos(w * np.asarray(t, dtype=float)[..., None])

    @property
    def peak_acceleration(self) -> float:
        """|a| of the reference point at launch (m/s^2)."""
        w = math.pi / self.time
        return float(np.hypot(*self._amplitude[:2]) * w * w)


def body_acceleration(pose: np.ndarray, world_acceleration: np.ndarray) -> np.ndarray:
    """The reference point's acceleration in the body frame, R^T a_world, and omega_dot: circle traction's
    state `acceleration` (d/dt of the body-frame twist lacks the omega x v term)."""
    return platform_twist(pose, world_acceleration)


@dataclass(frozen=True)
class Mission:
    """A named trajectory, its sampling step (s) and the height of the robot's mass centre on it (m)."""

    name: str
    title: str
    trajectory: Trajectory
    step: float
    com_height: float


MISSIONS = {
    "paper": Mission("paper", "the paper's trajectory (Eq. 41, 0.1 s steps)", PaperTrajectory(), PAPER_STEP, 0.0),
    "dash": Mission("dash", f"diagonal dash, {DASH['distance_m']:g} m in {DASH['time_s']:g} s turning 90 deg, "
                    f"mass centre {DASH['com_height_m']:g} m high",
                    DashTrajectory(DASH["distance_m"], DASH["time_s"], DASH["turn_rad"]), DASH["step_s"],
                    DASH["com_height_m"]),
}
