"""Fixed joints (failed or stuck motors, limits with lower == upper): found, and taken out of the problem
before a backend sees it. The free joints carry the wrench left after the fixed ones,
C_f^T tau_f = F - C_x^T tau_x; `postprocess.finish` puts the fixed torques back."""

from __future__ import annotations

import dataclasses

import numpy as np

from .compiled import kernel, kernel_arrays
from .criteria import Criterion
from .problem import AllocationProblem
from .traction import Contact

# a joint whose limits lie within FIXED_WIDTH + 1e-9 (|l| + |u|) of each other is fixed at their midpoint (a
# failed or stuck motor; a nearly failed one, where 5e-8 N m of freedom is far below any torque resolution and
# only makes the problem ill-conditioned: barrier curvatures of 1e15 and more)
FIXED_WIDTH = 1e-7


def fixed_mask(lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Joints whose torque is fixed (failed motors, limits with lower == upper): is_fixed per joint."""
    lo, up = kernel_arrays(np.ravel(lower), np.ravel(upper))
    out = np.empty(lo.shape, dtype=bool)
    fixed_into(lo, up, out)
    return out.reshape(np.shape(lower))


@kernel
def fixed_into(lower: np.ndarray, upper: np.ndarray, out: np.ndarray) -> None:
    """is_fixed of every joint into out."""
    for j in range(lower.shape[0]):
        out[j] = is_fixed(lower[j], upper[j])


@kernel
def is_fixed(lower: float, upper: float) -> bool:
    """Whether a joint's limits lie within FIXED_WIDTH + 1e-9 (|l| + |u|) of each other (fixed at their midpoint)."""
    return upper - lower <= FIXED_WIDTH + 1e-9 * (abs(lower) + abs(upper))


def reduce_fixed(problem: AllocationProblem, fixed: np.ndarray) -> tuple[AllocationProblem, np.ndarray]:
    """The problem on the free joints, the fixed ones moved to the wrench: C_f^T tau_f = F - C_x^T tau_x.
    Returns (reduced problem, tau_x on the fixed joints (midpoint of their limits))."""
    free = ~fixed
    tau_x = 0.5 * (problem.lower[fixed] + problem.upper[fixed])
    crit = problem.criterion
    lower, upper = problem.lower, problem.upper
    contact = problem.contact
    key_tail = tuple(problem.structure_key[1:])
    if contact is not None:
        lower, upper, contact = _reduce_contact(contact, fixed, lower, upper)
        key_tail = key_tail[:-1] + (None if contact is None else contact.signature,)
    sub_crit = Criterion(crit.name, lower[free], upper[free], problem.joint_velocity[free],
                         crit.kappa_a[free], crit.kappa_b[free], delta=crit.delta,
                         weights=None if crit.weights is None else crit.weights[free], zone_weight=crit.zone_weight)
    C = problem.C
    ws = None if problem.warm_start is None else problem.warm_start[free]
    m_free = int(free.sum())
    return AllocationProblem(C[free], problem.wrench - C[fixed].T @ tau_x, lower[free], upper[free],
                             problem.joint_velocity[free], sub_crit, problem.options, ws,
                             scaling=None if problem.scaling is None else problem.scaling[free],
                             structure_key=(m_free,) + key_tail,
                             velocity_known=problem.velocity_known, contact=contact), tau_x


def _reduce_contact(contact: Contact, fixed: np.ndarray, lower: np.ndarray,
                    upper: np.ndarray) -> tuple[np.ndarray, np.ndarray, Contact | None]:
    """The circles on the free joints: a wheel with both joints fixed leaves them (nothing left to choose);
    with one fixed at tau_x, its circle becomes a bound on the other, |tau_free| / lever <= sqrt((mu N)^2 -
    (tau_x / lever_x)^2) (tightened into the box); joint indices renumbered to the free joints."""
    lower, upper = lower.copy(), upper.copy()
    index = np.cumsum(~fixed) - 1
    keep = []
    for k, (ja, jb) in enumerate(contact.joints):
        fa, fb = fixed[ja], fixed[jb]
        if fa and fb:
            continue
        if fa or fb:
            jx, jf, cx, cf = (ja, jb, 0, 1) if fa else (jb, ja, 1, 0)
            used = 0.5 * (lower[jx] + upper[jx]) * contact.inv_lever[k, cx]
            room = np.sqrt(max(contact.bound[k] ** 2 - used * used, 0.0)) / contact.inv_lever[k, cf]
            lo_f, up_f = max(lower[jf], -room), min(upper[jf], room)
            if lo_f > up_f:  # the override's range misses the room left: the point of it nearest to 0
                lo_f = up_f = min(max(0.0, lower[jf]), upper[jf])
            lower[jf], upper[jf] = lo_f, up_f
            continue
        keep.append(k)
    if not keep:
        return lower, upper, None
    ks = np.array(keep)
    return lower, upper, dataclasses.replace(contact, joints=index[contact.joints[ks]],
                                             inv_lever=contact.inv_lever[ks], bound=contact.bound[ks])
