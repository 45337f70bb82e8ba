"""Transmissions between a PCW's two motors and its two joints (docs/spec.md section 9, docs/model.md
"Transmissions"; issue 30).

Per wheel a 2x2 matrix G maps the joint rates [rho_dot, phi_dot] to the motor speeds (Eq. G1),
q_dot_m = G q_dot, and by the principle of virtual power tau_m^T q_dot_m = tau^T q_dot the joint torques
are tau = G^T tau_m (Eq. G2). The allocation in motor torques is then docs/spec.md section 4's problem with
C_m = G C in place of C (Eq. G3): C_m^T tau_m = C^T G^T tau_m = F, and [tau_m q_dot_m]+ with the motor
speeds q_dot_m = G C x_dot. Limits, energy coefficients and power belong to the motors.

Kinds (each G by one function of its parameters, TRANSMISSION_KINDS):

- direct: G = I (today's robot; a robot whose every G is I carries no Transmission at all).
- geared: G = diag(n_r, n_s), a reduction n per joint (motor n times faster, n times less torque).
- coupled: G = [[n_r, n_r c], [0, n_s]]: the XR4000's drive through the steering axis, where turning the
  caster with the rolling motor held rolls the wheel by -c per radian of steering.
- differential: ros2_control's DifferentialTransmission, G = [[a_1 j_1, a_1 j_2], [a_2 j_1, -a_2 j_2]]
  (actuator reductions a, joint reductions j): both motors roll and steer, by the sum and the difference.
- {"matrix": [[a, b], [c, d]]}: any invertible G.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from .errors import RobotDescriptionError
from .validation import MAX_MAGNITUDE, number

# |det G| below this times the product of G's row norms: the motors cannot produce some joint torque
SINGULAR = 1e-9


def direct_matrix() -> np.ndarray:
    """G = I."""
    return np.eye(2)


def geared_matrix(rolling_ratio: float, steering_ratio: float) -> np.ndarray:
    """G = diag(n_r, n_s): q_dot_m = n q_dot, tau = n tau_m."""
    return np.array([[rolling_ratio, 0.0], [0.0, steering_ratio]])


def coupled_matrix(coupling: float, rolling_ratio: float, steering_ratio: float) -> np.ndarray:
    """G = [[n_r, n_r c], [0, n_s]]: the rolling motor turns at n_r (rho_dot + c phi_dot)."""
    return np.array([[rolling_ratio, rolling_ratio * coupling], [0.0, steering_ratio]])


def differential_matrix(actuator_reduction: list, joint_reduction: list) -> np.ndarray:
    """ros2_control's DifferentialTransmission: q_dot_a1 = a_1 (j_1 rho_dot + j_2 phi_dot), q_dot_a2 =
    a_2 (j_1 rho_dot - j_2 phi_dot)."""
    a1, a2 = actuator_reduction
    j1, j2 = joint_reduction
    return np.array([[a1 * j1, a1 * j2], [a2 * j1, -a2 * j2]])


@dataclass(frozen=True)
class Kind:
    """A transmission kind: its parameters (name -> default, None: required; a tuple default: a pair),
    what each is, and its G."""

    parameters: dict
    meaning: dict
    matrix: Callable[..., np.ndarray]


TRANSMISSION_KINDS: dict[str, Kind] = {
    "direct": Kind({}, {}, direct_matrix),
    "geared": Kind({"rolling_ratio": 1.0, "steering_ratio": 1.0},
                   {"rolling_ratio": "rolling motor speed per joint rate (reduction n_r)",
                    "steering_ratio": "steering motor speed per joint rate (reduction n_s)"}, geared_matrix),
    "coupled": Kind({"coupling": None, "rolling_ratio": 1.0, "steering_ratio": 1.0},
                    {"coupling": "c: with the rolling motor held, the wheel rolls -c rad per rad of steering",
                     "rolling_ratio": "n_r", "steering_ratio": "n_s"}, coupled_matrix),
    "differential": Kind({"actuator_reduction": (1.0, 1.0), "joint_reduction": (1.0, 1.0)},
                         {"actuator_reduction": "[a_1, a_2], ros2_control's actuator mechanical_reduction",
                          "joint_reduction": "[j_rolling, j_steering], ros2_control's joint mechanical_reduction"},
                         differential_matrix),
}


def _ratio(value: object, field: str) -> float:
    v = number(value, field, low=-MAX_MAGNITUDE, high=MAX_MAGNITUDE)
    if v == 0:
        raise RobotDescriptionError(field, "must not be 0 (a reduction ratio can take any real value except zero)")
    return v


def _pair(value: object, field: str) -> list[float]:
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise RobotDescriptionError(field, "must be a list of 2 numbers")
    return [_ratio(v, f"{field}[{k}]") for k, v in enumerate(value)]


def parse_transmission(value: object, field: str) -> tuple[np.ndarray, dict] | None:
    """(G, the transmission as the full description shows it) of one wheel's `transmission` entry, or None
    when it is absent. Errors name the field (`wheels[i].transmission.coupling`, ...)."""
    if value is None:
        return None
    if not isinstance(value, Mapping):
        raise RobotDescriptionError(field, f"must be an object: {{\"kind\": one of {list(TRANSMISSION_KINDS)}, "
                                    f"...}} or {{\"matrix\": [[a, b], [c, d]]}}")
    if "matrix" in value:
        if set(value) != {"matrix"}:
            raise RobotDescriptionError(f"{field}.{sorted(set(value) - {'matrix'})[0]}",
                                        "unknown field; a matrix transmission holds only `matrix`")
        rows = value["matrix"]
        if not isinstance(rows, (list, tuple)) or len(rows) != 2:
            raise RobotDescriptionError(f"{field}.matrix", "must be 2 rows of 2 numbers, [[a, b], [c, d]]")
        G = np.array([_pair_any(r, f"{field}.matrix[{i}]") for i, r in enumerate(rows)])
        _check_invertible(G, f"{field}.matrix")
        return G, {"matrix": G.tolist()}
    kind_name = value.get("kind")
    if kind_name not in TRANSMISSION_KINDS:
        raise RobotDescriptionError(f"{field}.kind", f"unknown kind {kind_name!r}; kinds: {list(TRANSMISSION_KINDS)} "
                                    f"(or give {{\"matrix\": [[a, b], [c, d]]}})")
    kind = TRANSMISSION_KINDS[kind_name]
    unknown = sorted(set(value) - {"kind"} - set(kind.parameters))
    if unknown:
        raise RobotDescriptionError(f"{field}.{unknown[0]}", f"unknown field for kind {kind_name!r}; its "
                                    f"parameters: {sorted(kind.parameters)}")
    params: dict = {}
    for name, default in kind.parameters.items():
        raw = value.get(name, default)
        if raw is None:
            raise RobotDescriptionError(f"{field}.{name}",
                                        f"is required with kind {kind_name!r} ({kind.meaning[name]})")
        f = f"{field}.{name}"
        params[name] = _pair(raw, f) if isinstance(default, tuple) else (
            number(raw, f, low=-MAX_MAGNITUDE, high=MAX_MAGNITUDE) if name == "coupling" else _ratio(raw, f))
    G = kind.matrix(**params)
    _check_invertible(G, field)
    return G, {"kind": kind_name, **params}


def _pair_any(value: object, field: str) -> list[float]:
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise RobotDescriptionError(field, "must be a list of 2 numbers")
    return [number(v, f"{field}[{k}]", low=-MAX_MAGNITUDE, high=MAX_MAGNITUDE) for k, v in enumerate(value)]


def _check_invertible(G: np.ndarray, field: str) -> None:
    """G must be invertible: otherwise some joint torque (and some wrench) is beyond every motor torque."""
    det = float(G[0, 0] * G[1, 1] - G[0, 1] * G[1, 0])
    scale = float(np.linalg.norm(G[0]) * np.linalg.norm(G[1]))
    if not math.isfinite(det) or abs(det) <= SINGULAR * scale or scale == 0:
        raise RobotDescriptionError(field, f"the transmission G = {G.tolist()} is singular (det G = {det:.3g}): "
                                    f"its two motors cannot produce every pair of joint torques; G must be "
                                    f"invertible")


@dataclass(frozen=True, eq=False)
class Transmission:
    """The robot's transmissions: per wheel G (n, 2, 2), laid out once as the block-diagonal m x m matrix
    that maps joint rates to motor speeds."""

    gears: np.ndarray  # (n, 2, 2)
    block: np.ndarray  # (m, m), G_i on the diagonal
    motor_lever: np.ndarray  # (m,): each motor's torque per unit contact force (scheme 2's B, Eq. G5)
    diagonal: bool  # every G is diagonal (geared or direct): the friction circles stay circles in tau_m

    def motor_matrix(self, C: np.ndarray) -> np.ndarray:
        """C_m = G C (Eq. G3): motor speeds per twist."""
        return self.block @ C

    def motor_velocity(self, joint_velocity: np.ndarray) -> np.ndarray:
        """q_dot_m = G q_dot (Eq. G1)."""
        return self.block @ joint_velocity

    def joint_torques(self, motor_torques: np.ndarray) -> np.ndarray:
        """tau = G^T tau_m (Eq. G2)."""
        return self.block.T @ motor_torques

    def traction_bound(self, joint_bound: np.ndarray, motor_limit: np.ndarray) -> np.ndarray:
        """Eq. G4: per motor a symmetric bound w such that every tau_m in [-w, w] keeps every joint torque
        within its traction bound t, |G^T tau_m| <= t: w_k = u_k min(1, min over the joints j that motor k
        drives of t_j / (|G^T| u)_j), with u the motors' rated limits. Exact for a diagonal G (w = min(u,
        t / |g|)); for a coupled G the box inside the joints' box whose proportions are the motors'."""
        A = np.abs(self.block.T)  # (joints, motors)
        reach = A @ motor_limit  # the largest |tau_j| the rated motors can give
        ratio = np.where(reach > 0, joint_bound / np.where(reach > 0, reach, 1.0), np.inf)
        scale = np.where(A > 0, ratio[:, None], np.inf).min(axis=0)
        return motor_limit * np.minimum(scale, 1.0)


def motor_rates(transmission: Transmission | None, joint_velocity: np.ndarray) -> np.ndarray:
    """Eq. G1 for rows of joint velocities (T x m, or one m-vector): the motors' speeds, the joint
    velocities themselves without a transmission."""
    qd = np.asarray(joint_velocity, dtype=float)
    return qd if transmission is None else qd @ transmission.block.T


def motor_lever(gears: np.ndarray, radius: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """Eq. G5: the torque motor k needs per newton of contact force, 1 / ||(G_k,rolling / r, G_k,steering / b)||
    (the contact force of tau_m = e_k is D G^T e_k, D = diag(1/r, 1/b)): r / |n_r| and b / |n_s| for a
    geared wheel, the wheel's lever for a direct one."""
    per_wheel = 1.0 / np.hypot(gears[:, :, 0] / radius[:, None], gears[:, :, 1] / offset[:, None])
    return per_wheel.reshape(-1)


