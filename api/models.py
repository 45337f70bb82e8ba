"""Pydantic models of every request and response of the HTTP contract (docs/spec.md section 6).

Numbers are strict and finite: NaN, inf, booleans and numeric strings are refused with a 422 naming the
field. Lengths that depend on the robot (n steering angles, m = 2n joint values) are checked by the
endpoints once the robot is known, and their errors name the field too (e.g. `state.steering`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Discriminator, Field, Tag

from allocator.criteria import CRITERIA
from allocator.presets import PRESETS
from allocator.problem import DEFAULT_PRECONDITIONER, PRECONDITIONERS, SATURATION_MODES, STARTS
from allocator.validation import MAX_ITERATION_CAP, MAX_MAGNITUDE

MAX_WHEELS = 32  # most PCWs an inline robot may have (64 joints)
MAX_JOINTS = 2 * MAX_WHEELS

# Numbers are finite and bounded far beyond any robot, so that no input overflows inside the model
# (e.g. a 1e300 m wheel radius squared): out of range is a 422 like any other malformed input.
BIG = MAX_MAGNITUDE  # the library's one bound (allocator.validation)


def _bounds(ge: float | None = -BIG, le: float | None = BIG, gt: float | None = None) -> Any:
    """A strict finite float's constraints, for Annotated[float, ...]."""
    return Field(strict=True, allow_inf_nan=False, ge=ge, le=le, gt=gt)


FiniteFloat = Annotated[float, _bounds()]
NonNegative = Annotated[float, _bounds(ge=0)]
Positive = Annotated[float, _bounds(ge=None, gt=0)]
Length = Annotated[float, _bounds(ge=-1e3, le=1e3)]  # m
WheelSize = Annotated[float, _bounds(ge=1e-4, le=1e3)]  # m, > 0 (at least 0.1 mm)
Vector = Annotated[list[FiniteFloat], Field(min_length=1, max_length=MAX_JOINTS)]
Vector3 = Annotated[list[FiniteFloat], Field(min_length=3, max_length=3)]
Name = Annotated[str, Field(strict=True, max_length=200)]


def _whole_number(value: Any) -> Any:
    """JSON Schema's integer includes numbers with a zero fractional part (2.0): take them as the integer;
    everything else (2.5, true, "3") stays for the strict integer check to refuse."""
    return int(value) if isinstance(value, float) and value.is_integer() else value


WholeNumber = BeforeValidator(_whole_number)

if TYPE_CHECKING:
    CriterionName = str
else:
    CriterionName = Literal[tuple(sorted(CRITERIA))]  # the names, for the schema's enum

EXAMPLE_STATE: dict[str, Any] = {"steering": [0.1, 0.2, 0.3, 0.4], "joint_velocity": [1, 0, 1, 0, 1, 0, 1, 0]}
EXAMPLE_REQUEST: dict[str, Any] = {
    "robot": "paper-4pcw",
    "state": EXAMPLE_STATE,
    "wrench": [20.0, -10.0, 3.0],
    "criterion": "energy",
    "backend": "osqp",
}
EXAMPLE_INLINE_ROBOT: dict[str, Any] = {
    "wheels": [
        {"x": 0.3, "y": 0.2, "radius": 0.05, "offset": 0.04, "mass": 4.0},
        {"x": -0.3, "y": 0.2, "radius": 0.05, "offset": 0.04, "mass": 4.0},
        {"x": -0.3, "y": -0.2, "radius": 0.05, "offset": 0.04, "mass": 4.0},
        {"x": 0.3, "y": -0.2, "radius": 0.05, "offset": 0.04, "mass": 4.0},
    ],
    "platform": {"mass": 40.0, "inertia": 1.6},
}


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid")


# --- robots -----------------------------------------------------------------------------------------


Mass = Annotated[float, _bounds(ge=0, le=1e4)]  # kg
Inertia = Annotated[float, _bounds(ge=0, le=1e4)]  # kg m^2


class CasterBody(_Strict):
    """The caster link: everything that steers but does not roll."""

    mass: Mass | None = Field(None, description="caster link mass (kg); default 0")
    com: Annotated[list[Length], Field(min_length=2, max_length=2)] | None = Field(
        None, description="its mass centre [along, across] (m) in the caster frame from the steering axis: along "
        "the rolling direction e_i, across its left; default [0, 0] (on the axis)")
    yaw_inertia: Inertia | None = Field(None, description="its yaw inertia about a vertical axis through its own "
                                        "mass centre (kg m^2); default 0")


