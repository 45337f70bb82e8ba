"""The bodies of each PCW (docs/spec.md section 9): what the rigid-body dynamics (allocator.rigid) and the load split at
the contact points (allocator.loads) are computed from.

Per wheel, the description's `"bodies"` holds

- `caster`: the caster link (everything that steers but does not roll): `mass` (kg), `com` = [along, across]
  (m, in the caster frame: `along` the rolling direction e_i, `across` its left n_i, both from the steering
  axis) and `yaw_inertia` (kg m^2, about a vertical axis through the link's own mass centre);
- `wheel`: the wheel, its mass centre at the wheel centre p_i - b_i e_i: `mass`, `axle_inertia` (about its
  axle) and `yaw_inertia` (about a vertical axis through its centre);
- `rotor`: motor rotor (and gear) inertias acting on the joint rates: `rolling` on rho_dot, `steering` on
  phi_dot (kg m^2, reflected to the joint).

Omitted entries default to 0, except the wheel's inertias, which default to a uniform disc of the wheel's
radius: axle 1/2 m r^2, yaw 1/4 m r^2 (docs/model.md, "Rigid-body dynamics").

The paper's lumped parameters of docs/spec.md section 2 follow from the bodies (`lumped_parameters`): the PCW mass
m_c + m_w, I_r = axle + rolling rotor, and I_s = the caster and wheel about the steering axis + steering
rotor, so that `dynamics = "paper"` of a robot with bodies is the paper's model of the same robot.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import RobotDescriptionError
from .validation import MAX_MAGNITUDE, number

DYNAMICS_MODELS = ("paper", "rigid")  # docs/spec.md section 9; the model each name selects: allocator.robot.DYNAMICS
BODY_KEYS = {"caster": ("mass", "com", "yaw_inertia"), "wheel": ("mass", "axle_inertia", "yaw_inertia"),
             "rotor": ("rolling", "steering")}
MASS_TOL = 1e-9  # relative: a wheel's `mass` given beside its bodies must be their sum to this


@dataclass(frozen=True, eq=False)
class Bodies:
    """The bodies of every PCW as per-wheel arrays, shape (n,) (caster_com (n, 2)); read-only.

    caster_com is (along, across) in the caster frame from the steering axis; the wheel's mass centre is at
    the wheel centre, offset -b_i along e_i."""

    caster_mass: np.ndarray
    caster_com: np.ndarray
    caster_yaw_inertia: np.ndarray
    wheel_mass: np.ndarray
    wheel_axle_inertia: np.ndarray
    wheel_yaw_inertia: np.ndarray
    rotor_rolling: np.ndarray
    rotor_steering: np.ndarray

    def __post_init__(self) -> None:
        for value in vars(self).values():
            value.flags.writeable = False

    @property
    def pcw_mass(self) -> np.ndarray:
        """Mass of each PCW, caster link plus wheel (kg), shape (n,)."""
        return self.caster_mass + self.wheel_mass

    def wheel(self, i: int) -> dict:
        """Wheel i's bodies as the description's object (every default filled in)."""
        return {"caster": {"mass": float(self.caster_mass[i]), "com": [float(v) for v in self.caster_com[i]],
                           "yaw_inertia": float(self.caster_yaw_inertia[i])},
                "wheel": {"mass": float(self.wheel_mass[i]), "axle_inertia": float(self.wheel_axle_inertia[i]),
                          "yaw_inertia": float(self.wheel_yaw_inertia[i])},
                "rotor": {"rolling": float(self.rotor_rolling[i]), "steering": float(self.rotor_steering[i])}}


def _nonnegative(value: Any, field: str) -> float:
    return number(value, field, low=0.0, high=MAX_MAGNITUDE)


def _part(raw: Any, part: str, field: str) -> dict:
    """One body's object with its keys checked (None or absent: empty)."""
    if raw is None:
        return {}
    if not isinstance(raw, Mapping):
        raise RobotDescriptionError(field, f"must be an object with {list(BODY_KEYS[part])}")
    unknown = sorted(set(raw) - set(BODY_KEYS[part]))
    if unknown:
        raise RobotDescriptionError(f"{field}.{unknown[0]}", f"unknown field; expected one of {list(BODY_KEYS[part])}")
    return dict(raw)


