"""The allocation problem handed to a backend, and what backends and allocate() return.

Shaped after qpsolvers' Problem / Solution: a backend receives one AllocationProblem, returns a Solution;
allocate() turns it into an AllocationResult with the checks (limits, wrench residual, optimality) done once
for every backend.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import MISSING, dataclass, field, fields
from functools import cached_property
from typing import Any

import numpy as np

from .compiled import inline_kernel, kernel_arrays
from .criteria import Criterion
from .energy import Power
from .traction import Contact

DEFAULT_TOLERANCE = 1e-8  # optimality (projected-gradient / KKT) tolerance, N m-scaled gradient units
SATURATION_TOL = 1e-9  # joint_saturation: a torque within SATURATION_TOL * (1 + |limit|) of a limit is at it
DEFAULT_POLYGON_SIDES = 16  # the QP backends' inscribed polygon for friction circles (docs/solvers.md)
DEFAULT_MAX_ITERATIONS = 20000  # a safety net: gpm needs up to ~8e3 steepest-descent steps on ill-conditioned robots

# what an allocation returns when no in-limit torques meet the wrench (docs/spec.md section 8), defined once
SATURATION_MODES: dict[str, str] = {
    "least_squares": "the in-limit torques closest to the wrench (weighted by options.wrench_weights)",
    "preserve_direction": "the largest alpha in [0, 1] such that alpha F can be met (PX4's scaling); "
                          "unallocated = (1 - alpha) F",
}

# the starting points of the null-space methods (options.start), defined once (Table 3 of the paper)
STARTS: dict[str, str] = {
    "auto": "warm_start when a warm start (or the previous step) is given, else pseudo_inverse",
    "all_ones": "the vector of ones projected onto C^T tau = F (Table 3's arbitrary start)",
    "pseudo_inverse": "Scheme 2 (Eq. 29) projected: the contact-force minimum-norm solution",
    "warm_start": "the previous torque projected onto the new C^T tau = F (Eq. 40)",
}

# gpm's search direction (options.preconditioner), defined once (docs/gpm.md)
PRECONDITIONERS: dict[str, str] = {
    "diagonal": "scaled projected gradient d = -P D P grad H, P = Z Z^T (Eq. 31's projector), D = diag(1/H'')",
    "none": "the paper's plain projected steepest descent d = -P grad H / ||P grad H|| (Eq. 39)",
}
DEFAULT_PRECONDITIONER = "diagonal"


@dataclass(frozen=True, eq=False)
class Options:
    """Solver options common to every backend (each may ignore what does not apply to it)."""

    delta: float = 0.01  # smoothing width (N m)
    tolerance: float = DEFAULT_TOLERANCE
    max_iterations: int = DEFAULT_MAX_ITERATIONS
    time_limit: float | None = None  # s
    weights: tuple | None = None  # min_norm weights
    zone_weight: float | None = None  # energy_zone's w
    start: str = "auto"  # gpm: all_ones | pseudo_inverse | warm_start | auto
    preconditioner: str = DEFAULT_PRECONDITIONER  # gpm: diagonal (scaled) | none (the paper's plain method)
    solver: str | None = None  # cvxpy: underlying solver
    saturation: str = "least_squares"  # what a wrench beyond reach becomes (SATURATION_MODES)
    wrench_weights: tuple | None = None  # (w_x, w_y, w_z) of the least-squares misfit
    polygon_sides: int = DEFAULT_POLYGON_SIDES  # QP backends: sides of the polygon inscribed in each circle


@dataclass(frozen=True, eq=False)
class AllocationProblem:
    """Find tau with C^T tau = wrench, lower <= tau <= upper, minimising criterion (docs/spec.md section 4)."""

    C: np.ndarray  # (m, 3)
    wrench: np.ndarray  # (3,)
    lower: np.ndarray  # (m,)
    upper: np.ndarray  # (m,)
    joint_velocity: np.ndarray  # (m,), zeros when unknown
    criterion: Criterion
    options: Options
    warm_start: np.ndarray | None = None
    scaling: np.ndarray | None = None  # diagonal of B (Eq. 27): r_i for rolling, b_i for steering joints
    structure_key: tuple = ()  # identifies problems with the same sparsity/sizes (for solver caches)
    velocity_known: bool = False  # joint velocities (or a twist) were given: the result reports the power
    contact: Contact | None = None  # friction circles (traction.model = "circle"); None: the box alone
    # the robot's transmissions (allocator.transmission): C, the limits and joint_velocity are then the motors'
    transmission: Any = None
    # max_k |F_k|, which the shared checks of every step read: computed with the problem (max_abs)
    wrench_magnitude: float = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "wrench_magnitude", max_abs(self.wrench))

    @property
    def m(self) -> int:
        return self.C.shape[0]

    # the widest range of the limits, which only a torque outside them needs (computed on first use)
    @cached_property
    def widest_limit(self) -> float:
        """max_j (upper_j - lower_j)."""
        return float((self.upper - self.lower).max()) if self.upper.size else 0.0


def max_abs(vector: np.ndarray) -> float:
    """max_k |v_k| (NaN if v holds a NaN; 0 for no values) in Python floats: for the three values of a wrench
    or a wrench residual, a third of a numpy reduction."""
    values = [abs(v) for v in vector.tolist()]
    total = sum(values)  # of values >= 0: NaN exactly when one of them is
    return max(values, default=0.0) if total == total else math.nan


@dataclass(eq=False)
class Solution:
    """What a backend returns: torques and its own account of the solve."""

    torques: np.ndarray | None
    status: str  # "optimal" | "infeasible" | "failed" | "max_iterations"
    iterations: int | None = None
    message: str = ""
    info: dict = field(default_factory=dict)
    # (torques, r, max |r|) with r = F - C^T torques, when the backend checked that these torques are finite
    # and within the limits (solvers.qp.accept): the shared post-processing reuses r instead of computing it
    checked: tuple | None = field(default=None, repr=False)


def joint_saturation(torques, lower, upper) -> np.ndarray:
    """Per joint: -1 where the torque is at its lower limit, +1 at its upper limit, 0 inside (docs/spec.md section 8;
    tolerance SATURATION_TOL * (1 + |limit|)). A joint with lower == upper (a motor fixed at a torque) is at
    both and reports -1 when its torque is the limit. Integers (int8), one per joint."""
    tau = np.asarray(torques, dtype=float)
    lo = np.asarray(lower, dtype=float)
    up = np.asarray(upper, dtype=float)
    if tau.shape != lo.shape or tau.shape != up.shape:
        raise ValueError(f"torques {tau.shape}, lower {lo.shape} and upper {up.shape} must have one shape")
    flags = np.empty(tau.shape, dtype=np.int8)
    t, l, u = kernel_arrays(tau.ravel(), lo.ravel(), up.ravel())
    saturation_flags(t, l, u, flags.reshape(-1))
    return flags


@inline_kernel
def saturation_flags(tau: np.ndarray, lower: np.ndarray, upper: np.ndarray, flags: np.ndarray) -> None:
    """joint_saturation's flags into flags (int8): -1 within SATURATION_TOL (1 + |l|) of the lower limit, else +1
    within SATURATION_TOL (1 + |u|) of the upper one, else 0."""
    for j in range(tau.shape[0]):
        t, lj, uj = tau[j], lower[j], upper[j]
        if t <= lj + SATURATION_TOL * (1.0 + abs(lj)):
            flags[j] = -1
        elif t >= uj - SATURATION_TOL * (1.0 + abs(uj)):
            flags[j] = 1
        else:
            flags[j] = 0


@dataclass(frozen=True)
class AllocationResult:
    """The result of allocate(): docs/spec.md section 7's fields plus diagnostics."""

    torques: np.ndarray
    status: str  # "optimal" | "saturated"
    criterion: str
    backend: str
    iterations: int | None
    wrench_residual: float  # ||C^T tau - F||_inf
    solve_time_ms: float
    unallocated_wrench: np.ndarray | None = None
    message: str = ""
    converged: bool = True  # False when the backend stopped at its iteration or time cap, or when an "optimal"
    # answer failed its certificate (see message)
    certified: bool = False  # "optimal" and the certificate holds: H(tau) - H* <= optimality_gap <= tolerance
    optimality_gap: float = float("nan")  # the certificate's bound on H(tau) - H* (allocator/certificate.py)
    optimality_measure: Callable[[], float] | None = field(default=None, repr=False, compare=False)
    lower: np.ndarray | None = field(default=None, repr=False)  # the limits the step was solved in
    upper: np.ndarray | None = field(default=None, repr=False)
    fixed_joints: tuple = ()  # joints whose torque was fixed (failed motors, lower == upper), 0-based
    lost_directions: np.ndarray | None = None  # (k, 3) wrench directions no remaining torque produces
    traction_model: str = "box"  # "box" (Eq. 33) | "circle" (second-order cones) | "polygon" (inscribed k-gons)
    polygon_sides: int | None = None  # "polygon": k; the polygon holds cos(pi / k) of each circle's radius
    normal_forces: np.ndarray | None = None  # circle traction: N per wheel with load transfer (N)
    lifted_wheels: tuple = ()  # circle traction: wheels that lift off (0-based)
    contact_utilisation: np.ndarray | None = None  # circle traction: ||f_i|| / (mu N_i) per wheel
    joint_names: tuple[str, ...] | None = None  # the robot's joint names, when it has them (joint order)
    warnings: tuple[str, ...] = ()  # valid but implausible input (the robot's plausibility warnings)
    # H(tau) and the exact power (postprocess.finish and the compiled step give values; a callable is evaluated
    # on first access)
    objective_measure: Callable[[], float] | float = field(default=float("nan"), repr=False, compare=False)
    power_measure: Callable[[], Power | None] | Power | None = field(default=None, repr=False, compare=False)
    # with a transmission (docs/spec.md section 9): `torques` are the motors' and these the joints', G^T tau_m (N m)
    joint_torques: np.ndarray | None = None

    @classmethod
    def of(cls, fields: dict[str, Any], **values: Any) -> AllocationResult:
        """AllocationResult(**fields, **values), every field written at once: fields is result_fields' (every field,
        checked there once: what the results of one compiled step share), values this result's own. The frozen
        __init__'s one assignment per field cost ~9 us of a ~40 us compiled step (docs/benchmarks.md)."""
        result = object.__new__(cls)
        state = result.__dict__
        state.update(fields)
        state.update(values)
        return result

    def __repr__(self) -> str:
        return (f"AllocationResult(status={self.status!r}, torques={self.torques!r}, objective={self.objective!r}, "
                f"criterion={self.criterion!r}, backend={self.backend!r}, iterations={self.iterations!r}, "
                f"wrench_residual={self.wrench_residual!r}, unallocated_wrench={self.unallocated_wrench!r})")

    @cached_property
    def objective(self) -> float:
        """H(tau), the criterion's value at the returned torques (on the joints left free)."""
        m = self.objective_measure
        return float(m() if callable(m) else m)

    @cached_property
    def power(self) -> Power | None:
        """The exact (delta = 0) power split of Eq. 14 when the joint velocities are known, else None."""
        m = self.power_measure
        return m() if callable(m) else m

    @property
    def traction_exact(self) -> bool:
        """Whether the traction constraint was solved exactly (box or cones) rather than by a polygon."""
        return self.traction_model != "polygon"

    @cached_property
    def optimality(self) -> float:
        """KKT residual (projected gradient in the null space, sign-corrected at active limits); NaN when
        saturated. Computed on first access: a control loop that does not read it does not pay for it."""
        return float("nan") if self.optimality_measure is None else float(self.optimality_measure())

    @cached_property
    def joint_saturation(self) -> np.ndarray:
        """m integers: -1 at the lower limit, +1 at the upper limit, 0 inside (docs/spec.md section 8), for an
        upstream controller's anti-windup. All 0 when the result carries no limits."""
        if self.lower is None or self.upper is None:
            return np.zeros(np.shape(self.torques), dtype=np.int8)
        return joint_saturation(self.torques, self.lower, self.upper)

    def to_dict(self) -> dict:
        d = {
            "torques": self.torques.tolist(),
            "status": self.status,
            "objective": self.objective,
            "criterion": self.criterion,
            "backend": self.backend,
            "iterations": self.iterations,
            "wrench_residual": self.wrench_residual,
            "solve_time_ms": self.solve_time_ms,
            "optimality": self.optimality,
            "joint_saturation": self.joint_saturation.tolist(),
        }
        if self.unallocated_wrench is not None:
            d["unallocated_wrench"] = self.unallocated_wrench.tolist()
        if self.power is not None:
            d["power"] = self.power._asdict()
        if self.lost_directions is not None and len(self.lost_directions):
            d["lost_directions"] = self.lost_directions.tolist()
        if self.fixed_joints:
            d["fixed_joints"] = list(self.fixed_joints)
        if self.normal_forces is not None:
            d["traction_model"] = self.traction_model
            d["traction_exact"] = self.traction_exact
            if self.polygon_sides is not None:
                d["polygon_sides"] = self.polygon_sides
            d["normal_forces"] = self.normal_forces.tolist()
            d["lifted_wheels"] = list(self.lifted_wheels)
            if self.contact_utilisation is not None:
                d["contact_utilisation"] = self.contact_utilisation.tolist()
        if self.joint_torques is not None:
            d["joint_torques"] = self.joint_torques.tolist()
        if self.message:
            d["message"] = self.message
        d["converged"] = self.converged
        d["certified"] = self.certified
        d["optimality_gap"] = self.optimality_gap
        return d


# every field of an AllocationResult, those without a default, and the defaults of the others (all immutable)
_RESULT_FIELDS = frozenset(f.name for f in fields(AllocationResult))
_RESULT_REQUIRED = frozenset(f.name for f in fields(AllocationResult) if f.default is MISSING)
_RESULT_DEFAULTS = {f.name: f.default for f in fields(AllocationResult) if f.default is not MISSING}


def result_fields(*per_result: str, **values: Any) -> dict[str, Any]:
    """The fields of AllocationResult.of: the defaults, then values; per_result names the fields each result
    gives of its own (with the values, the required ones). A name that is no field is a TypeError."""
    unknown = sorted((values.keys() | set(per_result)) - _RESULT_FIELDS)
    missing = sorted(_RESULT_REQUIRED - values.keys() - set(per_result))
    if unknown or missing:
        raise TypeError(f"AllocationResult fields: unknown {unknown}, missing {missing}")
    return {**_RESULT_DEFAULTS, **values}