class WheelBody(_Strict):
    """The wheel, its mass centre at the wheel centre (offset b behind the steering axis)."""

    mass: Mass | None = Field(None, description="wheel mass (kg); default 0")
    axle_inertia: Inertia | None = Field(None, description="inertia about its axle (kg m^2); default 1/2 m r^2 "
                                         "(a uniform disc)")
    yaw_inertia: Inertia | None = Field(None, description="inertia about a vertical axis through its centre "
                                        "(kg m^2); default 1/4 m r^2 (a uniform disc)")


class Rotor(_Strict):
    """Motor rotor (and gear) inertias reflected to the joints."""

    rolling: Inertia | None = Field(None, description="on the rolling joint rate rho_dot (kg m^2); default 0")
    steering: Inertia | None = Field(None, description="on the steering joint rate phi_dot (kg m^2); default 0")


class Bodies(_Strict):
    """A PCW's bodies for the rigid-body dynamics (docs/spec.md section 9, docs/model.md)."""

    caster: CasterBody | None = Field(None, description="the caster link")
    wheel: WheelBody | None = Field(None, description="the wheel")
    rotor: Rotor | None = Field(None, description="rotor inertias on the joint rates")


Ratio = Annotated[float, _bounds()]  # a reduction ratio: any real except 0 (the library checks the 0)
RatioPair = Annotated[list[Ratio], Field(min_length=2, max_length=2)]


class Transmission(_Strict):
    """The 2x2 G of one wheel, motor speeds q_dot_m = G q_dot (joint order [rolling, steering], motor order the
    same); joint torques are G^T tau_m (docs/model.md, "Transmissions"). Either `matrix` alone or a `kind`
    with its parameters."""

    kind: Literal["direct", "geared", "coupled", "differential"] | None = Field(
        None, description="direct: G = I; geared: diag(n_r, n_s); coupled (the XR4000's drive through the "
        "steering axis): [[n_r, n_r c], [0, n_s]]; differential (ros2_control's DifferentialTransmission): "
        "[[a_1 j_1, a_1 j_2], [a_2 j_1, -a_2 j_2]]")
    matrix: Annotated[list[RatioPair], Field(min_length=2, max_length=2)] | None = Field(
        None, description="G itself, [[a, b], [c, d]] (motor speed per joint rate; invertible)")
    rolling_ratio: Ratio | None = Field(None, description="geared, coupled: n_r, rolling motor speed per "
                                        "joint rate (dimensionless, != 0); default 1")
    steering_ratio: Ratio | None = Field(None, description="geared, coupled: n_s (dimensionless, != 0); default 1")
    coupling: Ratio | None = Field(None, description="coupled (required): c, with the rolling motor held the "
                                   "wheel rolls -c rad per rad of steering (dimensionless)")
    actuator_reduction: RatioPair | None = Field(None, description="differential: [a_1, a_2] (dimensionless, "
                                                 "!= 0); default [1, 1]")
    joint_reduction: RatioPair | None = Field(None, description="differential: [j_rolling, j_steering] "
                                              "(dimensionless, != 0); default [1, 1]")


class Wheel(_Strict):
    """One PCW: steering axis position, wheel radius, caster offset (the wheel trails its axis)."""

    x: Length = Field(description="steering axis x in the platform frame (m)")
    y: Length = Field(description="steering axis y in the platform frame (m)")
    radius: WheelSize = Field(description="wheel radius r (m), > 0 (at least 0.1 mm)")
    offset: WheelSize = Field(description="caster offset b (m), > 0 (at least 0.1 mm)")
    mass: NonNegative | None = Field(None, description="PCW mass (kg); default: the bodies' caster + wheel "
                                     "mass, else 0")
    rolling_inertia: NonNegative | None = Field(None, description="I_r of the paper's model (kg m^2); default: "
                                                "the bodies' axle + rolling rotor, else 0.4 m r^2")
    steering_inertia: NonNegative | None = Field(None, description="I_s of the paper's model (kg m^2); default: "
                                                 "the bodies about the steering axis + steering rotor, else m b^2")
    bodies: Bodies | None = Field(None, description="the PCW's bodies (caster link, wheel, rotors) for "
                                  "dynamics = rigid")
    transmission: Transmission | None = Field(None, description="the wheel's transmission G (q_dot_m = G "
                                              "q_dot); default direct (G = I). With one, limits, energy and "
                                              "power are the motors' and `torques` are the motor torques")


