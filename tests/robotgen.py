"""Random robot descriptions for tests."""

from __future__ import annotations

import numpy as np


def random_description(rng: np.random.Generator, n: int | None = None, *, massless=False, com=None) -> dict:
    """A random valid robot: n PCWs spread around a circle with jitter, random radii and offsets."""
    n = int(rng.integers(2, 9)) if n is None else n
    angles = np.sort(rng.uniform(0, 2 * np.pi, n)) + np.arange(n) * 1e-2
    radius = rng.uniform(0.2, 0.6)
    wheels = []
    for k in range(n):
        rad = radius * rng.uniform(0.6, 1.0)
        wheels.append({
            "x": float(rad * np.cos(angles[k])), "y": float(rad * np.sin(angles[k])),
            "radius": float(rng.uniform(0.03, 0.1)), "offset": float(rng.uniform(0.02, 0.08)),
            "mass": 0.0 if massless else float(rng.uniform(1, 6)),
            "rolling_inertia": 0.0 if massless else float(rng.uniform(1e-3, 5e-3)),
            "steering_inertia": 0.0 if massless else float(rng.uniform(2e-3, 2e-2)),
        })
    platform = {"mass": float(rng.uniform(20, 80)), "inertia": float(rng.uniform(1, 5))}
    if com is not None:
        platform["com"] = list(com)
    # explicit limits so that odd geometries (mass centre near a support edge) stay valid
    m = 2 * n
    return {"name": "random", "wheels": wheels, "platform": platform,
            "limits": {"lower": [-5.0] * m, "upper": [5.0] * m}}


def random_case(seed: int, robot, scale: float = 3.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Steering, wrench and joint velocities of one random control step of `robot` (torques of a few N m)."""
    rng = np.random.default_rng(seed)
    steering = rng.uniform(-np.pi, np.pi, robot.n)
    wrench = rng.normal(size=3) * np.array([scale * 20, scale * 20, scale * 5])
    qd = rng.normal(size=robot.m) * 3.0
    return steering, wrench, qd
