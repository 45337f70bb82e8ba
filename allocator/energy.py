"""Energy model of the motion system (paper Sec. 3, Eqs. 14-23) and the spec's smoothing of |x| and [y]+."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.integrate import trapezoid

from .compiled import inline_kernel

# Table 1 of the paper: electrical power loss coefficients (W/(N m), W/(N m)^2).
ROLLING_KAPPA_A, ROLLING_KAPPA_B = 3.39, 2.31
STEERING_KAPPA_A, STEERING_KAPPA_B = 2.98, 1.40
DEFAULT_SMOOTHING = 0.01  # N m, docs/spec.md section 4


def smooth_abs(x: np.ndarray, delta: float) -> np.ndarray:
    """|x| smoothed on [-delta, delta]: x^2/(2 delta) + delta/2 inside, |x| outside (docs/spec.md section 4)."""
    x = np.asarray(x, dtype=float)
    ax = np.abs(x)
    if delta <= 0:
        return ax
    return np.where(ax <= delta, x * x / (2 * delta) + delta / 2, ax)


def smooth_abs_d1(x: np.ndarray, delta: float) -> np.ndarray:
    """First derivative of smooth_abs (the sign function for delta = 0, 0 at x = 0)."""
    x = np.asarray(x, dtype=float)
    if delta <= 0:
        return np.sign(x)
    return np.minimum(np.maximum(x / delta, -1.0), 1.0)  # np.clip, at half its call cost (every Newton step)


def smooth_abs_d2(x: np.ndarray, delta: float) -> np.ndarray:
    """Second derivative of smooth_abs (0 almost everywhere for delta = 0)."""
    x = np.asarray(x, dtype=float)
    if delta <= 0:
        return np.zeros_like(x)
    return np.where(np.abs(x) < delta, 1.0 / delta, 0.0)


def smooth_pos(y: np.ndarray, delta: float) -> np.ndarray:
    """[y]+ smoothed on [-delta, delta]: (y + delta)^2 / (4 delta) inside, 0 below, y above (docs/spec.md section 4)."""
    y = np.asarray(y, dtype=float)
    if delta <= 0:
        return np.maximum(y, 0.0)
    return np.where(y < -delta, 0.0, np.where(y > delta, y, (y + delta) ** 2 / (4 * delta)))


def smooth_pos_d1(y: np.ndarray, delta: float) -> np.ndarray:
    """First derivative of smooth_pos (the step function for delta = 0)."""
    y = np.asarray(y, dtype=float)
    if delta <= 0:
        return (y > 0).astype(float)
    return np.minimum(np.maximum((y + delta) / (2 * delta), 0.0), 1.0)  # np.clip, at half its call cost


def smooth_pos_d2(y: np.ndarray, delta: float) -> np.ndarray:
    """Second derivative of smooth_pos."""
    y = np.asarray(y, dtype=float)
    if delta <= 0:
        return np.zeros_like(y)
    return np.where(np.abs(y) < delta, 1.0 / (2 * delta), 0.0)


def output_power(torques: np.ndarray, joint_velocity: np.ndarray, delta: float = 0.0) -> np.ndarray:
    """Per-joint output power [tau_j qdot_j]+ (Eq. 15), as |qdot| s_delta(sign(qdot) tau) when smoothed."""
    qd = np.asarray(joint_velocity, dtype=float)
    tau = np.asarray(torques, dtype=float)
    if delta <= 0:
        return np.maximum(qd * tau, 0.0)  # = |qd| [sign(qd) tau]+, exactly
    return np.abs(qd) * smooth_pos(np.sign(qd) * tau, delta)


def loss_power(torques: np.ndarray, kappa_a: np.ndarray, kappa_b: np.ndarray, delta: float = 0.0) -> np.ndarray:
    """Per-joint electrical loss kappa_a |tau| + kappa_b tau^2 (Eq. 21)."""
    t = np.asarray(torques, dtype=float)
    return kappa_a * smooth_abs(t, delta) + kappa_b * t * t


def joint_power(torques: np.ndarray, joint_velocity: np.ndarray, kappa_a: np.ndarray, kappa_b: np.ndarray,
                delta: float = 0.0) -> np.ndarray:
    """Per-joint electrical power P_j of Eq. 22 (exact for delta = 0)."""
    return output_power(torques, joint_velocity, delta) + loss_power(torques, kappa_a, kappa_b, delta)


class Power(NamedTuple):
    """Total power of the motion system split as in Eq. 14 (W)."""

    output: float
    loss: float
    total: float


@inline_kernel
def exact_power(tau: np.ndarray, joint_velocity: np.ndarray, kappa_a: np.ndarray,
                kappa_b: np.ndarray) -> tuple[float, float]:
    """(output, loss) of Eq. 14 at delta = 0, summed over the joints (W): sum_j [tau_j qdot_j]+ (Eq. 15) and
    sum_j kappa_a,j |tau_j| + kappa_b,j tau_j^2 (Eq. 21)."""
    out = loss = 0.0
    for j in range(tau.shape[0]):
        t = tau[j]
        out += max(t * joint_velocity[j], 0.0)
        loss += kappa_a[j] * abs(t) + kappa_b[j] * t * t
    return out, loss


def power_split(torques, joint_velocity, kappa_a, kappa_b, delta=0.0) -> Power:
    """Output, loss and total power summed over joints (Eqs. 14, 15, 21)."""
    out = float(output_power(torques, joint_velocity, delta).sum())
    loss = float(loss_power(torques, kappa_a, kappa_b, delta).sum())
    return Power(out, loss, out + loss)


class Energy(NamedTuple):
    """Energy over a trajectory (J), Eq. 23."""

    output: float
    loss: float
    total: float


def trajectory_energy(times, torques, joint_velocities, kappa_a, kappa_b, delta=0.0) -> Energy:
    """Integral of the power of Eq. 22 over sampled torques and joint velocities (trapezoidal rule).

    times has shape (T,), torques and joint_velocities shape (T, m).
    """
    tau = np.asarray(torques, dtype=float)
    qd = np.asarray(joint_velocities, dtype=float)
    p_out = output_power(tau, qd, delta).sum(axis=1)
    p_loss = loss_power(tau, kappa_a, kappa_b, delta).sum(axis=1)
    e_out = float(trapezoid(p_out, times))
    e_loss = float(trapezoid(p_loss, times))
    return Energy(e_out, e_loss, e_out + e_loss)