class Platform(_Strict):
    mass: Positive = Field(description="platform mass without the PCWs (kg)")
    inertia: NonNegative | None = Field(None, description="yaw inertia about the mass centre (kg m^2); "
                                        "default: a uniform plate spanning the wheels")
    com: Annotated[list[Length], Field(min_length=2, max_length=2)] | None = Field(
        None, description="platform mass centre (x, y) in the platform frame (m); default (0, 0)")
    com_height: Annotated[float, _bounds(ge=0, le=1e3)] | None = Field(
        None, description="height of the mass centre above the ground (m), for circle traction's load transfer; "
        "default 0")


class MotorCurve(_Strict):
    """A motor's torque-speed line (docs/model.md, "Motors", Eq. M1): {stall_torque, no_load_speed} or
    {voltage, torque_constant, back_emf_constant, resistance}."""

    stall_torque: Positive | None = Field(None, description="tau_s, torque at zero speed (N m, at the motor)")
    no_load_speed: Positive | None = Field(None, description="w_0, speed at zero torque (rad/s, at the motor)")
    voltage: Positive | None = Field(None, description="supply voltage V (V)")
    torque_constant: Positive | None = Field(None, description="k_t (N m/A)")
    back_emf_constant: Positive | None = Field(None, description="k_e (V s/rad)")
    resistance: Positive | None = Field(None, description="winding resistance R (Ohm)")


class Motor(_Strict):
    rolling_torque: Positive | None = Field(None, description="rolling motor limit (N m); default 6")
    steering_torque: Positive | None = Field(None, description="steering motor limit (N m); default 8")
    rolling_curve: MotorCurve | None = Field(None, description="the rolling motors' torque-speed line (limits "
                                             "that fall with the motor's speed); default none")
    steering_curve: MotorCurve | None = Field(None, description="the steering motors' torque-speed line; "
                                              "default none")


# the lengths a robot fixes (n wheels, m = 2n joints) are not in the schema, which holds for every robot: stated
# in each such field's description; tests/api/test_api_schemathesis.py accepts a 422 naming one of these fields
# for schema-valid data (docs/api.md, "What the schema cannot say")
ROBOT_LENGTH = (" The schema cannot check this length (it depends on the robot): another length is a 422 naming "
                "the field.")


class Traction(_Strict):
    rolling_coulomb: Positive | None = Field(None, description="Eq. 33 friction coefficient, rolling "
                                                               "(dimensionless); default 0.6")
    steering_coulomb: Positive | None = Field(None, description="Eq. 33 friction coefficient, steering "
                                                                "(dimensionless); default 0.5663")
    viscous: NonNegative | None = Field(None, description="Eq. 33 viscous coefficient (s/m); default 0")
    model: Literal["box", "circle"] | None = Field(
        None, description="box: Eq. 33, each joint alone (default); circle: each wheel's contact force in its "
        "friction circle ||(tau_roll / r, tau_steer / b)|| <= mu N, N with load transfer")
    mu: Positive | None = Field(None, description="friction coefficient of the circle (dimensionless; "
                                                  "required with model = "
                                "circle)")


class Energy(_Strict):
    """Motor loss coefficients of P_j = kappa_b tau_j^2 + kappa_a |tau_j| + [tau_j qdot_j]+ (Eqs. 14-23); with a
    transmission, on the motor torques."""

    rolling_kappa_a: NonNegative | None = Field(None, description="kappa_a, rolling motors (W/(N m)); default 3.39")
    rolling_kappa_b: NonNegative | Literal["motor"] | None = Field(
        None, description="kappa_b, rolling motors (W/(N m)^2); 'motor': R / k_t^2 of motor.rolling_curve "
        "(Eq. M2); default 2.31")
    steering_kappa_a: NonNegative | None = Field(None, description="kappa_a, steering motors (W/(N m)); default 2.98")
    steering_kappa_b: NonNegative | Literal["motor"] | None = Field(
        None, description="kappa_b, steering motors (W/(N m)^2); 'motor': from motor.steering_curve; default 1.40")


