"""Robot description, validation and per-step model evaluation.

A Robot is built once (validated, arrays laid out in joint order) and then evaluated at every control step
through small vectorised functions of allocator.kinematics, allocator.dynamics and allocator.limits.
"""

from __future__ import annotations

import functools
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from . import dynamics, kinematics, loads, rigid, traction
from . import transmission as transmission_module
from .bodies import DYNAMICS_MODELS, MASS_TOL, Bodies, bodies_of, lumped_parameters, parse_wheel_bodies
from .compiled import kernel, kernel_arrays
from .energy import ROLLING_KAPPA_A, ROLLING_KAPPA_B, STEERING_KAPPA_A, STEERING_KAPPA_B
from .errors import RobotDescriptionError
from .motors import MotorCurves, motor_curves, parse_curve
from .presets import PRESETS, preset
from .transmission import Transmission, build_transmission, parse_transmission
from .validation import MAX_MAGNITUDE, MIN_LENGTH, number
from .validation import finite_vector as _vector_of

traction_module = traction

GRAVITY = 9.81
MIN_WHEEL_SEPARATION = 1e-3  # m: steering axes closer than this are "on top of each other"

# Defaults for what an inline description may leave out (documented in docs/model.md).
WHEEL_DEFAULTS = {"mass": 0.0, "rolling_inertia": None, "steering_inertia": None}
PLATFORM_DEFAULTS = {"inertia": None, "com": (0.0, 0.0), "com_height": 0.0}
MOTOR_DEFAULTS = {"rolling_torque": 6.0, "steering_torque": 8.0}
MOTOR_CURVES = ("rolling_curve", "steering_curve")  # optional torque-speed lines (allocator.motors)
TRACTION_DEFAULTS = {"rolling_coulomb": 0.6, "steering_coulomb": 0.5663, "viscous": 0.0, "model": "box",
                     "mu": None}
ENERGY_DEFAULTS = {
    "rolling_kappa_a": ROLLING_KAPPA_A,
    "rolling_kappa_b": ROLLING_KAPPA_B,
    "steering_kappa_a": STEERING_KAPPA_A,
    "steering_kappa_b": STEERING_KAPPA_B,
}
FRICTION_DEFAULTS = {"rolling_coulomb": 0.0, "rolling_viscous": 0.0, "steering_coulomb": 0.0,
                     "steering_viscous": 0.0}




def _number(value: Any, field: str, *, positive=False, nonnegative=False) -> float:
    """A description number: finite, at most MAX_MAGNITUDE in magnitude, > 0 or >= 0 where asked."""
    low = 0.0 if positive or nonnegative else -MAX_MAGNITUDE
    return number(value, field, low=low, high=MAX_MAGNITUDE, low_open=positive)


def _length(value: Any, field: str) -> float:
    """A wheel radius or caster offset: at least MIN_LENGTH (1/r and 1/b enter C)."""
    v = _number(value, field, positive=True)
    if v < MIN_LENGTH:
        raise RobotDescriptionError(field, f"must be at least {MIN_LENGTH:g} m, got {v:g}")
    return v


def _section(desc: Mapping, key: str, defaults: Mapping, field: str) -> dict:
    raw = desc.get(key, {}) if desc is not None else {}
    if raw is None:
        raw = {}
    if not isinstance(raw, Mapping):
        raise RobotDescriptionError(field, f"must be an object, got {type(raw).__name__}")
    unknown = set(raw) - set(defaults)
    if unknown:
        raise RobotDescriptionError(f"{field}.{sorted(unknown)[0]}",
                                    f"unknown field; expected one of {sorted(defaults)}")
    out = dict(defaults)
    out.update(raw)
    return out


def _vector(value, length: int, field: str) -> np.ndarray:
    if not isinstance(value, (list, tuple, np.ndarray)):
        raise RobotDescriptionError(field, f"must be a list of {length} numbers")
    if len(value) != length:
        raise RobotDescriptionError(field, f"must have {length} values, got {len(value)}")
    return np.array([_number(v, f"{field}[{k}]") for k, v in enumerate(value)])


