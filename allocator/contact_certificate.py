"""The optimality certificate under friction circles or their polygons (issue 26; allocator/certificate.py for
the box).

Under traction.model = "circle" each contact wheel's two joints (a, b) also share a set: the circle
||(s_a tau_a, s_b tau_b)|| <= beta (or the backend's inscribed polygon), so the problem is
min sum_j h_j s.t. C^T tau = F, tau in K = (the wheels' sets K_w = box_a x box_b cut by the circle) x (the
other joints' boxes). Dualising only the wrench, for any multiplier lam (g = C lam, phi_j = h_j - g_j x)

    H* >= lam^T F + sum_w min_{K_w} phi_w + sum_j min_{box_j} phi_j,

so with r = F - C^T tau, H(tau) - H* <= sum over the groups of (phi(tau) - min phi) - lam^T r (+ rounding), as
for the box. Each group's term is bounded from above by two lower bounds on min phi, both from convexity at
tau' (tau with the exact energy's kink band set onto the kink, where the subgradient s is taken):

- linear: min_K phi >= phi(tau') + min_{x in K} s^T (x - tau'): the support function of K (a wheel: box cut by
  the circle, extreme points in closed form; box cut by the polygon, the vertices of the lines' crossings);
  at an optimum s is minus a normal of K at tau and this term is 0, and near it (the circle being curved) it
  is of second order in the error of s's direction;
- quadratic: min phi >= phi(tau') - sum_j s_j^2 / (2 mu_j), mu_j the criterion's curvature floor.

The multiplier is fitted as for the box on the joints off their limits and off a kink, with a column per
active circle (its normal) or active polygon facet; where that bound is above the tolerance, a second fit
weights each row by 1 / sqrt(h_j''). Any multiplier gives a valid bound: the fit decides its tightness only.
The non-convex `paper` criterion gets stationarity: the largest |s_j| of a joint free to move against it, the
circles' normals in the fit.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from .certificate import EPS, LIMIT_BAND, _tolerance, curvature_floor
from .criteria import Criterion
from .traction import Contact, gauge, polygon_normals

ACTIVE = 1e-7  # a wheel whose force is within this (relative) of its set's boundary leans on it in the fit
SLACK = 1e-12  # relative: a crossing point of the boundary counts as in the set within this (conservative)


def certified_under_contact(crit: Criterion, C: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                            tau: np.ndarray, residual: np.ndarray, contact: Contact,
                            objective: float | None = None) -> tuple[bool, float]:
    """(whether tau is certified optimal over the box and the contact's sets, the bound, at least 0)."""
    if objective is None:
        objective = float(crit.values(tau).sum())
    tol = _tolerance(crit, tau, objective)
    bound = contact_gap_bound(crit, C, lower, upper, tau, residual, contact, tol=tol)
    if bound > tol and crit.convex:
        bound = min(bound, contact_gap_bound(crit, C, lower, upper, tau, residual, contact, weighted=True, tol=tol))
    return bound <= tol, max(bound, 0.0)


def contact_gap_bound(crit: Criterion, C: np.ndarray, lower: np.ndarray, upper: np.ndarray, tau: np.ndarray,
                      residual: np.ndarray, contact: Contact, weighted: bool = False,
                      tol: float = -np.inf) -> float:
    """The bound on H(tau) - H* of the module docstring (+inf where it cannot be formed); for `paper` the
    stationarity measure instead. residual: F - C^T tau. The least over the multipliers tried, stopping at the
    first at most tol."""
    tau = np.asarray(tau, dtype=float)
    kink = crit.subgradient_interval(tau)
    band = kink[0] != kink[1]  # the exact energy's kink band: the subgradient is taken at 0
    at = np.where(band, 0.0, tau)
    lo, hi = crit.subgradient_interval(at, kink_tol=0.0) if band.any() else kink
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        return float("inf")
    bound = np.inf
    for lam in _multipliers(crit, C, lower, upper, tau, lo, hi, contact, weighted):
        bound = min(bound, _bound_at(lam, crit, C, lower, upper, tau, at, lo, hi, residual, contact))
        if bound <= tol:
            break
    return float(bound)


def _bound_at(lam: np.ndarray, crit: Criterion, C: np.ndarray, lower: np.ndarray, upper: np.ndarray,
              tau: np.ndarray, at: np.ndarray, lo: np.ndarray, hi: np.ndarray, residual: np.ndarray,
              contact: Contact) -> float:
    """The bound (or `paper`'s stationarity measure) at one multiplier; tau' = at."""
    g = C @ lam
    s = np.clip(0.0, lo - g, hi - g)  # the subgradient of phi_j at tau'_j nearest to 0
    if not crit.convex:
        room_ok = np.where(s > 0, tau > lower + _band(lower, upper), tau < upper - _band(lower, upper))
        moving = room_ok & ~_on_active_wheel(tau, contact)
        return float(np.abs(s[moving]).max()) if moving.any() else 0.0
    with np.errstate(invalid="ignore", over="ignore"):
        h_tau, h_at = crit.values(tau), crit.values(at)
        shift = (h_tau - h_at) - g * (tau - at)  # phi(tau) - phi(tau'), 0 off the kink band
        slack = 4.0 * EPS * (np.abs(h_tau) + np.abs(h_at) + np.abs(g) * (np.abs(tau) + np.abs(at)))
    mu = curvature_floor(crit)
    with np.errstate(divide="ignore", invalid="ignore"):
        quad = np.where(mu > 0, s * s / (2.0 * np.where(mu > 0, mu, 1.0)), np.inf)
    quad = np.where(s == 0.0, 0.0, quad)
    # linear terms: a joint in no wheel, its box: min_{l<=x<=u} s x = s l (s > 0) or s u
    linear = s * at - np.where(s > 0, s * lower, s * upper)
    J = contact.joints
    real = J >= 0
    Jc = np.where(real, J, 0)
    S, X = np.where(real, s[Jc], 0.0), np.where(real, at[Jc], 0.0)  # (k, 2): a fixed joint's column at 0
    lo_w, up_w = np.where(real, lower[Jc], 0.0), np.where(real, upper[Jc], 0.0)
    low = wheel_linear_minima(S, lo_w, up_w, contact.inv_lever, contact.bound, contact.polygon)
    lin_w = (S * X).sum(axis=1) - low \
        + 4.0 * EPS * (np.abs(S) * (np.abs(X) + np.maximum(np.abs(lo_w), np.abs(up_w)))).sum(axis=1)
    quad_w = np.where(real, quad[Jc], 0.0).sum(axis=1)
    grouped = np.zeros(tau.shape, dtype=bool)
    grouped[J[real]] = True
    single = np.where(grouped, 0.0, np.minimum(np.maximum(linear, 0.0), quad))
    total = float((shift + slack + single).sum()) + float(np.minimum(lin_w, quad_w).sum())
    rho = tau.size * EPS * (2.0 * (np.abs(C).T @ np.abs(tau)) + np.abs(residual))
    total += -float(lam @ residual) + float(np.abs(lam) @ rho)
    return total if np.isfinite(total) else float("inf")


def wheel_linear_minimum(s: np.ndarray, box: np.ndarray, inv_lever: np.ndarray, beta: float,
                         polygon: int) -> float:
    """One wheel's wheel_linear_minima: s (2), box (2 x [low, high])."""
    return float(wheel_linear_minima(s[None], box[None, :, 0], box[None, :, 1], inv_lever[None],
                                     np.array([beta]), polygon)[0])


def wheel_linear_minima(s: np.ndarray, lower: np.ndarray, upper: np.ndarray, inv_lever: np.ndarray,
                        beta: np.ndarray, polygon: int) -> np.ndarray:
    """Per wheel (rows), min s^T x over lower <= x <= upper with f = inv_lever * x in the circle of radius beta
    (polygon 0) or in its inscribed polygon: the least value over the set's extreme points, in force
    coordinates (w = s / inv_lever): the circle's point along -w, the box's corners, the crossings of the box's
    edges with the circle; for a polygon, the crossings of every pair of its and the box's lines. Each is
    admitted within SLACK of the set (which can only lower the minimum: the bound stays valid); +inf where the
    set is empty."""
    lev = np.where(inv_lever > 0, inv_lever, 1.0)
    w = s / lev  # s^T x = w^T f
    R_lo, R_hi = lower * lev, upper * lev  # the box in force coordinates
    beta = np.asarray(beta, dtype=float)
    tol = SLACK * np.maximum(np.maximum(beta, np.maximum(np.abs(R_lo), np.abs(R_hi)).max(axis=1)), 1e-300)
    if polygon:
        P, inside = _polygon_points(R_lo, R_hi, beta, polygon, tol)
    else:
        P, inside = _circle_points(w, R_lo, R_hi, beta, tol)
    values = np.where(inside, np.einsum("kcd,kd->kc", P, w), np.inf)
    return values.min(axis=1)


def _circle_points(w: np.ndarray, R_lo: np.ndarray, R_hi: np.ndarray, beta: np.ndarray,
                   tol: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(candidates (k, 13, 2), which lie in the set) for the minimiser of w^T f over the box cut by the circle:
    the circle's point along -w, the 4 corners, the 8 crossings of the edges f_axis = e with the circle."""
    k = w.shape[0]
    nw = np.hypot(w[:, 0], w[:, 1])
    along = -beta[:, None] * w / np.where(nw > 0, nw, 1.0)[:, None]
    corners = np.stack([np.column_stack([R_lo[:, 0], R_lo[:, 1]]), np.column_stack([R_lo[:, 0], R_hi[:, 1]]),
                        np.column_stack([R_hi[:, 0], R_lo[:, 1]]), np.column_stack([R_hi[:, 0], R_hi[:, 1]])], axis=1)
    crossings = np.empty((k, 8, 2))
    meets = np.ones((k, 13), dtype=bool)
    c = 0
    for axis in (0, 1):
        for e in (R_lo[:, axis], R_hi[:, axis]):
            h = np.sqrt(np.maximum(beta * beta - e * e, 0.0))
            meets[:, 5 + c:7 + c] = (np.abs(e) <= beta + tol)[:, None]  # the edge's line meets the circle
            for v in (h, -h):
                crossings[:, c, axis], crossings[:, c, 1 - axis] = e, v
                c += 1
    P = np.concatenate([along[:, None, :], corners, crossings], axis=1)
    t = tol[:, None]
    inside = meets & (np.hypot(P[..., 0], P[..., 1]) <= beta[:, None] + t) \
        & (P[..., 0] >= R_lo[:, None, 0] - t) & (P[..., 0] <= R_hi[:, None, 0] + t) \
        & (P[..., 1] >= R_lo[:, None, 1] - t) & (P[..., 1] <= R_hi[:, None, 1] + t)
    return P, inside


def _polygon_points(R_lo: np.ndarray, R_hi: np.ndarray, beta: np.ndarray, sides: int,
                    tol: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(candidates (k, pairs, 2), which lie in the set): the crossings of every pair of the lines of the box
    and of the inscribed polygon n_i . f <= cos(pi / k) beta; those satisfying all of them are its vertices."""
    normals, apothem = polygon_normals(sides)
    A = np.vstack([normals, [[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]]])
    b = np.column_stack([np.outer(beta, np.full(sides, apothem)), R_hi[:, 0], -R_lo[:, 0], R_hi[:, 1], -R_lo[:, 1]])
    i, j = np.triu_indices(A.shape[0], 1)
    det = A[i, 0] * A[j, 1] - A[i, 1] * A[j, 0]
    ok = np.abs(det) > 1e-12
    i, j, det = i[ok], j[ok], det[ok]
    P = np.stack([(b[:, i] * A[j, 1] - b[:, j] * A[i, 1]) / det, (A[i, 0] * b[:, j] - A[j, 0] * b[:, i]) / det],
                 axis=2)
    inside = (np.einsum("kcd,ld->kcl", P, A) <= b[:, None, :] + tol[:, None, None]).all(axis=2)
    return P, inside


def _band(lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    return LIMIT_BAND * (1.0 + upper - lower)


def _on_active_wheel(tau: np.ndarray, contact: Contact) -> np.ndarray:
    """The joints of the wheels whose force is within ACTIVE of their set's boundary."""
    out = np.zeros(tau.shape, dtype=bool)
    act = gauge(tau, contact) >= 1.0 - ACTIVE
    for k in np.flatnonzero(act):
        out[[j for j in contact.joints[k] if j >= 0]] = True
    return out


def _multipliers(crit: Criterion, C: np.ndarray, lower: np.ndarray, upper: np.ndarray, tau: np.ndarray,
                 lo: np.ndarray, hi: np.ndarray, contact: Contact, weighted: bool) -> Iterator[np.ndarray]:
    """Candidates for lam (3), in turn: least-squares fits of the subgradient's middle beside a column per active circle
    (its normal, in torque coordinates) or active polygon facet, on the joints off their limits and off a kink,
    and on the joints off their limits (a joint at the exact energy's kink, or a wheel whose only free joint
    sits there, leaves the first fit short of rows). A column without an entry on the rows is dropped."""
    mid = 0.5 * (lo + hi)
    band = _band(lower, upper)
    off = (tau > lower + band) & (tau < upper - band)
    w = np.ones(tau.shape)
    if weighted:
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            curv = crit.hessian_diagonal(tau)
            w = np.where(np.isfinite(curv) & (curv > 0), 1.0 / np.sqrt(np.where(curv > 0, curv, 1.0)), 1.0)
    normals = active_normals(tau, contact)
    tried = False
    for rows in (off & (lo == hi), off):
        if not rows.any():
            continue
        cols = [col for col in normals if np.any(col[rows] != 0.0)]
        A = np.column_stack([C] + cols) if cols else C
        sol = np.linalg.lstsq(A[rows] * w[rows, None], mid[rows] * w[rows], rcond=None)[0]
        lam = sol[:C.shape[1]]
        if np.isfinite(lam).all():
            tried = True
            yield lam
    if not tried:
        yield np.zeros(C.shape[1])


def active_normals(tau: np.ndarray, contact: Contact) -> list[np.ndarray]:
    """Per active circle (or polygon facet), -n in torque coordinates: grad h = C lam - nu n with nu >= 0."""
    f = contact.forces(tau)
    cols = []
    for k in np.flatnonzero(gauge(tau, contact) >= 1.0 - ACTIVE):
        if contact.polygon:
            normals, apothem = polygon_normals(contact.polygon)
            facets = np.flatnonzero(f[k] @ normals.T >= (1.0 - ACTIVE) * apothem * contact.bound[k])
            directions = [normals[i] for i in facets]
        else:
            directions = [f[k]]
        for d in directions:
            col = np.zeros(tau.shape)
            for side in range(2):
                j = contact.joints[k, side]
                if j >= 0:
                    col[j] = -d[side] * contact.inv_lever[k, side]
            cols.append(col)
    return cols