class Friction(_Strict):
    """Joint friction of Eq. 8 (Coulomb plus viscous), added to the distributed torques; default none."""

    rolling_coulomb: NonNegative | None = Field(None, description="Coulomb friction of the rolling joints (N m); "
                                                "default 0")
    rolling_viscous: NonNegative | None = Field(None, description="viscous friction of the rolling joints "
                                                "(N m s/rad); default 0")
    steering_coulomb: NonNegative | None = Field(None, description="Coulomb friction of the steering joints "
                                                 "(N m); default 0")
    steering_viscous: NonNegative | None = Field(None, description="viscous friction of the steering joints "
                                                 "(N m s/rad); default 0")


class Limits(_Strict):
    """Torque limits per joint (joint order rho_1, phi_1, ..., rho_n, phi_n), lower <= upper (equal: a stuck motor)."""

    lower: Vector = Field(description="m = 2n lower limits (N m), two per wheel of the robot, each at most the "
                          "upper limit." + ROBOT_LENGTH)
    upper: Vector = Field(description="m = 2n upper limits (N m), two per wheel of the robot." + ROBOT_LENGTH)


class InlineRobot(_Strict):
    """A robot described in the request (docs/spec.md section 6). Unknown inertias take documented defaults; without
    `limits` the torque limits follow the motor/traction rule (Eq. 33)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [EXAMPLE_INLINE_ROBOT]})

    name: Name | None = Field(None, description="the robot's name (reported back); default 'inline'")
    description: Annotated[str, Field(strict=True, max_length=2000)] | None = Field(
        None, description="free text, kept with the robot")
    wheels: Annotated[list[Wheel], Field(min_length=2, max_length=MAX_WHEELS)] = Field(
        description="the n PCWs, in joint order (wheel i has joints rho_i, phi_i)")
    platform: Platform = Field(description="the platform without its PCWs")
    motor: Motor | None = Field(None, description="motor torque limits (Eq. 33 takes the tighter of these and "
                                "the traction's)")
    traction: Traction | None = Field(None, description="ground traction: Eq. 33's box, or friction circles")
    energy: Energy | None = Field(None, description="motor loss coefficients (Table 1 by default)")
    friction: Friction | None = Field(None, description="joint friction of Eq. 8 (default none)")
    limits: Limits | None = Field(None, description="explicit torque limits (N m), replacing the motor/traction "
                                  "rule")
    dynamics: Literal["paper", "rigid"] | None = Field(
        None, description="paper: docs/spec.md section 2's augmented object model (the PCW lumped on its joint rates, "
        "loads at the steering axes); rigid: the multibody dynamics of the platform and every PCW's bodies, loads "
        "at the contact points; default rigid when every wheel has bodies, else paper")
    joint_names: Annotated[list[Annotated[str, Field(strict=True, min_length=1, max_length=200)]],
                           Field(max_length=2 * MAX_WHEELS)] | None = Field(
        None, description="2n joint names in joint order (e.g. from a URDF, `pcw-allocator robot import`)")


def _robot_kind(value: Any) -> str:
    return "preset" if isinstance(value, str) else "inline"


PresetName = Annotated[str, Field(strict=True, max_length=200, examples=sorted(PRESETS),
                                  description="a preset name (GET /v1/robots)")]
RobotRef = Annotated[
    Annotated[PresetName, Tag("preset")] | Annotated[InlineRobot, Tag("inline")],
    Discriminator(_robot_kind),
]


# --- allocation requests ----------------------------------------------------------------------------


class State(_Strict):
    """The robot's state: steering angles, and optionally joint velocities or the twist."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [EXAMPLE_STATE]})

    steering: Annotated[list[FiniteFloat], Field(min_length=2, max_length=MAX_WHEELS)] = Field(
        description="n steering angles phi_i (rad), one per wheel of the robot." + ROBOT_LENGTH)
    joint_velocity: Vector | None = Field(None, description="m = 2n joint velocities qdot (rad/s), "
                                          "two per wheel; feed the [tau qdot]+ term and the reported power." +
                                          ROBOT_LENGTH)
    twist: Vector3 | None = Field(None, description="(v_x, v_y, omega) (m/s, m/s, rad/s) at the reference "
                                                    "point; qdot = C xdot. "
                                  "Give joint_velocity or twist, not both")
    acceleration: Vector3 | None = Field(None, description="(a_x, a_y, omega_dot) (m/s^2, m/s^2, rad/s^2), "
                                                           "body frame, for circle "
                                         "traction's load transfer; default: the wrench's force over the total "
                                         "mass (capped at mu g)")