def build_transmission(gears: list[np.ndarray | None], radius: np.ndarray,
                       offset: np.ndarray) -> Transmission | None:
    """The robot's Transmission from each wheel's G (None: direct), or None when every G is I (so that a
    direct robot takes exactly today's path, bit for bit)."""
    G = np.array([np.eye(2) if g is None else g for g in gears])
    if np.array_equal(G, np.broadcast_to(np.eye(2), G.shape)):
        return None
    n = len(G)
    block = np.zeros((2 * n, 2 * n))
    for i in range(n):
        block[2 * i:2 * i + 2, 2 * i:2 * i + 2] = G[i]
    diagonal = bool(np.all(G[:, 0, 1] == 0) and np.all(G[:, 1, 0] == 0))
    lever = motor_lever(G, radius, offset)
    for a in (G, block, lever):
        a.flags.writeable = False
    return Transmission(G, block, lever, diagonal)


def motor_limits(rated: np.ndarray, joint_bound: np.ndarray | None, transmission: Transmission | None,
                 curves: object, joint_velocity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The motors' torque limits of one step (Eqs. G4 and M1 with Eq. 33: the tighter wins): the rated
    torque, the traction bound of the joints carried to the motors (None: no traction box), and each
    motor's torque-speed line at its speed q_dot_m = G q_dot."""
    upper = rated
    if joint_bound is not None:
        w = joint_bound if transmission is None else transmission.traction_bound(joint_bound, rated)
        upper = np.minimum(upper, w)
    lower = -upper
    if curves is not None:
        speed = joint_velocity if transmission is None else transmission.motor_velocity(joint_velocity)
        lower, upper = curves.limits(lower, upper, speed)  # type: ignore[attr-defined]
    return lower, upper
