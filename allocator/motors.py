"""Motor torque-speed curves and copper loss (docs/model.md, "Motors"; issue 30).

A brushed (or field-oriented brushless) DC motor with torque constant k_t, back-EMF constant k_e and winding
resistance R, driven by a bridge from the supply voltage V, carries the current i = (u - k_e w) / R for an
applied voltage u in [-V, V] and gives the torque k_t i. Its torque at the shaft speed w is therefore bounded
by the two lines of the torque-speed diagram (Eq. M1),

    -tau_s (1 + w / w_0)  <=  tau  <=  tau_s (1 - w / w_0),   tau_s = k_t V / R (stall),  w_0 = V / k_e,

each clamped at zero (beyond the no-load speed the bridge can still coast: no current, no torque), and by
the rated (current-limited) torque of the motor section: the tighter wins. The copper loss is R i^2 =
(R / k_t^2) tau^2, the kappa_b of Eq. 21 on the motor's torque (Eq. M2); with only (tau_s, w_0) given it is
w_0 / tau_s, the same number when k_e = k_t (SI units, an ideal motor).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from .errors import RobotDescriptionError
from .validation import MAX_MAGNITUDE, number

# the two ways of giving a curve: the torque-speed diagram's ends, or the electrical data it follows from
MECHANICAL_FIELDS = {"stall_torque": "N m", "no_load_speed": "rad/s"}
ELECTRICAL_FIELDS = {"voltage": "V", "torque_constant": "N m/A", "back_emf_constant": "V s/rad",
                     "resistance": "Ohm"}


@dataclass(frozen=True)
class MotorCurve:
    """One motor's torque-speed line (Eq. M1) and, when its electrical data are known, its R and k_t."""

    stall_torque: float  # tau_s (N m)
    no_load_speed: float  # w_0 (rad/s)
    resistance: float | None = None  # R (Ohm)
    torque_constant: float | None = None  # k_t (N m/A)
    given: tuple = ()  # the description's fields, as given (what the full description shows)

    @property
    def copper_loss_coefficient(self) -> float:
        """kappa_b = R / k_t^2 (Eq. M2), or w_0 / tau_s (= R / (k_t k_e)) from the mechanical form."""
        if self.resistance is not None and self.torque_constant is not None:
            return copper_loss_coefficient(self.resistance, self.torque_constant)
        return self.no_load_speed / self.stall_torque


def copper_loss_coefficient(resistance: float, torque_constant: float) -> float:
    """Eq. M2: the copper loss R i^2 with i = tau / k_t is (R / k_t^2) tau^2."""
    return resistance / (torque_constant * torque_constant)


def parse_curve(value: object, field: str) -> MotorCurve | None:
    """A curve from the description (None: no curve), either {stall_torque, no_load_speed} or {voltage,
    torque_constant, back_emf_constant, resistance}; errors name the field."""
    if value is None:
        return None
    if not isinstance(value, Mapping):
        raise RobotDescriptionError(field, "must be an object: {stall_torque, no_load_speed} or {voltage, "
                                    "torque_constant, back_emf_constant, resistance}")
    keys = set(value)
    for form in (MECHANICAL_FIELDS, ELECTRICAL_FIELDS):
        if keys == set(form):
            v = {k: number(value[k], f"{field}.{k}", low=0.0, high=MAX_MAGNITUDE, low_open=True) for k in form}
            given = tuple((k, v[k]) for k in form)
            if form is MECHANICAL_FIELDS:
                return MotorCurve(v["stall_torque"], v["no_load_speed"], given=given)
            return MotorCurve(v["torque_constant"] * v["voltage"] / v["resistance"],
                              v["voltage"] / v["back_emf_constant"], v["resistance"], v["torque_constant"],
                              given=given)
    unknown = sorted(keys - set(MECHANICAL_FIELDS) - set(ELECTRICAL_FIELDS))
    if unknown:
        raise RobotDescriptionError(f"{field}.{unknown[0]}", f"unknown field; a curve is {sorted(MECHANICAL_FIELDS)} "
                                    f"or {sorted(ELECTRICAL_FIELDS)}")
    form = MECHANICAL_FIELDS if keys & set(MECHANICAL_FIELDS) else ELECTRICAL_FIELDS
    missing = sorted(set(form) - keys)
    if missing and not keys - set(form):
        raise RobotDescriptionError(f"{field}.{missing[0]}", f"is required with {sorted(keys)}")
    raise RobotDescriptionError(field, f"give either {sorted(MECHANICAL_FIELDS)} or {sorted(ELECTRICAL_FIELDS)}, "
                                f"not a mix (got {sorted(keys)})")


@dataclass(frozen=True, eq=False)
class MotorCurves:
    """The robot's torque-speed lines per motor (motor order = joint order per wheel); `has` marks the
    motors with a curve (the others keep their rated limit alone)."""

    has: np.ndarray  # (m,) bool
    stall_torque: np.ndarray  # (m,), tau_s where has, else 1 (unused)
    no_load_speed: np.ndarray  # (m,), w_0 where has, else 1 (unused)

    def limits(self, lower: np.ndarray, upper: np.ndarray,
               motor_speed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """[lower, upper] within the torque-speed lines at these motor speeds (Eq. M1)."""
        up_c, lo_c = speed_limits(self.stall_torque, self.no_load_speed, motor_speed)
        return (np.where(self.has, np.maximum(lower, lo_c), lower),
                np.where(self.has, np.minimum(upper, up_c), upper))


def speed_limits(stall_torque: np.ndarray, no_load_speed: np.ndarray,
                 speed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. M1: (upper, lower) = (tau_s (1 - w / w_0), -tau_s (1 + w / w_0)), each clamped at 0."""
    s = np.asarray(speed, dtype=float) / no_load_speed
    return np.maximum(stall_torque * (1.0 - s), 0.0), np.minimum(-stall_torque * (1.0 + s), 0.0)


def motor_curves(per_joint: list[MotorCurve | None]) -> MotorCurves | None:
    """MotorCurves of the robot's motors (None when no motor has a curve)."""
    if all(c is None for c in per_joint):
        return None
    has = np.array([c is not None for c in per_joint])
    stall = np.array([1.0 if c is None else c.stall_torque for c in per_joint])
    speed = np.array([1.0 if c is None else c.no_load_speed for c in per_joint])
    for a in (has, stall, speed):
        a.flags.writeable = False
    return MotorCurves(has, stall, speed)