class AllocationOptions(_Strict):
    """Solver options (every backend ignores what does not apply to it)."""

    delta: NonNegative | None = Field(None, description="smoothing width (N m); 0 = exact (default 0.01)")
    tolerance: Positive | None = Field(None, description="optimality tolerance (N m-scaled gradient units; "
                                                         "default 1e-8)")
    max_iterations: Annotated[int, Field(strict=True, ge=1, le=MAX_ITERATION_CAP), WholeNumber] | None = Field(
        None, description="iteration cap (default 1000)")
    time_limit: Positive | None = Field(None, description="solve time limit (s); capped by the server")
    weights: Vector | None = Field(None, description="min_norm weights w_j > 0 (dimensionless): m = 2n values, two per "
                                   "wheel of the robot." + ROBOT_LENGTH)
    zone_weight: Positive | None = Field(None, description="energy_zone's w (W (N m)^2; default 1)")
    start: Literal[tuple(STARTS)] | None = Field(  # type: ignore[valid-type]
        None, description="gpm starting point")
    preconditioner: Literal[tuple(PRECONDITIONERS)] | None = Field(  # type: ignore[valid-type]
        None, description=f"gpm search direction: diagonal (scaled projected gradient) or none (the paper's "
                          f"plain steepest descent); default {DEFAULT_PRECONDITIONER}")
    solver: Name | None = Field(None, description="cvxpy: the underlying solver")
    saturation: Literal[tuple(SATURATION_MODES)] | None = Field(  # type: ignore[valid-type]
        None, description="a wrench beyond reach: least_squares (default, the closest wrench) or "
        "preserve_direction (the largest alpha F that can be met, unallocated = (1 - alpha) F)")
    wrench_weights: Annotated[list[Positive], Field(min_length=3, max_length=3)] | None = Field(
        None, description="(w_x, w_y, w_z) (dimensionless) weighting the least-squares misfit of a "
        "saturated wrench")
    polygon_sides: Annotated[int, Field(strict=True, ge=3, le=1024), WholeNumber] | None = Field(
        None, description="circle traction on QP backends: sides of the polygon inscribed in each friction "
        "circle (default 16; it holds cos(pi / k) of the circle)")


class _Common(_Strict):
    robot: RobotRef = Field(description="a preset name (GET /v1/robots) or an inline robot object")
    criterion: CriterionName | None = Field(None, description="criterion (docs/spec.md section 4); default: the "
                                            "server's (PCW_DEFAULT_CRITERION, energy)")
    backend: Name | None = Field(None, description="backend (GET /v1/backends); default: the server's "
                                 "(PCW_DEFAULT_BACKEND, osqp)")
    options: AllocationOptions | None = None
    limits: Limits | None = Field(None, description="torque limits overriding the robot's (lower == upper: a "
                                  "motor stuck at that torque)")
    failed_joints: Annotated[list[Annotated[int, Field(strict=True, ge=0), WholeNumber]],
                             Field(max_length=MAX_JOINTS)] | None = \
        Field(None, description="0-based joints (docs/spec.md section 1's order) whose motors give no torque: "
                                "exactly 0; each below m = 2n, the robot's joint count. The schema cannot check "
                                "this bound (it depends on the robot): a joint beyond it is a 422 naming the field.")


