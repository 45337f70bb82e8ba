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

from . import energy as E
from .errors import AllocationInputError
from .problem import AllocationResult, joint_saturation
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
                 twist: object = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """(C (N, m, 3), F (N, 3), steering (N, n), joint velocities (N, m) or None), checked."""
    if joint_velocity is not None and twist is not None:
        raise AllocationInputError("twist", "give joint_velocity or twist, not both")
    phi = state_array(steering, robot.n, "steering")
    F = state_array(wrench, 3, "wrench", phi.shape[0])
    C = robot.constraint_matrices_of(phi)
    qd = None
    if joint_velocity is not None:
        qd = state_array(joint_velocity, robot.m, "joint_velocity", phi.shape[0])
    elif twist is not None:
        qd = np.einsum("kjc,kc->kj", C, state_array(twist, 3, "twist", phi.shape[0]))
    return C, F, phi, qd


def residuals(C: np.ndarray, F: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """F - C^T tau per state, (N, 3)."""
    return F - np.einsum("kjc,kj->kc", C, tau)


def assemble_batch(C: np.ndarray, F: np.ndarray, solved: np.ndarray, tau: np.ndarray, lower: np.ndarray,
                   upper: np.ndarray, objective: np.ndarray, iterations: np.ndarray, gap: np.ndarray,
                   step: Callable[[int], AllocationResult], criterion: str, name: str,
                   elapsed: Callable[[], float], transmission: Transmission | None = None,
                   motor_velocity: np.ndarray | None = None,
                   kappa: tuple[np.ndarray, np.ndarray] | None = None) -> BatchResult:
    """The BatchResult of a batch: the states in `solved` as the compiled control step left them (tau, lower,
    upper, objective, iterations, certificate gap: each of them certified), every other one by step(k) (the
    Python control step path). With a transmission, each row's joint torques G^T tau_m (Eq. G2); with the motors'
    velocities (N, m) and energy coefficients kappa = (kappa_a, kappa_b), each row's exact power (Eq. 14)."""
    N = tau.shape[0]
    status = np.full(N, "optimal", dtype=object)
    unallocated = np.zeros((N, 3))
    certified = solved.copy()
    gap = np.where(solved, gap, np.nan)
    for k in np.flatnonzero(~solved):
        r = step(int(k))
        certified[k], gap[k] = r.certified, r.optimality_gap
        tau[k] = r.torques
        status[k] = r.status
        objective[k] = r.objective
        iterations[k] = -1 if r.iterations is None else r.iterations
        if r.unallocated_wrench is not None:
            unallocated[k] = r.unallocated_wrench
        if r.lower is not None and r.upper is not None:
            lower[k], upper[k] = r.lower, r.upper
    residual = np.abs(residuals(C, F, tau)).max(axis=1)
    joints = None if transmission is None else tau @ transmission.block  # row k: G^T tau_m,k
    power = None
    if motor_velocity is not None and kappa is not None:
        out = E.output_power(tau, motor_velocity).sum(axis=1)
        loss = E.loss_power(tau, kappa[0], kappa[1]).sum(axis=1)
        power = np.column_stack([out, loss, out + loss])
    return BatchResult(tau, status.astype(str), objective, residual, joint_saturation(tau, lower, upper), unallocated,
                       iterations, lower, upper, criterion, name, elapsed(), joints, power, certified, gap)
