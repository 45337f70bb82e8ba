"""Where the robot's weight is and where the floor holds it up: the inputs of the load split (docs/model.md,
"Normal forces", Eqs. T1-T5 of allocator.traction).

The split belongs to the dynamics model (docs/spec.md section 9):

- `paper`: the paper's own loads, one static N per wheel (Eq. 33's): each PCW's mass and its support at its
  steering axis p_i, whatever the steering;
- `rigid`: the physics: each tyre touches the floor at its contact point p_i - b_i e_i(phi_i), and the masses
  are where the bodies put them, the platform's at its mass centre, each caster link's at p_i + d_c,i(phi_i)
  and each wheel's at its centre (above the contact point), so the loads change with the steering.

Either way N is the least-norm N >= 0 balancing the weight and the moments about the horizontal axes
(allocator.traction.normal_forces): exact for three wheels, and for more (statically indeterminate on a rigid
platform) the split of identical unilateral springs under it.
"""

from __future__ import annotations

import numpy as np

from . import traction
from .bodies import Bodies

SPLIT_CONDITION = 1e-6  # the Cholesky factor's smallest to largest diagonal: below it, the pseudo-inverse


def contact_points(x: np.ndarray, y: np.ndarray, offset: np.ndarray, steering: np.ndarray) -> tuple[np.ndarray,
                                                                                                    np.ndarray]:
    """The tyres' contact points p_i - b_i e_i(phi_i) in the platform frame: (x_c, y_c), each shape (n,)."""
    return x - offset * np.cos(steering), y - offset * np.sin(steering)


def load_split(A: np.ndarray) -> tuple[np.ndarray, bool]:
    """(A^+, rank(A) == 3) of the support A = [1; x_c; y_c]: A^T (A A^T)^-1 through a Cholesky factorisation
    when A A^T is well conditioned (a rigid robot's per-step path: two 3 x 3 factorisations instead of two
    SVDs), else the pseudo-inverse and its rank (contact points on a line)."""
    G = A @ A.T
    try:
        d = np.diag(np.linalg.cholesky(G))
    except np.linalg.LinAlgError:
        d = None
    if d is not None and d.min() > SPLIT_CONDITION * d.max():
        return np.linalg.solve(G, A).T, True
    return traction.load_split_matrix(A), bool(np.linalg.matrix_rank(A) == 3)


def rigid_support(x: np.ndarray, y: np.ndarray, offset: np.ndarray, bodies: Bodies, platform_mass: float,
                  platform_com: tuple[float, float], steering: np.ndarray) -> tuple[np.ndarray, tuple[float, float]]:
    """A rigid robot's support at this steering: A = [1; x_c; y_c] (3, n) of the contact points, and the mass
    centre of every body where it is (the platform's at its mass centre, each caster link's at
    p_i + along e_i + across n_i, each wheel's at its centre above the contact point)."""
    c, s = np.cos(steering), np.sin(steering)
    A = np.empty((3, len(x)))
    A[0] = 1.0
    A[1], A[2] = contact_points(x, y, offset, steering)
    along, across = bodies.caster_com[:, 0], bodies.caster_com[:, 1]
    mc, mw = bodies.caster_mass, bodies.wheel_mass
    total = platform_mass + mc.sum() + mw.sum()
    cx = platform_mass * platform_com[0] + mc @ (x + along * c - across * s) + mw @ A[1]
    cy = platform_mass * platform_com[1] + mc @ (y + along * s + across * c) + mw @ A[2]
    return A, (float(cx / total), float(cy / total))