@dataclass(frozen=True, eq=False)
class Robot:
    """A validated robot with n >= 2 PCWs: an immutable description plus the model's evaluation (kinematics,
    dynamics, limits). It holds no solver state and no lock, so any number of Allocators and threads share it.
    Per-wheel arrays have shape (n,), per-joint arrays (2n,); all are read-only."""

    name: str
    x: np.ndarray
    y: np.ndarray
    radius: np.ndarray
    offset: np.ndarray
    wheel_mass: np.ndarray
    rolling_inertia: np.ndarray
    steering_inertia: np.ndarray
    platform_mass: float
    platform_inertia: float
    com: tuple[float, float]
    motor_limit: np.ndarray  # per joint, symmetric motor torque limit (N m)
    traction_coulomb: np.ndarray  # per joint, friction coefficient of Eq. 33
    traction_viscous: float  # mu_v of Eq. 33 (s/m)
    kappa_a: np.ndarray  # per joint, Table 1
    kappa_b: np.ndarray
    friction_coulomb: np.ndarray  # per joint, Eq. 8
    friction_viscous: np.ndarray
    explicit_lower: np.ndarray | None
    explicit_upper: np.ndarray | None
    description: dict
    joint_names: tuple[str, ...] | None = None  # 2n names in joint order (e.g. a URDF's joints), or None
    traction_model: str = "box"  # "box" (Eq. 33) | "circle" (friction circles with load transfer, issue 15)
    mu: float = 0.0  # the circle's friction coefficient
    com_height: float = 0.0  # height of the mass centre above the ground (m): load transfer
    # issue 30: per wheel G (q_dot_m = G q_dot; None: every wheel direct) and the motors' torque-speed lines;
    # with either, the limits, energy coefficients and power are the motors' (allocator.transmission)
    transmission: Transmission | None = None
    motor_curves: MotorCurves | None = None
    dynamics: str = "paper"  # "paper" (docs/spec.md section 2) | "rigid" (the bodies' multibody dynamics, section 9)
    bodies: Bodies | None = None  # every PCW's bodies (allocator.bodies), or None when the wheels have none
    n: int = field(init=False)  # number of PCWs (fields, not properties: every control step reads them)
    m: int = field(init=False)  # number of joints, 2n
    joint_mass: np.ndarray = field(init=False)
    lever: np.ndarray = field(init=False)  # per joint: r_i for rolling, b_i for steering
    motor_lever: np.ndarray = field(init=False)  # per motor: torque per unit contact force (Eq. G5; lever if direct)
    normal_force: np.ndarray = field(init=False)  # per wheel (N)
    has_friction: bool = field(init=False)  # joint friction of Eq. 8 configured
    _joint_normal_force: np.ndarray = field(init=False, repr=False)  # normal_force per joint (Eq. 33)
    limits_depend_on_velocity: bool = field(init=False)  # Eq. 33's viscous traction term is non-zero
    limits_depend_on_steering: bool = field(init=False)  # rigid: the loads of Eq. 33 move with the contact points
    static_limits: tuple = field(init=False, repr=False)  # the limits at zero joint velocity (Eq. 33)
    geometry: np.ndarray = field(init=False, repr=False)  # rows (x, y, r, b), (4, n): what Eq. 4's kernel reads
    # the paper's load split (at the steering axes): A = [1; x; y], its least-norm split A^+, rank(A) == 3
    _balance: tuple = field(init=False, repr=False)
    # valid but implausible parameters (plausibility_warnings), reported with every result
    warnings: tuple[str, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        set_(self, "n", len(self.x))
        set_(self, "m", 2 * len(self.x))
        set_(self, "joint_mass", dynamics.joint_mass_diagonal(self.radius, self.wheel_mass,
                                                             self.rolling_inertia, self.steering_inertia))
        lever = np.empty(2 * self.n)
        lever[0::2], lever[1::2] = self.radius, self.offset
        set_(self, "lever", lever)
        set_(self, "motor_lever", lever if self.transmission is None else self.transmission.motor_lever)
        A = traction.balance_matrix(self.x, self.y)
        set_(self, "_balance", (A, traction.load_split_matrix(A), bool(np.linalg.matrix_rank(A) == 3)))
        set_(self, "limits_depend_on_steering", self.dynamics == "rigid" and self.explicit_lower is None)
        if self.dynamics == "rigid":  # at zero steering; rigid robots' loads move with the steering
            try:
                normal = self.static_normal_forces(np.zeros(self.n))
            except traction.TippingError:
                normal = np.zeros(self.n)  # build_robot says which wheel carries nothing
        else:
            normal = static_normal_forces(self.x, self.y, self.total_mass, self.total_com)
        set_(self, "normal_force", normal)
        set_(self, "_joint_normal_force", np.repeat(self.normal_force, 2))
        set_(self, "has_friction", bool(np.any(self.friction_coulomb) or np.any(self.friction_viscous)))
        set_(self, "limits_depend_on_velocity", self.explicit_lower is None and self.traction_model == "box"
             and (self.traction_viscous != 0 or self.motor_curves is not None))
        set_(self, "geometry", kinematics.wheel_geometry(self.x, self.y, self.radius, self.offset))
        lower, upper = self.torque_limits(None)
        set_(self, "static_limits", (lower, upper))
        set_(self, "warnings", plausibility_warnings(self.x, self.y, self.radius, self.offset, self.wheel_mass,
                                                     self.platform_mass))
        for f in fields(self):  # immutable: a Robot is shared by every Allocator and thread that uses it
            value = getattr(self, f.name)
            for arr in (value if isinstance(value, tuple) else (value,)):
                if isinstance(arr, np.ndarray):
                    arr.flags.writeable = False

    # --- sizes and totals -------------------------------------------------------------------------
    @property
    def total_mass(self) -> float:
        return float(self.platform_mass + self.wheel_mass.sum())

    @property
    def total_com(self) -> tuple[float, float]:
        """Mass centre of platform plus PCWs (the PCW masses taken at their steering axes)."""
        mt = self.total_mass
        cx = (self.platform_mass * self.com[0] + self.wheel_mass @ self.x) / mt
        cy = (self.platform_mass * self.com[1] + self.wheel_mass @ self.y) / mt
        return float(cx), float(cy)

    # --- kinematics ------------------------------------------------------------------------------
    def constraint_matrix(self, steering) -> np.ndarray:
        """C (Eqs. 4-5), shape (2n, 3), docs/spec.md section 1's convention."""
        return self.constraint_matrix_of(self._steering(steering))

    def constraint_matrix_of(self, phi: np.ndarray) -> np.ndarray:
        """C for steering angles already checked (the per-step path), by the compiled Eq. 4 of every wheel."""
        C = np.empty((self.m, 3))
        kinematics.constraint_matrix_into(self.geometry, phi, C)
        return C

    def constraint_matrices_of(self, phi: np.ndarray) -> np.ndarray:
        """C of N states at once, shape (N, 2n, 3), from steering angles already checked, shape (N, n)."""
        C = np.empty((phi.shape[0], self.m, 3))
        kinematics.constraint_matrices_into(self.geometry, np.ascontiguousarray(phi, dtype=float), C)
        return C

    def constraint_matrix_dot(self, steering, steering_rate) -> np.ndarray:
        """Cdot given steering rates, shape (2n, 3)."""
        return kinematics.constraint_matrix_dot(self.x, self.y, self.radius, self.offset,
                                                self._steering(steering),
                                                self._per_wheel(steering_rate, "steering_rate"))

    def steering_rates(self, steering, twist) -> np.ndarray:
        """Caster rates phidot implied by the twist (the caster ODE), shape (n,)."""
        return kinematics.steering_rates(self.x, self.y, self.offset, self._steering(steering),
                                         _vec3(twist, "twist"))

    def joint_velocity(self, steering, twist) -> np.ndarray:
        """qdot = C xdot (Eq. 5)."""
        return self.constraint_matrix(steering) @ _vec3(twist, "twist")

    def odometry(self, steering, joint_velocity) -> np.ndarray:
        """Least-squares twist from joint velocities."""
        return kinematics.odometry(self.constraint_matrix(steering),
                                   self._per_joint(joint_velocity, "joint_velocity"))

    # --- dynamics --------------------------------------------------------------------------------
    def mass_matrix(self, steering) -> np.ndarray:
        """Operational-space mass matrix Lambda(phi) of the robot's dynamics model: the paper's augmented
        object model (Eq. 11) or the rigid bodies' (allocator.rigid)."""
        return DYNAMICS[self.dynamics][0](self, self._steering(steering))

    def platform_mass_matrix(self) -> np.ndarray:
        return dynamics.platform_mass_matrix(self.platform_mass, self.platform_inertia, self.com)

    def bias_wrench(self, steering, twist) -> np.ndarray:
        """Coriolis and centrifugal wrench mu(phi, xdot) (Eq. 12, or the rigid bodies'); the steering rates
        follow from the twist."""
        return DYNAMICS[self.dynamics][1](self, self._steering(steering), _vec3(twist, "twist"))

    def required_wrench(self, steering, twist, acceleration) -> np.ndarray:
        """F = Lambda xddot + mu (Eq. 13): the wrench the PCWs must apply for this motion (xddot: the time
        derivative of the body-frame twist)."""
        return self.mass_matrix(steering) @ _vec3(acceleration, "acceleration") + self.bias_wrench(steering, twist)

    def joint_friction(self, joint_velocity) -> np.ndarray:
        """Friction torques tau_f(qdot) of Eq. 8 (zero unless configured)."""
        return dynamics.joint_friction(self._per_joint(joint_velocity, "joint_velocity"),
                                       self.friction_coulomb, self.friction_viscous)

    # --- limits (Eq. 33) ----------------------------------------------------------------------------
    def torque_limits(self, joint_velocity=None, steering=None) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper torque limits: explicit limits if given, else Eq. 33 (motor vs traction) with the
        static loads (at this steering for a rigid robot, whose loads move with the contact points; zero
        steering when not given). With a transmission or torque-speed curves, the motors' limits (Eqs. G4 and
        M1) at these joint velocities."""
        if self.traction_model == "circle":  # at rest: the base limits within the static circles' box
            qd = None if joint_velocity is None else self._per_joint(joint_velocity, "joint_velocity")
            lower, upper = self.base_limits(qd)
            return circle_box(lower, upper, self.mu * self._joint_normal_force_at(steering), self.motor_lever)
        if self.explicit_lower is not None:
            return self.explicit_lower.copy(), self.explicit_upper.copy()
        if joint_velocity is not None and not self.limits_depend_on_velocity:
            self._per_joint(joint_velocity, "joint_velocity")  # still checked
            joint_velocity = None
        qd = np.zeros(self.m) if joint_velocity is None else self._per_joint(joint_velocity, "joint_velocity")
        normal = self._joint_normal_force_at(steering)
        if self.transmission is None and self.motor_curves is None:
            return traction_limits(self.motor_limit, normal, self.traction_coulomb, self.traction_viscous,
                                   self.lever, qd)
        _, joint_bound = traction_limits(np.full(self.m, np.inf), normal, self.traction_coulomb,
                                         self.traction_viscous, self.lever, qd)
        return transmission_module.motor_limits(self.motor_limit, joint_bound, self.transmission,
                                                self.motor_curves, qd)

    def _joint_normal_force_at(self, steering) -> np.ndarray:
        """The static N per joint (Eq. 33): the robot's own, or a rigid robot's at this steering."""
        if steering is None or not self.limits_depend_on_steering:
            if steering is not None:
                self._steering(steering)  # still checked
            return self._joint_normal_force
        try:
            return np.repeat(self.static_normal_forces(self._steering(steering)), 2)
        except traction.TippingError as e:
            raise RobotDescriptionError("steering", f"at this steering the mass centre is outside the contact "
                                        f"points' support: the robot tips ({e})") from None

    def base_limits(self, joint_velocity: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Under circle traction, the limits before traction: explicit limits if given, else the motors' (at
        these joint velocities when the motors have torque-speed curves)."""
        if self.explicit_lower is not None:
            return self.explicit_lower.copy(), self.explicit_upper.copy()
        if self.motor_curves is not None:
            qd = np.zeros(self.m) if joint_velocity is None else joint_velocity
            return transmission_module.motor_limits(self.motor_limit, None, self.transmission, self.motor_curves, qd)
        return -self.motor_limit, self.motor_limit.copy()

    # --- traction: the load split (docs/model.md, Eqs. T1-T5; allocator.loads) ---------------------------
    def support(self, steering=None) -> tuple[tuple, tuple[float, float]]:
        """The load split's inputs at this steering: ((A, A^+, rank(A) == 3), mass centre (x, y)). paper: the
        supports at the steering axes, the PCW masses there (steering-independent); rigid: the supports at the
        contact points p_i - b_i e_i(phi_i), every body's mass where it is (zero steering when not given)."""
        if self.dynamics != "rigid":
            return self._balance, self.total_com
        phi = np.zeros(self.n) if steering is None else self._steering(steering)
        A, com = loads.rigid_support(self.x, self.y, self.offset, self.bodies,  # type: ignore[arg-type]
                                     self.platform_mass, self.com, phi)
        return (A, *loads.load_split(A)), com

    def static_normal_forces(self, steering=None) -> np.ndarray:
        """N per wheel at rest at this steering: the least-norm N >= 0 balancing the weight (Eq. T5 with no
        acceleration); raises traction.TippingError when none does."""
        balance, com = self.support(steering)
        b = traction.load_balance_rhs(self.total_mass, com, self.com_height, np.zeros(2))
        return traction.normal_forces(balance[0], balance[1], b, balance[2])[0]

    def normal_forces(self, acceleration=None, wrench=None, steering=None) -> tuple[np.ndarray, tuple]:
        """(N per wheel, lifted wheels) with load transfer (docs/model.md, Eqs. T1-T5): the platform's
        body-frame acceleration (a_x, a_y, omega_dot), or without it the wrench's force over the total mass
        (capped at mu g, see _wrench_normal_forces), or neither: at rest; at this steering for a rigid robot
        (see `support`). Raises traction.TippingError when no N >= 0 balances a given acceleration (the robot
        tips)."""
        balance, com = self.support(steering)
        if acceleration is not None:
            a = traction.com_acceleration(_vec3(acceleration, "acceleration"), com)
        elif wrench is not None:
            return self._wrench_normal_forces(balance, np.asarray(wrench, dtype=float)[:2] / self.total_mass, com)
        else:
            a = np.zeros(2)
        b = traction.load_balance_rhs(self.total_mass, com, self.com_height, a)
        return traction.normal_forces(balance[0], balance[1], b, balance[2])

    def _wrench_normal_forces(self, balance: tuple, a: np.ndarray,
                              com: tuple[float, float]) -> tuple[np.ndarray, tuple]:
        """N for the acceleration a wrench asks for, F / M, capped at what the floor can give: the total
        traction is at most mu M g, so |a| <= mu g (a wrench beyond it saturates; it does not accelerate the
        robot harder). If that still tips the robot (com_height > support half-width / mu), the largest
        acceleration along F that does not (bisection): the robot on the verge of tipping."""
        size = float(np.hypot(a[0], a[1]))
        cap = self.mu * traction.GRAVITY
        if size > cap:
            a = a * (cap / size)

        def at(scale):
            b = traction.load_balance_rhs(self.total_mass, com, self.com_height, scale * a)
            return traction.normal_forces(balance[0], balance[1], b, balance[2])
        try:
            return at(1.0)
        except traction.TippingError:
            lo, hi = 0.0, 1.0
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                try:
                    at(mid)
                    lo = mid
                except traction.TippingError:
                    hi = mid
            return at(lo)

    # --- helpers -----------------------------------------------------------------------------------
    def _steering(self, steering) -> np.ndarray:
        return self._per_wheel(steering, "steering")

    def _per_wheel(self, values, field_name) -> np.ndarray:
        return _vector_of(values, self.n, field_name)

    def _per_joint(self, values, field_name) -> np.ndarray:
        return _vector_of(values, self.m, field_name)

    def joint_labels(self) -> tuple[str, ...]:
        """The 2n joint names in joint order: the description's `joint_names` (a URDF's joint names), else
        rolling_1, steering_1, ..., rolling_n, steering_n."""
        return self.joint_names if self.joint_names is not None else default_joint_names(self.n)

    def by_joint_name(self, values) -> dict[str, float]:
        """Per-joint values (torques, joint_saturation, ...) keyed by joint name, in joint order."""
        v = self._per_joint(values, "values")
        return {name: float(x) for name, x in zip(self.joint_labels(), v)}

    def to_description(self) -> dict:
        """The full description, every default filled in (what GET /v1/robots/{name} shows)."""
        import copy
        return copy.deepcopy(self.description)