class AllocateRequest(_Common):
    """POST /v1/allocate: one control step."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [EXAMPLE_REQUEST]})

    state: State
    wrench: Vector3 = Field(description="(f_x, f_y, m_z) at the reference point, platform frame (N, N, N m)")
    warm_start: Vector | None = Field(None, description="a previous torque vector (N m): m = 2n values, two per "
                                      "wheel of the robot." + ROBOT_LENGTH)


class BatchItem(_Strict):
    """One step of a batch."""

    state: State
    wrench: Vector3 = Field(description="(f_x, f_y, m_z) at the reference point, platform frame (N, N, N m)")


class BatchRequest(_Common):
    """POST /v1/allocate/batch: many steps of one robot, solved in order; each step's warm start is the
    previous step's torques (the first step's is `warm_start`, if given); or, with `independent`, independent
    states solved together (Allocator.step_batch)."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{
        "robot": "paper-4pcw",
        "criterion": "energy",
        "backend": "osqp",
        "items": [
            {"state": EXAMPLE_STATE, "wrench": [20.0, -10.0, 3.0]},
            {"state": {"steering": [0.12, 0.21, 0.3, 0.41], "twist": [0.2, 0.0, 0.1]},
             "wrench": [21.0, -9.0, 3.1]},
        ],
    }]})

    items: Annotated[list[BatchItem], Field(min_length=1)] = Field(
        description="the steps, in order (at most PCW_MAX_BATCH)")
    warm_start: Vector | None = Field(None, description="warm start of the first item (N m): m = 2n values, two "
                                      "per wheel of the robot." + ROBOT_LENGTH)
    independent: bool = Field(False, strict=True, description="true: the items are independent states (docs/spec.md "
                              "section 9): none is warm-started from another (so `warm_start` must be absent), each "
                              "result is what /v1/allocate gives that item alone, and a backend with a batch solver "
                              "(dual) solves them together by Allocator.step_batch (docs/api.md says which fields its "
                              "results carry); false (default): in order, each warm-started from the one before")


# --- the stream (WebSocket /v1/stream, docs/spec.md section 8) ----------------------------------------------


class StreamConfig(_Common):
    """The configuration of a /v1/stream connection: the fields of /v1/allocate other than the state, the
    wrench and the warm start. The first message of a stream, and `{"config": ...}` later to replace it."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"robot": "paper-4pcw", "criterion": "energy", "backend": "osqp"}]})

    baselines: Annotated[list[Literal["scheme1", "scheme2"]], Field(max_length=2)] | None = Field(
        None, description="the paper's baselines to carry in every step's answer, as its `baselines` object "
        "(`scheme1`: Eq. 28, `scheme2`: Eq. 29; each as POST /v1/schemes gives it at the step's state); "
        "default none (the answer is /v1/allocate's alone)")


StepId = Annotated[int, Field(strict=True)] | Annotated[str, Field(strict=True, max_length=200)]


class StreamStep(_Strict):
    """One step of a stream: answered, in order, by `{"id": ..., <the /v1/allocate response>}` or
    `{"id": ..., "error": <error body>}`. Warm-started from the connection's previous step unless
    `warm_start` is given."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"id": 1, "state": EXAMPLE_STATE, "wrench": [20.0, -10.0, 3.0]}]})

    id: StepId = Field(description="the client's tag of the step (integer or string), echoed in the answer")
    state: State
    wrench: Vector3 = Field(description="(f_x, f_y, m_z) at the reference point, platform frame (N, N, N m)")
    warm_start: Vector | None = Field(None, description="torques to start from instead of the previous step's")


class StreamReady(BaseModel):
    """The answer to a stream's configuration."""

    ready: Literal[True] = True
    robot: str = Field(description="the preset name, or the inline robot's name (or 'inline')")
    criterion: str
    backend: str
    wheels: int
    joints: int
    max_frame_bytes: int = Field(description="larger frames close the stream (1009)")
    max_in_flight: int = Field(description="most steps received and not yet answered")


# --- allocation responses ---------------------------------------------------------------------------


class Power(BaseModel):
    """Exact (delta = 0) electrical power at the torques (W)."""

    output: float = Field(description="sum [tau_j qdot_j]+, mechanical output (W)")
    loss: float = Field(description="sum kappa_b tau^2 + kappa_a |tau|, motor loss (W)")
    total: float = Field(description="output + loss (W)")


class LimitsOut(BaseModel):
    lower: list[float] = Field(description="m lower torque limits (N m)")
    upper: list[float] = Field(description="m upper torque limits (N m)")