def parse_wheel_bodies(raw: Any, radius: float, field: str) -> dict:
    """A wheel's `bodies` object validated, every default filled in (the description's form). Errors name the
    field, e.g. "wheels[2].bodies.caster.mass"."""
    if not isinstance(raw, Mapping):
        raise RobotDescriptionError(field, "must be an object with 'caster', 'wheel' and 'rotor'")
    unknown = sorted(set(raw) - set(BODY_KEYS))
    if unknown:
        raise RobotDescriptionError(f"{field}.{unknown[0]}", f"unknown field; expected one of {list(BODY_KEYS)}")
    caster = _part(raw.get("caster"), "caster", f"{field}.caster")
    wheel = _part(raw.get("wheel"), "wheel", f"{field}.wheel")
    rotor = _part(raw.get("rotor"), "rotor", f"{field}.rotor")
    com = caster.get("com", (0.0, 0.0))
    if not isinstance(com, (list, tuple, np.ndarray)) or len(com) != 2:
        raise RobotDescriptionError(f"{field}.caster.com", "must be [along, across] (m, in the caster frame)")
    com = [number(v, f"{field}.caster.com[{k}]", low=-1e3, high=1e3) for k, v in enumerate(com)]
    mw = _nonnegative(wheel.get("mass", 0.0), f"{field}.wheel.mass")
    axle = wheel.get("axle_inertia")
    yaw = wheel.get("yaw_inertia")
    return {
        "caster": {"mass": _nonnegative(caster.get("mass", 0.0), f"{field}.caster.mass"), "com": com,
                   "yaw_inertia": _nonnegative(caster.get("yaw_inertia", 0.0), f"{field}.caster.yaw_inertia")},
        "wheel": {"mass": mw,
                  "axle_inertia": 0.5 * mw * radius**2 if axle is None else _nonnegative(
                      axle, f"{field}.wheel.axle_inertia"),
                  "yaw_inertia": 0.25 * mw * radius**2 if yaw is None else _nonnegative(
                      yaw, f"{field}.wheel.yaw_inertia")},
        "rotor": {"rolling": _nonnegative(rotor.get("rolling", 0.0), f"{field}.rotor.rolling"),
                  "steering": _nonnegative(rotor.get("steering", 0.0), f"{field}.rotor.steering")},
    }


def lumped_parameters(bodies: Mapping, offset: float) -> dict:
    """The paper's per-PCW parameters of docs/spec.md section 2 from a wheel's (parsed) bodies: `mass` = m_c + m_w,
    `rolling_inertia` I_r = axle + rolling rotor, `steering_inertia` I_s = I_c + m_c |com|^2 + I_w,yaw
    + m_w b^2 + steering rotor (the caster and wheel about the steering axis)."""
    c, w, r = bodies["caster"], bodies["wheel"], bodies["rotor"]
    com2 = c["com"][0] ** 2 + c["com"][1] ** 2
    return {"mass": c["mass"] + w["mass"], "rolling_inertia": w["axle_inertia"] + r["rolling"],
            "steering_inertia": c["yaw_inertia"] + c["mass"] * com2 + w["yaw_inertia"] + w["mass"] * offset**2
            + r["steering"]}


def bodies_of(rows: list[dict]) -> Bodies:
    """The Bodies arrays of parsed per-wheel bodies objects (one per wheel, in wheel order)."""
    def col(part: str, key: str) -> np.ndarray:
        return np.array([row[part][key] for row in rows], dtype=float)

    return Bodies(caster_mass=col("caster", "mass"), caster_com=col("caster", "com").reshape(-1, 2),
                  caster_yaw_inertia=col("caster", "yaw_inertia"), wheel_mass=col("wheel", "mass"),
                  wheel_axle_inertia=col("wheel", "axle_inertia"), wheel_yaw_inertia=col("wheel", "yaw_inertia"),
                  rotor_rolling=col("rotor", "rolling"), rotor_steering=col("rotor", "steering"))


def caster_com_offset(bodies: Bodies, steering: np.ndarray) -> np.ndarray:
    """Each caster link's mass centre relative to its steering axis in the platform frame,
    d_c = along e_i + across n_i, shape (n, 2)."""
    c, s = np.cos(steering), np.sin(steering)
    a, q = bodies.caster_com[:, 0], bodies.caster_com[:, 1]
    return np.column_stack([a * c - q * s, a * s + q * c])


def wheel_centre_offset(offset: np.ndarray, steering: np.ndarray) -> np.ndarray:
    """Each wheel centre (and contact point) relative to its steering axis, d_w = -b_i e_i, shape (n, 2)."""
    return -offset[:, None] * np.column_stack([np.cos(steering), np.sin(steering)])