def _paper_mass_matrix(robot: Robot, phi: np.ndarray) -> np.ndarray:
    """docs/spec.md section 2: sum of Lambda_i = C_i^T M_i C_i (Eqs. 10-11) plus the platform's (Eq. 9)."""
    return dynamics.wheels_mass_matrix(robot.constraint_matrix_of(phi), robot.joint_mass) + robot.platform_mass_matrix()


def _paper_bias_wrench(robot: Robot, phi: np.ndarray, t: np.ndarray) -> np.ndarray:
    """docs/spec.md section 2: sum of mu_i = C_i^T M_i Cdot_i xdot (Eq. 12) plus the platform's (Eq. 9)."""
    C = kinematics.constraint_matrix(robot.x, robot.y, robot.radius, robot.offset, phi)
    Cdot = kinematics.constraint_matrix_dot(robot.x, robot.y, robot.radius, robot.offset, phi, (C @ t)[1::2])
    return (dynamics.wheels_bias_wrench(C, Cdot, robot.joint_mass, t)
            + dynamics.platform_bias_wrench(robot.platform_mass, robot.com, t))


def _rigid_terms(robot: Robot, phi: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return rigid.rigid_terms(robot.x, robot.y, robot.radius, robot.offset, robot.bodies,  # type: ignore[arg-type]
                             (robot.platform_mass, robot.platform_inertia, robot.com), phi, t)


_ZERO_TWIST = np.zeros(3)
_ZERO_TWIST.flags.writeable = False
# each dynamics model's (mass_matrix, bias_wrench) of (robot, checked steering[, checked twist])
DYNAMICS = {
    "paper": (_paper_mass_matrix, _paper_bias_wrench),
    "rigid": (lambda robot, phi: _rigid_terms(robot, phi, _ZERO_TWIST)[0],
              lambda robot, phi, t: _rigid_terms(robot, phi, t)[1]),
}


GRAM = 1e-3  # kg: masses below it are implausible for a PCW robot (a unit slip: g for kg)
HUGE = 10.0  # m: a length beyond it makes a robot tens of metres across (a unit slip: mm or cm for m)


def plausibility_warnings(x: np.ndarray, y: np.ndarray, radius: np.ndarray, offset: np.ndarray,
                          wheel_mass: np.ndarray, platform_mass: float) -> tuple[str, ...]:
    """Warnings about a valid but implausible robot (docs/spec.md section 9, "Warnings"): a wheel radius or
    caster offset larger than the platform (half the largest distance between two steering axes), masses
    below a gram, lengths beyond 10 m. Each names the field and the value; none changes an answer."""
    out = []
    pts = np.column_stack([x, y])
    half_span = 0.5 * float(np.max(np.linalg.norm(pts[:, None, :] - pts[None, :, :], axis=-1)))
    for i in range(len(x)):
        for name, v in (("radius", radius[i]), ("offset", offset[i])):
            if v > half_span:
                out.append(f"wheels[{i}].{name}: {v:g} m is larger than the platform (half the largest distance "
                           f"between two steering axes, {half_span:g} m); is it in m?")
            if v > HUGE:
                out.append(f"wheels[{i}].{name}: {v:g} m makes a robot tens of metres across; is it in m?")
        if max(abs(x[i]), abs(y[i])) > HUGE:
            out.append(f"wheels[{i}]: its steering axis at ({x[i]:g}, {y[i]:g}) m is more than {HUGE:g} m from "
                       "the reference point; are x and y in m?")
        if 0 < wheel_mass[i] < GRAM:
            out.append(f"wheels[{i}].mass: {wheel_mass[i]:g} kg is below a gram; is it in kg?")
    if platform_mass < GRAM:
        out.append(f"platform.mass: {platform_mass:g} kg is below a gram; is it in kg?")
    return tuple(out)


def default_joint_names(n: int) -> tuple[str, ...]:
    """rolling_1, steering_1, ..., rolling_n, steering_n (docs/spec.md section 1's joint order, 1-based wheels)."""
    return tuple(f"{kind}_{i + 1}" for i in range(n) for kind in ("rolling", "steering"))


def _joint_names(value, m: int) -> tuple[str, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != m:
        raise RobotDescriptionError("joint_names", f"must be a list of {m} joint names (joint order rho_1, "
                                    f"phi_1, ..., rho_n, phi_n)")
    for k, name in enumerate(value):
        if not isinstance(name, str) or not name.strip():
            raise RobotDescriptionError(f"joint_names[{k}]", f"must be a non-empty string, got {name!r}")
    dup = sorted({x for x in value if list(value).count(x) > 1})
    if dup:
        raise RobotDescriptionError("joint_names", f"names must be unique; repeated: {dup}")
    return tuple(value)


def _vec3(values, field_name) -> np.ndarray:
    return _vector_of(values, 3, field_name)


def static_normal_forces(x, y, total_mass, com) -> np.ndarray:
    """Ground normal force per wheel at rest: the least-norm N >= 0 with sum N = m g and moments about com.

    Exact for three non-collinear wheels; for more wheels the least-norm (evenly shared) solution.
    """
    A = np.vstack([np.ones_like(x), x, y])
    b = total_mass * GRAVITY * np.array([1.0, com[0], com[1]])
    N, *_ = np.linalg.lstsq(A, b, rcond=None)
    return np.maximum(N, 0.0)


def traction_limits(motor_limit: np.ndarray, normal_force: np.ndarray, coulomb: np.ndarray, viscous: np.ndarray,
                    lever: np.ndarray, joint_velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 33: tau_max = min(motor, traction), tau_min = max(-motor, -traction), per joint (traction_limits_into)."""
    m = np.shape(motor_limit)[0]
    arrays = kernel_arrays(*(np.broadcast_to(np.asarray(v, dtype=float), (m,))
                             for v in (motor_limit, normal_force, coulomb, lever, joint_velocity)))
    lower, upper = np.empty(m), np.empty(m)
    traction_limits_into(*arrays, float(viscous), lower, upper)
    return lower, upper


@kernel
def traction_limits_into(motor_limit: np.ndarray, normal_force: np.ndarray, coulomb: np.ndarray,
                         lever: np.ndarray, joint_velocity: np.ndarray, viscous: float, lower: np.ndarray,
                         upper: np.ndarray) -> None:
    """Eq. 33 into (lower, upper): traction = N (mu_c + mu_v |v_c|) * lever, with the contact speed v_c = lever *
    |qdot| and the lever r_i for rolling joints, b_i for steering joints (a contact force becomes a joint torque
    through it); upper = min(motor, traction), lower = -upper."""
    for j in range(motor_limit.shape[0]):
        speed = lever[j] * abs(joint_velocity[j])
        t = normal_force[j] * (coulomb[j] + viscous * speed) * lever[j]
        upper[j] = min(motor_limit[j], t)
        lower[j] = -upper[j]


def circle_box(lower: np.ndarray, upper: np.ndarray, joint_bound: np.ndarray,
               lever: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The box the friction circles imply, |tau_j| <= mu N_i lever_j (Eq. 33 with mu), within [lower, upper]:
    the circle lies inside it, so adding it changes no feasible set and gives the box-only steps (polish,
    saturation's start, barrier criteria) the right limits."""
    t = joint_bound * lever
    return np.maximum(lower, -t), np.minimum(upper, t)


def load_robot(name_or_dict: Robot | str | Mapping) -> Robot:
    """A Robot from a preset name (docs/spec.md section 5), an inline description (docs/spec.md section 6), or
    the path of a URDF file (`*.urdf`, read by allocator.urdf with its side file; docs/urdf.md)."""
    if isinstance(name_or_dict, Robot):
        return name_or_dict
    if isinstance(name_or_dict, os.PathLike) or (isinstance(name_or_dict, str)
                                                 and name_or_dict.lower().endswith(".urdf")):
        from .urdf import load_urdf  # yourdfpy, an optional dependency, is imported only here

        return load_urdf(name_or_dict)
    if isinstance(name_or_dict, str):
        if name_or_dict not in PRESETS:
            raise RobotDescriptionError("robot", f"unknown preset {name_or_dict!r}; presets: {sorted(PRESETS)}")
        return preset_robot(name_or_dict)
    if isinstance(name_or_dict, Mapping):
        return build_robot(dict(name_or_dict))
    raise RobotDescriptionError("robot", "must be a preset name or a robot description object")


@functools.cache
def preset_robot(name: str) -> Robot:
    """The preset's Robot, built once per process (a Robot is immutable, so every caller may share it)."""
    return build_robot(preset(name))


def build_robot(desc: Mapping) -> Robot:
    """Validate a robot description and lay it out in joint order. Errors name the field."""
    known = {"name", "description", "wheels", "platform", "motor", "traction", "energy", "friction", "limits",
             "joint_names", "dynamics"}
    unknown = set(desc) - known
    if unknown:
        raise RobotDescriptionError(sorted(unknown)[0], f"unknown field; expected one of {sorted(known)}")
    wheels = desc.get("wheels")
    if not isinstance(wheels, (list, tuple)):
        raise RobotDescriptionError("wheels", "must be a list of wheel objects")
    if len(wheels) < 2:
        raise RobotDescriptionError("wheels", f"at least 2 PCWs are needed, got {len(wheels)}")
    wheel_keys = {"x", "y", "radius", "offset", "bodies", "transmission", *WHEEL_DEFAULTS}
    rows = []
    gears = []
    for i, w in enumerate(wheels):
        f = f"wheels[{i}]"
        if not isinstance(w, Mapping):
            raise RobotDescriptionError(f, "must be an object")
        unknown = set(w) - wheel_keys
        if unknown:
            raise RobotDescriptionError(f"{f}.{sorted(unknown)[0]}", f"unknown field; expected {sorted(wheel_keys)}")
        for key in ("x", "y", "radius", "offset"):
            if key not in w:
                raise RobotDescriptionError(f"{f}.{key}", "is required")
        r = _length(w["radius"], f"{f}.radius")
        b = _length(w["offset"], f"{f}.offset")
        bodies = None if w.get("bodies") is None else parse_wheel_bodies(w["bodies"], r, f"{f}.bodies")
        lumped = {} if bodies is None else lumped_parameters(bodies, b)  # the paper's parameters of the bodies
        mass = _number(w.get("mass", lumped.get("mass", 0.0)), f"{f}.mass", nonnegative=True)
        if bodies is not None and abs(mass - lumped["mass"]) > MASS_TOL * max(1.0, mass):
            raise RobotDescriptionError(f"{f}.mass", f"is {mass:g} kg but the bodies weigh {lumped['mass']:g} kg "
                                        f"(caster + wheel): leave it out or make them agree")
        ir = w.get("rolling_inertia", lumped.get("rolling_inertia"))
        ir = 0.4 * mass * r * r if ir is None else _number(ir, f"{f}.rolling_inertia", nonnegative=True)
        is_ = w.get("steering_inertia", lumped.get("steering_inertia"))
        is_ = mass * b * b if is_ is None else _number(is_, f"{f}.steering_inertia", nonnegative=True)
        row = {"x": _number(w["x"], f"{f}.x"), "y": _number(w["y"], f"{f}.y"), "radius": r,
               "offset": b, "mass": mass, "rolling_inertia": ir, "steering_inertia": is_}
        if bodies is not None:
            row["bodies"] = bodies
        rows.append(row)
        gear = parse_transmission(w.get("transmission"), f"{f}.transmission")
        gears.append(None if gear is None else gear[0])
        if gear is not None:
            row["transmission"] = gear[1]
    n = len(rows)
    x = np.array([w["x"] for w in rows])
    y = np.array([w["y"] for w in rows])
    for i in range(n):
        for j in range(i):
            if math.hypot(x[i] - x[j], y[i] - y[j]) < MIN_WHEEL_SEPARATION:
                raise RobotDescriptionError(f"wheels[{i}]", f"steering axis coincides with wheels[{j}] "
                                            f"(closer than {MIN_WHEEL_SEPARATION} m)")

    platform = _section(desc, "platform", {"mass": None, **PLATFORM_DEFAULTS}, "platform")
    if platform["mass"] is None:
        raise RobotDescriptionError("platform.mass", "is required")
    pm = _number(platform["mass"], "platform.mass", positive=True)
    com_height = _number(platform["com_height"], "platform.com_height", nonnegative=True)
    com = _vector(platform["com"], 2, "platform.com")
    if platform["inertia"] is None:
        # a uniform plate spanning the wheels' bounding box
        lx, ly = np.ptp(x), np.ptp(y)
        platform["inertia"] = pm * (lx * lx + ly * ly) / 12.0
    pi = _number(platform["inertia"], "platform.inertia", nonnegative=True)

    motor = _section(desc, "motor", {**MOTOR_DEFAULTS, **dict.fromkeys(MOTOR_CURVES)}, "motor")
    mr = _number(motor["rolling_torque"], "motor.rolling_torque", positive=True)
    ms = _number(motor["steering_torque"], "motor.steering_torque", positive=True)
    curves = {key: parse_curve(motor[key], f"motor.{key}") for key in MOTOR_CURVES}
    traction = _section(desc, "traction", TRACTION_DEFAULTS, "traction")
    tr = _number(traction["rolling_coulomb"], "traction.rolling_coulomb", positive=True)
    ts = _number(traction["steering_coulomb"], "traction.steering_coulomb", positive=True)
    tv = _number(traction["viscous"], "traction.viscous", nonnegative=True)
    model = traction["model"]
    if model not in traction_module.TRACTION_MODELS:
        raise RobotDescriptionError("traction.model", f"unknown model {model!r}; models: "
                                    f"{list(traction_module.TRACTION_MODELS)}")
    mu = traction["mu"]
    if mu is not None:
        mu = _number(mu, "traction.mu", positive=True)
    elif model == "circle":
        raise RobotDescriptionError("traction.mu", "is required with traction.model = 'circle'")
    energy = _section(desc, "energy", ENERGY_DEFAULTS, "energy")
    for side in ("rolling", "steering"):  # kappa_b = "motor": the copper loss of the motor's data (Eq. M2)
        key = f"{side}_kappa_b"
        if isinstance(energy[key], str) and energy[key] == "motor":
            curve = curves[f"{side}_curve"]
            if curve is None:
                raise RobotDescriptionError(f"energy.{key}", f"'motor' derives kappa_b from motor.{side}_curve, "
                                            f"which is not given")
            energy[key] = curve.copper_loss_coefficient
    ek = {k: _number(v, f"energy.{k}", nonnegative=True) for k, v in energy.items()}
    friction = _section(desc, "friction", FRICTION_DEFAULTS, "friction")
    fk = {k: _number(v, f"friction.{k}", nonnegative=True) for k, v in friction.items()}

    m = 2 * n

    def interleave(rolling, steering):
        a = np.empty(m)
        a[0::2], a[1::2] = rolling, steering
        return a

    lower = upper = None
    limits = desc.get("limits")
    if limits is not None:
        if not isinstance(limits, Mapping) or set(limits) - {"lower", "upper"} or len(limits) != 2:
            raise RobotDescriptionError("limits", "must be an object with 'lower' and 'upper' lists")
        lower = _vector(limits["lower"], m, "limits.lower")
        upper = _vector(limits["upper"], m, "limits.upper")
        bad = np.flatnonzero(lower >= upper)
        if bad.size:
            raise RobotDescriptionError(f"limits.lower[{bad[0]}]", "must be below limits.upper")
        if np.any(lower > 0) or np.any(upper < 0):
            k = int(np.flatnonzero((lower > 0) | (upper < 0))[0])
            raise RobotDescriptionError(f"limits.lower[{k}]", "limits must contain zero torque")

    joint_names = None if desc.get("joint_names") is None else _joint_names(desc["joint_names"], m)
    radius = np.array([w["radius"] for w in rows])
    offset = np.array([w["offset"] for w in rows])
    transmission = build_transmission(gears, radius, offset)
    if transmission is not None and not transmission.diagonal and model == "circle":
        k = next(i for i, g in enumerate(gears) if g is not None and (g[0, 1] != 0 or g[1, 0] != 0))
        raise RobotDescriptionError(f"wheels[{k}].transmission", "traction.model = 'circle' needs a diagonal "
                                    "transmission (direct or geared) on every wheel: a coupled G turns each friction "
                                    "circle into an ellipse in the motor torques, which the backends do not solve; "
                                    "use traction.model = 'box'")
    with_bodies = [w for w in rows if "bodies" in w]
    dyn = desc.get("dynamics")
    if dyn is None:  # docs/spec.md section 9: rigid when every wheel has its bodies
        dyn = "rigid" if len(with_bodies) == n else "paper"
    if dyn not in DYNAMICS_MODELS:
        raise RobotDescriptionError("dynamics", f"unknown model {dyn!r}; models: {list(DYNAMICS_MODELS)}")
    if dyn == "rigid" and len(with_bodies) < n:
        k = next(i for i, w in enumerate(rows) if "bodies" not in w)
        raise RobotDescriptionError(f"wheels[{k}].bodies", "is required with dynamics = 'rigid' (every PCW's "
                                    "caster, wheel and rotor; docs/model.md)")
    bodies_arrays = bodies_of([w["bodies"] for w in rows]) if len(with_bodies) == n else None
    full = {
        "name": str(desc.get("name", "inline")),
        "description": str(desc.get("description", "")),
        "wheels": rows,
        "platform": {"mass": pm, "inertia": pi, "com": com.tolist(), "com_height": com_height},
        "motor": {"rolling_torque": mr, "steering_torque": ms,
                  **{k: dict(c.given) for k, c in curves.items() if c is not None}},
        "traction": {"rolling_coulomb": tr, "steering_coulomb": ts, "viscous": tv, "model": model, "mu": mu},
        "energy": ek,
        "friction": fk,
        "limits": None if lower is None else {"lower": lower.tolist(), "upper": upper.tolist()},
        "dynamics": dyn,
    }
    if joint_names is not None:
        full["joint_names"] = list(joint_names)
    robot = Robot(
        name=full["name"], x=x, y=y,
        radius=radius, offset=offset,
        wheel_mass=np.array([w["mass"] for w in rows]),
        rolling_inertia=np.array([w["rolling_inertia"] for w in rows]),
        steering_inertia=np.array([w["steering_inertia"] for w in rows]),
        platform_mass=pm, platform_inertia=pi, com=(float(com[0]), float(com[1])),
        motor_limit=interleave(mr, ms), traction_coulomb=interleave(tr, ts), traction_viscous=tv,
        kappa_a=interleave(ek["rolling_kappa_a"], ek["steering_kappa_a"]),
        kappa_b=interleave(ek["rolling_kappa_b"], ek["steering_kappa_b"]),
        friction_coulomb=interleave(fk["rolling_coulomb"], fk["steering_coulomb"]),
        friction_viscous=interleave(fk["rolling_viscous"], fk["steering_viscous"]),
        explicit_lower=lower, explicit_upper=upper, description=full, joint_names=joint_names,
        traction_model=model, mu=0.0 if mu is None else mu, com_height=com_height, dynamics=dyn,
        bodies=bodies_arrays, transmission=transmission,
        motor_curves=motor_curves([curves[key] for _ in rows for key in MOTOR_CURVES]),
    )
    if np.any(robot.normal_force <= 0):
        k = int(np.flatnonzero(robot.normal_force <= 0)[0])
        if lower is None:
            raise RobotDescriptionError(f"wheels[{k}]", "carries no load at rest (mass centre outside the "
                                        "wheels' support), so its traction limit is zero; give explicit limits")
    derived = np.concatenate([robot.joint_mass, robot.normal_force, [robot.total_mass, robot.platform_inertia],
                              *robot.torque_limits()])
    if not np.all(np.isfinite(derived)):
        raise RobotDescriptionError("robot", "parameters out of range: the derived masses, loads or limits are "
                                    "not finite")
    return robot
