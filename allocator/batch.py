"""Batches of independent states (docs/spec.md section 9): `Allocator.step_batch` takes arrays of N states and returns a
`BatchResult` of arrays, for sweeps, datasets and learning.

A backend with a compiled control step (the dual's, solvers/dual_step.py) runs every state through it in one
compiled loop: the same step, checks and certificate as one `Allocator.step`. Every state it does not certify
(a wrench beyond reach first of all: the saturation step needs the certified closest wrench), and every state of
the other backends, goes through the Python control step path (`interface.run`) on its own, so a state's answer
is the one `step` gives it from a fresh start.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .errors import AllocationInputError
from .problem import AllocationResult
from .robot import Robot
from .transmission import Transmission
from .validation import MAX_MAGNITUDE


@dataclass(frozen=True, eq=False)
class BatchResult:
    """N independent allocations as arrays (row k: state k)."""

    torques: np.ndarray  # (N, m) N m, joint order of docs/spec.md section 1, always within the limits
    status: np.ndarray  # (N,) "optimal" | "saturated"
    objective: np.ndarray  # (N,) the criterion's value at the torques (on the free joints)
    wrench_residual: np.ndarray  # (N,) ||C^T tau - F||_inf
    joint_saturation: np.ndarray  # (N, m) int8: -1 at the lower limit, +1 at the upper, 0 inside
    unallocated_wrench: np.ndarray  # (N, 3) F - C^T tau where saturated, 0 where optimal
    iterations: np.ndarray  # (N,) the backend's iterations, -1 where it does not say
    lower: np.ndarray  # (N, m) the limits each state was solved in (N m)
    upper: np.ndarray
    criterion: str
    backend: str
    solve_time_ms: float  # the whole batch
    # (N, m) N m: with a transmission, the joint torques G^T tau_m of each row (`torques` are then the motors');
    # None without one (docs/spec.md section 9)
    joint_torques: np.ndarray | None = None
    # (N, 3) W: each row's exact (delta = 0) power (output, loss, total), Eq. 14, when joint velocities are known
    power: np.ndarray | None = None
    # (N,) bool: the row is "optimal" and its certificate holds (allocator/certificate.py), as
    # AllocationResult.certified; (N,) the certificate's bound on H(tau) - H* (nan where not certified)
    certified: np.ndarray | None = None
    optimality_gap: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.torques.shape[0])


def state_array(values: object, columns: int, field: str, rows: int | None = None) -> np.ndarray:
    """values as a float array (rows, columns), finite and at most MAX_MAGNITUDE, or AllocationInputError naming
    the first bad entry (`steering[k]`, `wrench[k][i]`)."""
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise AllocationInputError(field, f"must be an array of states with {columns} numbers each") from None
    if arr.ndim != 2 or arr.shape[1] != columns or (rows is not None and arr.shape[0] != rows):
        want = f"({'N' if rows is None else rows}, {columns})"
        raise AllocationInputError(field, f"must have shape {want}, got {arr.shape}")
    bad = ~np.isfinite(arr) | (np.abs(arr) > MAX_MAGNITUDE)
    if bad.any():
        k, i = (int(v) for v in np.argwhere(bad)[0])
        raise AllocationInputError(f"{field}[{k}][{i}]", f"must be finite and at most {MAX_MAGNITUDE:g} in "
                                   f"magnitude, got {arr[k, i]!r}")
    return arr


def batch_states(robot: Robot, steering: object, wrench: object, joint_velocity: object = None,
                 twist: object = None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(steering (N, n), F (N, 3), joint velocities (N, m) or None), checked; a twist (N, 3) becomes each row's
    joint velocities C_k twist_k (Eq. 5)."""
    if joint_velocity is not None and twist is not None:
        raise AllocationInputError("twist", "give joint_velocity or twist, not both")
    phi = state_array(steering, robot.n, "steering")
    F = state_array(wrench, 3, "wrench", phi.shape[0])
    qd = None
    if joint_velocity is not None:
        qd = state_array(joint_velocity, robot.m, "joint_velocity", phi.shape[0])
    elif twist is not None:
        qd = np.einsum("kjc,kc->kj", robot.constraint_matrices_of(phi),
                       state_array(twist, 3, "twist", phi.shape[0]))
    return phi, F, qd


STATUS_DTYPE = "<U9"  # BatchResult.status: AllocationResult's statuses, "optimal" or "saturated", as fixed-width text


@dataclass(frozen=True, eq=False)
class BatchRows:
    """The rows of a batch as a batch solver (the compiled control step) left them, each array row k for state k:
    the rows in `solved` are whole, certified answers; assemble_batch fills the others (their content here is
    not read)."""

    solved: np.ndarray  # (N,) bool
    torques: np.ndarray  # (N, m)
    lower: np.ndarray  # (N, m)
    upper: np.ndarray  # (N, m)
    objective: np.ndarray  # (N,)
    iterations: np.ndarray  # (N,) int
    gap: np.ndarray  # (N,) the certificate's bound
    residual: np.ndarray  # (N,) max |F - C^T tau|
    saturation: np.ndarray  # (N, m) int8, joint_saturation's flags
    power: np.ndarray | None  # (N, 3) (output, loss, total) when the joint velocities are known

    @classmethod
    def none_solved(cls, N: int, m: int, velocity_known: bool) -> BatchRows:
        """The rows of a backend without a batch solver: every one for assemble_batch to fill."""
        return cls(np.zeros(N, dtype=bool), np.zeros((N, m)), np.zeros((N, m)), np.zeros((N, m)), np.zeros(N),
                   np.full(N, -1), np.full(N, np.nan), np.zeros(N), np.zeros((N, m), dtype=np.int8),
                   np.zeros((N, 3)) if velocity_known else None)


def assemble_batch(rows: BatchRows, step: Callable[[int], AllocationResult], criterion: str, name: str,
                   elapsed: Callable[[], float], transmission: Transmission | None = None) -> BatchResult:
    """The BatchResult of a batch: the rows in rows.solved as the batch solver left them (each certified: the
    same checks as one step's), every other one from step(k) (the Python control step path), field by field as
    that step's result gives it. With a transmission, each row's joint torques G^T tau_m (Eq. G2)."""
    N = rows.solved.shape[0]
    tau, lower, upper, power = rows.torques, rows.lower, rows.upper, rows.power
    status = np.full(N, "optimal", dtype=STATUS_DTYPE)
    unallocated = np.zeros((N, 3))
    certified = rows.solved.copy()
    gap = np.where(rows.solved, rows.gap, np.nan)
    for k in np.flatnonzero(~rows.solved):
        r = step(int(k))
        certified[k], gap[k] = r.certified, r.optimality_gap
        tau[k] = r.torques
        status[k] = r.status
        rows.objective[k] = r.objective
        rows.iterations[k] = -1 if r.iterations is None else r.iterations
        rows.residual[k] = r.wrench_residual
        if r.unallocated_wrench is not None:
            unallocated[k] = r.unallocated_wrench
        if r.lower is not None and r.upper is not None:
            lower[k], upper[k] = r.lower, r.upper
        rows.saturation[k] = r.joint_saturation
        if power is not None and r.power is not None:
            power[k] = r.power
    joints = None if transmission is None else tau @ transmission.block  # row k: G^T tau_m,k
    return BatchResult(tau, status, rows.objective, rows.residual, rows.saturation, unallocated, rows.iterations,
                       lower, upper, criterion, name, elapsed(), joints, power, certified, gap)
