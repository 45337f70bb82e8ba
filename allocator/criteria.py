"""Allocation criteria H(tau) of docs/spec.md section 4, each separable: H = sum_j h_j(tau_j).

Every criterion gives its value, gradient and (diagonal) Hessian on the whole torque vector tau (the spec's
correction of Eq. 38). Energy terms use the spec's smoothing of width delta; delta = 0 is the exact,
nonsmooth criterion. Barrier terms are +inf outside the open box l < tau < u.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from functools import cached_property

import numpy as np

from . import energy as E
from .errors import AllocationInputError

DEFAULT_ZONE_WEIGHT = 1.0  # w of energy_zone, W (N m)^2: see docs/model.md


@dataclass(frozen=True)
class CriterionInfo:
    """What is known of a criterion before any data (docs/spec.md section 4's table), as data: H is the sum of the
    parts it has (quadratic, energy, zone), or the product energy x zone when `product` (the paper's Eq. 38)."""

    name: str
    convex: bool
    barrier: bool  # +inf on the boundary of the limits: iterates stay strictly inside
    energy: bool  # has the (smoothed) motor power of Eq. 22
    quadratic: bool = False  # sum w_j tau_j^2 (min_norm)
    product: bool = False  # energy x zone instead of energy + zone (Eq. 38 as the paper writes it)
    zone_weighted: bool = False  # the zone term carries options.zone_weight (energy_zone); else weight 1
    paper_eq: str = ""

    @property
    def exact_capable(self) -> bool:
        """Has kinks at delta = 0 (the exact energy), which only some backends solve."""
        return self.energy


CRITERIA: dict[str, CriterionInfo] = {c.name: c for c in (
    CriterionInfo("energy", convex=True, barrier=False, energy=True, paper_eq="22"),
    CriterionInfo("feasible_zone", convex=True, barrier=True, energy=False, paper_eq="37"),
    CriterionInfo("energy_zone", convex=True, barrier=True, energy=True, zone_weighted=True,
                  paper_eq="38 (intent, convex sum)"),
    CriterionInfo("paper", convex=False, barrier=True, energy=True, product=True, paper_eq="38 (energy on tau)"),
    CriterionInfo("min_norm", convex=True, barrier=False, energy=False, quadratic=True, paper_eq="28-29"),
)}


def criterion_info(name: object) -> CriterionInfo:
    """The criterion's properties, or AllocationInputError("criterion") listing the criteria."""
    info = CRITERIA.get(name) if isinstance(name, str) else None
    if info is None:
        raise AllocationInputError("criterion", f"unknown {name!r}; criteria: {sorted(CRITERIA)}")
    return info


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
    info: CriterionInfo = field(init=False)
    convex: bool = field(init=False)
    smooth: bool = field(init=False)
    barrier: bool = field(init=False)
    barrier_weight: float = field(init=False)  # the zone term's weight: zone_weight or 1

    def __post_init__(self) -> None:
        info = criterion_info(self.name)
        object.__setattr__(self, "info", info)
        object.__setattr__(self, "convex", info.convex)
        object.__setattr__(self, "barrier", info.barrier)
        object.__setattr__(self, "smooth", not info.energy or self.delta > 0)
        object.__setattr__(self, "barrier_weight", float(self.zone_weight) if info.zone_weighted else 1.0)
        if self.weights is None:
            object.__setattr__(self, "weights", np.ones_like(self.lower))
        if info.energy:  # every energy term needs |qd|: set now, not through the cached property's first call
            object.__setattr__(self, "abs_joint_velocity", np.abs(self.joint_velocity))

    def on(self, lower: np.ndarray, upper: np.ndarray, joint_velocity: np.ndarray) -> Criterion:
        """This criterion (name, coefficients, delta, weights, zone weight) on another step's limits and joint
        velocities: what Criterion(...) with them gives, without deriving again what they do not change
        (the control step's path: the Allocator binds its criterion once, and each step to its data)."""
        crit = object.__new__(Criterion)
        state = crit.__dict__
        state.update(self._bound_once)
        state["lower"], state["upper"], state["joint_velocity"] = lower, upper, joint_velocity
        if self.info.energy:  # as __post_init__
            state["abs_joint_velocity"] = np.abs(joint_velocity)
        return crit

    @property
    def _bound_once(self) -> dict:
        """The fields `on` carries over (_BOUND_ONCE), taken once per template and handed on with them (so
        that a criterion made by `on` is a template as good as the one it was made from)."""
        once = self.__dict__.get("_bound_once")
        if once is None:
            once = {key: getattr(self, key) for key in _BOUND_ONCE}
            once["_bound_once"] = once
            self.__dict__["_bound_once"] = once
        return once

    # |qd| and sign(qd), once per problem and only when a criterion term needs them
    @cached_property
    def abs_joint_velocity(self) -> np.ndarray:
        return np.abs(self.joint_velocity)

    @cached_property
    def sign_joint_velocity(self) -> np.ndarray:
        return np.sign(self.joint_velocity)

    # --- pieces ----------------------------------------------------------------------------------
    def _energy(self, tau):
        """Value, first and second derivative of the per-joint (smoothed) power."""
        qd, d = self.joint_velocity, self.delta
        aq = self.abs_joint_velocity
        y = self.sign_joint_velocity * tau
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

    def terms(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per-joint value, gradient and Hessian diagonal h_j, h_j', h_j'' (the parts of CriterionInfo)."""
        tau = np.asarray(tau, dtype=float)
        info = self.info
        if info.product:  # paper: P / g, the product rule of Eq. 38 with the energy on the whole tau
            p, p1, p2 = self._energy(tau)
            f, f1, f2 = self._zone(tau)
            with np.errstate(invalid="ignore"):
                return p * f, p1 * f + p * f1, p2 * f + 2 * p1 * f1 + p * f2
        h = h1 = h2 = 0.0
        if info.quadratic:
            w = self.weights
            h, h1, h2 = w * tau * tau, 2 * w * tau, 2 * w * np.ones_like(tau)
        if info.energy:
            p, p1, p2 = self._energy(tau)
            h, h1, h2 = h + p, h1 + p1, h2 + p2
        if info.barrier:
            f, f1, f2 = self._zone(tau)
            w = self.barrier_weight
            h, h1, h2 = h + w * f, h1 + w * f1, h2 + w * f2
        return h, h1, h2

    def values(self, tau) -> np.ndarray:
        """Per-joint values h_j(tau_j) without the derivatives (the objective of a result)."""
        info = self.info
        if info.barrier:
            return self.terms(tau)[0]
        if info.energy:  # E.joint_power, with |qd| and sign(qd) computed once per problem
            d = self.delta
            return (self.kappa_b * tau * tau + self.kappa_a * E.smooth_abs(tau, d)
                    + self.abs_joint_velocity * E.smooth_pos(self.sign_joint_velocity * tau, d))
        return self.weights * tau * tau

    def value(self, tau) -> float:
        """H(tau); +inf outside the open box for barrier criteria."""
        return float(self.values(np.asarray(tau, dtype=float)).sum())

    def gradient(self, tau) -> np.ndarray:
        """grad H(tau): the second component of terms(), computed alone where the criterion is a plain sum
        (what the optimality measure of every result needs)."""
        info = self.info
        if info.product or info.barrier:
            return self.terms(tau)[1]
        tau = np.asarray(tau, dtype=float)
        g = 2 * self.weights * tau if info.quadratic else 0.0
        if info.energy:
            d = self.delta
            g = g + (2 * self.kappa_b * tau + self.kappa_a * E.smooth_abs_d1(tau, d)
                     + self.joint_velocity * E.smooth_pos_d1(self.sign_joint_velocity * tau, d))
        return g

    def hessian_diagonal(self, tau) -> np.ndarray:
        return self.terms(tau)[2]

    def subgradient_interval(self, tau: np.ndarray, kink_tol: float = 1e-7,
                             gradient: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper ends of the subdifferential of each h_j (equal where h_j is differentiable).

        Only the exact energy (delta = 0) has kinks: at tau_j = 0 (|.|) and tau_j qdot_j = 0 ([.]+). A torque
        within kink_tol (N m, about the accuracy of an interior-point or ADMM answer) counts as at the kink.
        `gradient` may pass the gradient at tau when the caller has it already.
        """
        g = self.gradient(tau) if gradient is None else gradient
        if self.smooth or not self.info.energy:
            return g, g
        tau = np.asarray(tau, dtype=float)
        at0 = np.abs(tau) <= kink_tol
        if self.info.product:
            # P/g near tau = 0: the kink of P scaled by 1/g
            scale = self._zone(tau)[0]
        else:
            scale = np.ones_like(tau)
        # at tau = 0 the subdifferential of kappa_a|tau| + |qd|[sign(qd)tau]+ is [-kappa_a, kappa_a + |qd|]
        # (for qd > 0: [.]+ of qd tau adds [0, qd]; for qd < 0 it adds [qd, 0]); the smooth rest adds 0.
        qd = self.joint_velocity
        lo = np.where(at0, scale * (-self.kappa_a + np.minimum(qd, 0.0)), g)
        hi = np.where(at0, scale * (self.kappa_a + np.maximum(qd, 0.0)), g)
        if self.info.barrier and not self.info.product:
            zone_g = self.barrier_weight * self._zone(tau)[1]
            lo = np.where(at0, lo + zone_g, lo)
            hi = np.where(at0, hi + zone_g, hi)
        return lo, hi

    def exact_power(self, tau: np.ndarray) -> E.Power | None:
        """Exact (delta = 0) power split of Eq. 14 at tau (W)."""
        arrays = [np.ascontiguousarray(v, dtype=float) for v in (tau, self.joint_velocity, self.kappa_a, self.kappa_b)]
        if arrays[0].ndim != 1:
            return E.power_split(tau, self.joint_velocity, self.kappa_a, self.kappa_b, 0.0)
        out, loss = E.exact_power(*arrays)
        return E.Power(out, loss, out + loss)


# what Criterion.on carries over: every field (those set in __init__ and those __post_init__ derives from them)
# but the step's data; the cached per-step values (|qd|, sign qd) are not fields and are not carried
_BOUND_ONCE = tuple(f.name for f in fields(Criterion) if f.name not in ("lower", "upper", "joint_velocity"))