class AllocateResponse(BaseModel):
    """The torques and the solver's account of them."""

    model_config = ConfigDict(json_schema_extra={"examples": [{
        "torques": [0.53, -0.44, 0.54, -0.31, 0.51, -0.14, 0.5, -0.27],
        "status": "optimal",
        "objective": 19.2,
        "criterion": "energy",
        "backend": "osqp",
        "iterations": 25,
        "solve_time_ms": 0.4,
        "wrench_residual": 1.7e-15,
        "joint_saturation": [0, 0, 0, 0, 0, 0, 0, 0],
        "power": {"output": 2.1, "loss": 17.1, "total": 19.2},
    }]})

    torques: list[float] = Field(description="m joint torques (N m), joint order of docs/spec.md section 1; always "
                                 "within the limits. With a transmission: the motor torques tau_m (N m, at the "
                                 "motors, what the drivers receive; motor order = joint order per wheel)")
    joint_torques: list[float] | None = Field(None, description="with a transmission: the joint torques G^T tau_m "
                                              "(N m, joint order); absent without one")
    status: Literal["optimal", "saturated"] = Field(description="saturated: no torques within the limits "
                                                    "meet the wrench; these come closest")
    unallocated_wrench: list[float] | None = Field(None, description="F - C^T tau (N, N, N m), present when saturated")
    objective: float | None = Field(description="the criterion at the torques, smoothing included (W for energy; the "
                                    "criterion's own unit otherwise, docs/spec.md section 4); null "
                                    "when not finite (a barrier criterion with torques on a limit)")
    criterion: str
    backend: str
    iterations: int | None = Field(description="null where a backend does not say")
    solve_time_ms: float = Field(description="the backend's solve time (ms)")
    wrench_residual: float = Field(description="||C^T tau - F||_inf (N or N m)")
    power: Power | None = Field(None, description="present when joint velocities are known (exact, W)")
    optimality: float | None = Field(None, description="KKT residual (N m-scaled gradient units, as "
                                                       "`tolerance`); null when saturated")
    converged: bool = Field(True, description="false when the backend stopped at its iteration or time cap, or "
                            "when an optimal answer failed its certificate (see message)")
    certified: bool = Field(False, description="the optimality certificate holds: the objective is within the "
                            "tolerance of docs/solvers.md of the optimum (status optimal; under circle traction "
                            "over the circles, or the polygons where traction_model is polygon)")
    optimality_gap: float | None = Field(None, description="the certificate's bound on objective - optimum "
                                         "(the criterion's unit: W for the energy); null when not computed")
    limits: LimitsOut | None = Field(None, description="the torque limits the torques respect")
    fixed_joints: list[int] | None = Field(None, description="joints whose torque was fixed (failed motors, "
                                           "limits with lower == upper)")
    lost_directions: list[list[float]] | None = Field(None, description="unit wrench directions (dimensionless) no "
                                                      "remaining joint can produce (rank-deficient statics), "
                                                      "when saturated")
    joint_saturation: list[Literal[-1, 0, 1]] | None = Field(
        None, description="m flags, joint order: -1 at the lower limit, +1 at the upper limit, 0 inside "
        "(tolerance 1e-9 (1 + |limit|)); for an upstream controller's anti-windup")
    traction_model: Literal["circle", "polygon"] | None = Field(
        None, description="circle traction: 'circle' (second-order cones, exact) or 'polygon' (inscribed "
        "polygons, conservative); absent for box traction")
    traction_exact: bool | None = Field(None, description="circle traction: whether the circles were exact")
    polygon_sides: int | None = Field(None, description="'polygon': its number of sides k")
    normal_forces: list[float] | None = Field(None, description="circle traction: N per wheel with load "
                                              "transfer (N)")
    lifted_wheels: list[int] | None = Field(None, description="circle traction: wheels that lift off (0-based)")
    contact_utilisation: list[float] | None = Field(None, description="circle traction: ||f_i|| / (mu N_i) "
                                                    "per wheel (dimensionless)")
    joint_names: list[str] | None = Field(None, description="the robot's joint names in joint order (those of "
                                          "`torques`), when it has them (a URDF robot, `joint_names`)")
    warnings: list[str] | None = Field(None, description="valid but implausible input (a wheel radius larger than "
                                       "the platform, masses below a gram, lengths beyond 10 m), each naming the "
                                       "field and the value; never changes the answer")
    message: str | None = Field(None, description="notes from the backend or the service")


class BatchResponse(BaseModel):
    results: list[AllocateResponse] = Field(description="one result per item, in order")
    solve_time_ms: float = Field(description="total solve time of the batch (ms)")


# --- errors -----------------------------------------------------------------------------------------


