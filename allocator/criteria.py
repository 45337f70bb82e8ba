"""Allocation criteria H(tau) of SPEC section 4, each separable: H = sum_j h_j(tau_j).

Every criterion gives its value, gradient and (diagonal) Hessian on the whole torque vector tau (SPEC's
correction of Eq. 38). Energy terms use SPEC's smoothing of width delta; delta = 0 is the exact,
nonsmooth criterion. Barrier terms are +inf outside the open box l < tau < u.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import energy as E

DEFAULT_ZONE_WEIGHT = 1.0  # w of energy_zone, W (N m)^2: see docs/model.md


@dataclass(frozen=True, eq=False)
class Criterion:
    """A criterion bound to one allocation problem's data (limits, joint velocities, coefficients)."""

    name: str
    lower: np.ndarray
    upper: np.ndarray
    joint_velocity: np.ndarray
    kappa_a: np.ndarray
    kappa_b: np.ndarray
    delta: float = E.DEFAULT_SMOOTHING
    weights: np.ndarray | None = None  # min_norm weights w_j
    zone_weight: float = DEFAULT_ZONE_WEIGHT
    convex: bool = field(init=False)
    smooth: bool = field(init=False)
    barrier: bool = field(init=False)

    def __post_init__(self):
        if self.name not in CRITERIA:
            raise ValueError(f"criterion: unknown {self.name!r}; criteria: {sorted(CRITERIA)}")
        info = CRITERIA[self.name]
        has_energy = info["energy"]
        object.__setattr__(self, "convex", info["convex"])
        object.__setattr__(self, "barrier", info["barrier"])
        object.__setattr__(self, "smooth", not has_energy or self.delta > 0)
        if self.weights is None:
            object.__setattr__(self, "weights", np.ones_like(self.lower))
        object.__setattr__(self, "_sign_qd", np.sign(self.joint_velocity))
        object.__setattr__(self, "_abs_qd", np.abs(self.joint_velocity))

    # --- pieces ----------------------------------------------------------------------------------
    def _energy(self, tau):
        """Value, first and second derivative of the per-joint (smoothed) power."""
        qd, d = self.joint_velocity, self.delta
        aq = self._abs_qd
        y = self._sign_qd * tau
        p = self.kappa_b * tau * tau + self.kappa_a * E.smooth_abs(tau, d) + aq * E.smooth_pos(y, d)
        p1 = 2 * self.kappa_b * tau + self.kappa_a * E.smooth_abs_d1(tau, d) + qd * E.smooth_pos_d1(y, d)
        p2 = 2 * self.kappa_b + self.kappa_a * E.smooth_abs_d2(tau, d) + aq * E.smooth_pos_d2(y, d)
        return p, p1, p2

    def _zone(self, tau):
        """Value, first and second derivative of 1/g with g = (u - tau)(tau - l) (Eq. 37)."""
        u, l = self.upper, self.lower
        g = (u - tau) * (tau - l)
        g1 = u + l - 2 * tau
        with np.errstate(divide="ignore", invalid="ignore"):
            inside = g > 0
            gi = np.where(inside, 1.0 / np.where(inside, g, 1.0), np.inf)
            f = gi
            f1 = np.where(inside, -g1 * gi * gi, np.nan)
            f2 = np.where(inside, (2 * g1 * g1 + 2 * g) * gi**3, np.nan)
        return f, f1, f2

    def terms(self, tau):
        """Per-joint value, gradient and Hessian diagonal h_j, h_j', h_j''."""
        tau = np.asarray(tau, dtype=float)
        name = self.name
        if name == "min_norm":
            w = self.weights
            return w * tau * tau, 2 * w * tau, 2 * w * np.ones_like(tau)
        if name == "energy":
            return self._energy(tau)
        if name == "feasible_zone":
            return self._zone(tau)
        if name == "energy_zone":
            p, p1, p2 = self._energy(tau)
            f, f1, f2 = self._zone(tau)
            w = self.zone_weight
            return p + w * f, p1 + w * f1, p2 + w * f2
        # paper: P / g, the product rule of Eq. 38 with the energy on the whole tau
        p, p1, p2 = self._energy(tau)
        f, f1, f2 = self._zone(tau)
        with np.errstate(invalid="ignore"):
            return p * f, p1 * f + p * f1, p2 * f + 2 * p1 * f1 + p * f2

    def values(self, tau) -> np.ndarray:
        """Per-joint values h_j(tau_j) without the derivatives (the objective of a result)."""
        if self.name == "energy":  # E.joint_power, with |qd| and sign(qd) computed once per problem
            d = self.delta
            return (self.kappa_b * tau * tau + self.kappa_a * E.smooth_abs(tau, d)
                    + self._abs_qd * E.smooth_pos(self._sign_qd * tau, d))
        if self.name == "min_norm":
            return self.weights * tau * tau
        return self.terms(tau)[0]

    def value(self, tau) -> float:
        """H(tau); +inf outside the open box for barrier criteria."""
        return float(self.values(np.asarray(tau, dtype=float)).sum())

    def gradient(self, tau) -> np.ndarray:
        return self.terms(tau)[1]

    def hessian_diagonal(self, tau) -> np.ndarray:
        return self.terms(tau)[2]

    def subgradient_interval(self, tau, kink_tol=1e-7, gradient=None):
        """Lower and upper ends of the subdifferential of each h_j (equal where h_j is differentiable).

        Only the exact energy (delta = 0) has kinks: at tau_j = 0 (|.|) and tau_j qdot_j = 0 ([.]+). A torque
        within kink_tol (N m, about the accuracy of an interior-point or ADMM answer) counts as at the kink.
        `gradient` may pass the gradient at tau when the caller has it already.
        """
        g = self.gradient(tau) if gradient is None else gradient
        if self.smooth or self.name not in ("energy", "energy_zone", "paper"):
            return g, g
        tau = np.asarray(tau, dtype=float)
        at0 = np.abs(tau) <= kink_tol
        if self.name == "paper":
            # P/g near tau = 0: the kink of P scaled by 1/g
            scale = self._zone(tau)[0]
        else:
            scale = np.ones_like(tau)
        # at tau = 0 the subdifferential of kappa_a|tau| + |qd|[sign(qd)tau]+ is [-kappa_a, kappa_a + |qd|]
        # (for qd > 0: [.]+ of qd tau adds [0, qd]; for qd < 0 it adds [qd, 0]); the smooth rest adds 0.
        qd = self.joint_velocity
        lo = np.where(at0, scale * (-self.kappa_a + np.minimum(qd, 0.0)), g)
        hi = np.where(at0, scale * (self.kappa_a + np.maximum(qd, 0.0)), g)
        if self.name == "energy_zone":
            zone_g = self.zone_weight * self._zone(tau)[1]
            lo = np.where(at0, lo + zone_g, lo)
            hi = np.where(at0, hi + zone_g, hi)
        return lo, hi

    def exact_power(self, tau):
        """Exact (delta = 0) power split of Eq. 14 at tau (W)."""
        return E.power_split(tau, self.joint_velocity, self.kappa_a, self.kappa_b, 0.0)


# name -> properties (SPEC section 4's table)
CRITERIA = {
    "energy": {"convex": True, "barrier": False, "energy": True, "paper_eq": "22"},
    "feasible_zone": {"convex": True, "barrier": True, "energy": False, "paper_eq": "37"},
    "energy_zone": {"convex": True, "barrier": True, "energy": True, "paper_eq": "38 (intent, convex sum)"},
    "paper": {"convex": False, "barrier": True, "energy": True, "paper_eq": "38 (energy on tau)"},
    "min_norm": {"convex": True, "barrier": False, "energy": False, "paper_eq": "28-29"},
}
