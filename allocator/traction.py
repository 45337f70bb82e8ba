"""Traction under the friction-circle model (issue 15, docs/spec.md section 8): load transfer, lift-off, contact forces.

One function per equation of docs/model.md ("Traction: friction circles and load transfer"):

- load_balance_rhs: the right-hand side b of A N = b, the vertical force and the moments about the x and y
  axes with the inertial force M a_c acting at the mass centre, at height h (Eqs. T1-T3);
- com_acceleration: the mass centre's horizontal acceleration from the platform's (a_x, a_y, omega_dot);
- load_split_matrix: the least-norm split A^+ = A^T (A A^T)^-1 for more than three wheels (Eq. T4);
- normal_forces: N with lift-off: the least-norm N >= 0 with A N = b (identical unilateral springs under a
  rigid platform, Eq. T5); a wheel that would pull on the floor lifts off (N_i = 0);
- contact_forces / utilisation: f_i = (tau_roll,i / r_i, tau_steer,i / b_i) and ||f_i|| / (mu N_i) (Eq. T6);
- polygon_normals: the inscribed regular k-gon the QP backends use for the circle (Eq. T7);
- into_circles: radial scaling of each wheel's contact force into its circle (the final guarantee).

Everything here is plain numpy on small arrays (n <= 32 wheels); nothing imports a solver.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GRAVITY = 9.81
SPLIT_TOL = 1e-12  # relative: the balance A N = b is met to this times M g
TRACTION_MODELS = ("box", "circle")


@dataclass(frozen=True, eq=False)
class Contact:
    """The friction circles of one step, in the problem's joint indices (AllocationProblem.contact).

    Per contact wheel k (wheels that carry load and have a free joint): joints[k] = (rolling, steering)
    joint index in the problem's tau (-1 where that joint's torque is fixed and moved to the wrench),
    inv_lever[k] = (1 / r_i, 1 / b_i), bound[k] = the radius of the circle in force units (mu N_i, or less
    where a fixed joint already uses part of it). ||(inv_lever * tau[joints])|| <= bound.
    polygon: 0 = the exact circle (second-order cone); k >= 3 = its inscribed regular k-gon (QP backends)."""

    joints: np.ndarray  # (k, 2) int
    inv_lever: np.ndarray  # (k, 2)
    bound: np.ndarray  # (k,)
    normal_forces: np.ndarray  # (n,) N per wheel of the robot (lifted wheels: 0)
    wheel_inv_lever: np.ndarray  # (n, 2) (1 / r_i, 1 / b_i) of every wheel of the robot
    mu: float
    lifted: tuple = ()  # 0-based wheels that lift off
    polygon: int = 0

    @property
    def signature(self) -> tuple:
        """What fixes the sparsity of the constraint rows (a part of AllocationProblem.structure_key)."""
        return (tuple(map(tuple, self.joints.tolist())), self.polygon)

    def wheel_utilisation(self, tau_full: np.ndarray) -> np.ndarray:
        """||f_i|| / (mu N_i) for every wheel of the robot at the full torque vector (Eq. T6)."""
        f = np.asarray(tau_full, dtype=float).reshape(-1, 2) * self.wheel_inv_lever
        norm = np.sqrt((f * f).sum(axis=1))
        with np.errstate(divide="ignore", invalid="ignore"):
            u = norm / (self.mu * self.normal_forces)
        return np.where(norm == 0.0, 0.0, u)

    def forces(self, tau: np.ndarray) -> np.ndarray:
        """(k, 2) contact forces of the contact wheels at tau (0 for a fixed joint's column)."""
        t = np.where(self.joints >= 0, np.asarray(tau)[np.maximum(self.joints, 0)], 0.0)
        return t * self.inv_lever


# --- Eqs. T1-T3: the balance of the vertical force and of the moments about x and y ------------------------
def com_acceleration(acceleration: np.ndarray, com: tuple[float, float]) -> np.ndarray:
    """The mass centre's horizontal acceleration (a_x - omega_dot c_y, a_y + omega_dot c_x) for the platform's
    body-frame (a_x, a_y, omega_dot) at the reference point (the centripetal -omega^2 c is not included)."""
    a = np.asarray(acceleration, dtype=float)
    return np.array([a[0] - a[2] * com[1], a[1] + a[2] * com[0]])


def load_balance_rhs(total_mass: float, com: tuple[float, float], com_height: float,
                     com_accel: np.ndarray) -> np.ndarray:
    """b of A N = b, A = [1; x; y] (3 x n): sum N = M g, sum x_i N_i = M (g c_x - h a_x),
    sum y_i N_i = M (g c_y - h a_y) (moments about the y and x axes through the ground origin, with gravity and
    the inertial force -M a at the mass centre (c_x, c_y, h); the contact forces act in the ground plane and
    have no moment about horizontal axes through it)."""
    M, h = total_mass, com_height
    return M * np.array([GRAVITY, GRAVITY * com[0] - h * com_accel[0], GRAVITY * com[1] - h * com_accel[1]])


# --- Eq. T4: the least-norm split ---------------------------------------------------------------------------
def balance_matrix(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """A = [1; x; y], shape (3, n)."""
    return np.vstack([np.ones_like(x), x, y])


def load_split_matrix(A: np.ndarray) -> np.ndarray:
    """A^+ (n x 3): N = A^+ b is the least-norm solution of A N = b (A^T (A A^T)^-1 when the wheels are not
    collinear; the least-squares least-norm pseudo-inverse otherwise, as static_normal_forces)."""
    return np.linalg.pinv(A)


# --- Eq. T5: lift-off ---------------------------------------------------------------------------------------
class TippingError(ValueError):
    """No N >= 0 balances the moments: the zero-moment point lies outside the wheels' support polygon."""


def normal_forces(A: np.ndarray, split: np.ndarray, b: np.ndarray, full_rank: bool = True,
                  max_iterations: int = 200) -> tuple[np.ndarray, tuple]:
    """(N, lifted wheels): the least-norm N >= 0 with A N = b (Eq. T5).

    Fast path: N = A^+ b (Eq. T4) when it has no negative entry. Otherwise the wheels that would pull lift off:
    min ||N||^2 s.t. A N = b, N >= 0, whose KKT conditions give N = max(0, A^T lam) (the rigid platform on
    identical unilateral springs), solved for the 3 multipliers lam by Newton's method on the dual with a
    backtracking line search (the dual is convex and piecewise quadratic: finitely many steps).
    Raises TippingError when no N >= 0 balances (the robot tips over). For collinear wheels (rank A < 3,
    e.g. two wheels) the least-squares split, negatives clipped."""
    N = split @ b
    if N.min() >= 0.0:
        return N, ()
    if not full_rank:
        N = np.maximum(N, 0.0)
        return N, tuple(int(i) for i in np.flatnonzero(N == 0.0))
    tol = SPLIT_TOL * (1.0 + abs(b[0]))
    AAt = A @ A.T
    lam = np.linalg.solve(AAt, b)
    ridge = 1e-12 * float(np.trace(AAt))

    def dual(lam_):
        v = np.maximum(A.T @ lam_, 0.0)
        return 0.5 * float(v @ v) - float(b @ lam_), A @ v - b

    phi, grad = dual(lam)
    for _ in range(max_iterations):
        size = np.abs(grad).max()  # max |A N - b|
        if size <= tol:
            break
        S = (A.T @ lam) > 0
        AS = A[:, S]
        # the generalised Hessian A_S A_S^T, with a tiny ridge where fewer than 3 wheels are on (a
        # transient of the iteration or, if it persists, tipping)
        d = -np.linalg.solve(AS @ AS.T + ridge * np.eye(3), grad)
        t = 1.0
        for _ in range(60):
            phi_t, grad_t = dual(lam + t * d)
            # Armijo on the dual, or a step that halves the residual A N - b: near the solution the dual's
            # decrease is below its rounding (phi ~ M g times the multipliers) while the residual still falls
            if phi_t <= phi + 1e-4 * t * float(grad @ d) or np.abs(grad_t).max() <= 0.5 * size:
                break
            t *= 0.5
        else:
            break  # no step makes progress: at the rounding floor (the residual check below decides)
        lam, phi, grad = lam + t * d, phi_t, grad_t
    else:
        raise TippingError("no N >= 0 balances the moments (the dual of the load split is unbounded)")
    N = np.maximum(A.T @ lam, 0.0)
    if np.abs(A @ N - b).max() > 1e3 * tol:
        raise TippingError("no N >= 0 balances the moments")
    return N, tuple(int(i) for i in np.flatnonzero(N == 0.0))


# --- Eq. T6: contact forces and their utilisation -----------------------------------------------------------
def contact_forces(tau: np.ndarray, radius: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """(n, 2) contact forces f_i = (tau_roll,i / r_i, tau_steer,i / b_i) (joint order of docs/spec.md section 1)."""
    t = np.asarray(tau, dtype=float).reshape(-1, 2)
    return t / np.column_stack([radius, offset])


def utilisation(tau: np.ndarray, radius: np.ndarray, offset: np.ndarray, bound: np.ndarray) -> np.ndarray:
    """||f_i|| / (mu N_i) per wheel (0 where both are 0, inf where a wheel without load is asked for force)."""
    f = np.linalg.norm(contact_forces(tau, radius, offset), axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = f / bound
    return np.where(f == 0.0, 0.0, u)


# --- Eq. T7: the inscribed polygon --------------------------------------------------------------------------
def polygon_normals(sides: int) -> tuple[np.ndarray, float]:
    """(k, 2) outward facet normals of the regular k-gon inscribed in the unit circle (vertices at angles
    2 pi j / k, so the axes' extremes f = (+-1, 0) are vertices for even k) and its apothem cos(pi / k):
    n_j . f <= cos(pi / k) R for every j <=> f in the k-gon inscribed in the circle of radius R."""
    ang = (2 * np.arange(sides) + 1) * np.pi / sides
    return np.column_stack([np.cos(ang), np.sin(ang)]), float(np.cos(np.pi / sides))


def gauge(tau: np.ndarray, contact: Contact) -> np.ndarray:
    """Per contact wheel, how far out its force is: ||f|| / bound for circles, max_j n_j . f / (cos(pi/k)
    bound) for polygons (<= 1: inside)."""
    f = contact.forces(tau)
    with np.errstate(divide="ignore", invalid="ignore"):
        if contact.polygon:
            normals, apothem = polygon_normals(contact.polygon)
            g = (f @ normals.T).max(axis=1) / (apothem * contact.bound)
        else:
            g = np.sqrt((f * f).sum(axis=1)) / contact.bound
    return np.where(np.isnan(g), 0.0, g)


def into_contact(tau: np.ndarray, contact: Contact, margin: float = 1e-12) -> np.ndarray:
    """tau with each contact wheel's force scaled radially into its circle or polygon (gauge <= 1 - margin)."""
    g = gauge(tau, contact)
    over = g > 1.0 - margin
    if not over.any():
        return np.asarray(tau, dtype=float)
    out = np.array(tau, dtype=float)
    scale = np.where(over, (1.0 - margin) / np.where(over, g, 1.0), 1.0)
    for c in range(2):
        j = contact.joints[:, c]
        sel = over & (j >= 0)
        out[j[sel]] *= scale[sel]
    return out


def into_circles(tau: np.ndarray, contact: Contact, margin: float = 1e-12) -> np.ndarray:
    """tau with each contact wheel's force scaled radially into (1 - margin) of its circle where it is outside
    (solver tolerances leave ~1e-10 violations); a no-op (the same array) when every wheel is inside."""
    f = contact.forces(tau)
    norm = np.sqrt((f * f).sum(axis=1))
    over = norm > contact.bound
    if not over.any():
        return tau
    out = np.array(tau, dtype=float)
    scale = np.where(over, (1.0 - margin) * contact.bound / np.where(norm > 0, norm, 1.0), 1.0)
    for c in range(2):
        j = contact.joints[:, c]
        sel = over & (j >= 0)
        out[j[sel]] *= scale[sel]
    return out