class ErrorDetail(BaseModel):
    field: str
    message: str


class ErrorResponse(BaseModel):
    """Every error: a machine-readable kind, the field or backend at fault, and a message."""

    model_config = ConfigDict(json_schema_extra={"examples": [{
        "error": "invalid_input", "field": "state.steering",
        "message": "state.steering: must have 4 values, got 3",
        "errors": [{"field": "state.steering", "message": "must have 4 values, got 3"}]}]})

    error: str = Field(description="invalid_input | unauthorized | not_found | payload_too_large | "
                       "backend_failure | backend_unavailable | time_limit | internal_error | http_error")
    message: str
    field: str | None = Field(None, description="the offending field (invalid_input)")
    backend: str | None = Field(None, description="the failing backend (backend_failure, time_limit)")
    item: int | None = Field(None, description="the batch item at fault")
    errors: list[ErrorDetail] | None = None


# --- backends, robots, health -----------------------------------------------------------------------


class MissingPackage(BaseModel):
    """What a backend that is not installed lacks, and how to install it (allocator/extras.py: the same words
    as the 422 its use gets)."""

    package: str = Field(description="the package it needs that is not installed here")
    extra: str | None = Field(description="the extra of pcw-allocator that brings it (null: none does)")
    install: str = Field(description="the pip command that installs it")


class BackendInfo(BaseModel):
    name: str
    installed: bool = Field(description="usable on this server")
    criteria: list[str] = Field(description="criteria it solves")
    exact: bool = Field(description="solves the exact (delta = 0) energy criteria")
    local_only: list[str] = Field(description="criteria it solves only locally (non-convex)")
    description: str
    missing: MissingPackage | None = Field(
        default=None, description="null when installed; else the package it lacks, its extra and the pip command")


class BackendsResponse(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{
        "default_backend": "osqp", "default_criterion": "energy",
        "backends": [{"name": "osqp", "installed": True,
                      "criteria": ["energy", "energy_zone", "feasible_zone", "min_norm"], "exact": True,
                      "local_only": [], "description": "OSQP (ADMM QP solver) through its own API."}]}]})

    default_backend: str
    default_criterion: str
    backends: list[BackendInfo]


class RobotSummary(BaseModel):
    name: str
    description: str
    wheels: int
    joints: int


class RobotsResponse(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{
        "robots": [{"name": "paper-4pcw", "description": "The paper's simulation robot", "wheels": 4,
                    "joints": 8}]}]})

    robots: list[RobotSummary]


class RobotDetail(BaseModel):
    """A preset with every parameter filled in (the inline robot object, defaults included)."""

    name: str
    description: str
    wheels: list[dict[str, Any]] = Field(description="the wheels' parameters, `bodies` and `transmission` "
                                         "where they have them")
    platform: dict[str, Any]
    motor: dict[str, Any] = Field(description="rated torques (N m) and torque-speed curves where given")
    traction: dict[str, Any] = Field(description="Eq. 33's coefficients, the model (box | circle) and mu")
    energy: dict[str, float] = Field(description="loss coefficients kappa_a (W/(N m)) and kappa_b (W/(N m)^2)")
    friction: dict[str, float] = Field(description="joint friction: Coulomb (N m) and viscous (N m s/rad)")
    limits: LimitsOut | None = Field(None, description="explicit limits, or null for the Eq. 33 rule")
    joint_names: list[str] | None = Field(None, description="joint names in joint order, when the robot has them")
    dynamics: Literal["paper", "rigid"] = Field(description="the dynamics model (paper | rigid)")
    rest_limits: LimitsOut = Field(description="the torque limits at rest (zero joint velocity; for a rigid robot, "
                                   "whose loads move with the steering, at zero steering)")
    total_mass: float = Field(description="platform and PCWs (kg)")


class Health(BaseModel):
    status: Literal["ok"]
    version: str
    backends: list[str] = Field(description="installed backends")


def validate_json(model: type[BaseModel], data: str | bytes) -> Any:
    """`data` parsed and validated as `model` in one pass (pydantic's JSON parser), or None when it is not
    JSON or not valid: the caller then reads it the slower way, which says what is wrong (the models are
    strict, so both ways accept the same texts as the same values)."""
    try:
        return model.model_validate_json(data)
    except (ValueError, RecursionError):  # ValidationError is a ValueError
        return None
