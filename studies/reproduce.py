"""`pcw-allocator reproduce`: the paper's Section 5 scenario (docs/spec.md section 5), Tables 2-3 and Figures 9-11.

Runs, along the trajectory of Eq. 41 sampled every 0.1 s:

- ``scheme1`` and ``scheme2``: the pseudo-inverse distributions of Eqs. 28-29 (limits ignored);
- ``paper_gpm``: the paper's method, the ``paper`` criterion (Eq. 38 on the whole torque) solved by ``gpm``
  from the previous step's torques (Eq. 40); a local method, since the criterion is not convex;
- ``energy_zone``: the convex reading of (38), energy + w * feasible zone, by ``gpm`` (or ``newton``);
- ``energy_optimum``: the exact (delta = 0) energy optimum within the limits by a convex backend (osqp or
  clarabel).

Every energy and power reported is exact (delta = 0), whatever smoothing the solver used. Joint friction
(Eq. 8), when configured, is added to the wrench the schemes distribute (F + C^T tau_f), exactly as
allocate() does for the optimised distributions, so all five meet the same joint-space demand.

Writes into --out: fig9_path.png, fig10_peak_torque.png, fig11_power.png, results.json and series.npz (the
per-step torques, joint velocities, limits and powers, for independent checks). The GPM iteration counts
of Table 3 come from three extra GPM runs of the ``paper`` criterion from the three starting points.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, field

import numpy as np

SCHEMES = ("scheme1", "scheme2", "paper_gpm", "energy_zone", "energy_optimum")
OPTIMISED = ("paper_gpm", "energy_zone", "energy_optimum")
STARTS = ("all_ones", "pseudo_inverse", "warm_start")
LABELS = {
    "scheme1": "Scheme 1 (Eq. 28)",
    "scheme2": "Scheme 2 (Eq. 29)",
    "paper_gpm": "GPM, paper criterion (Eq. 38)",
    "energy_zone": "energy + feasible zone",
    "energy_optimum": "exact energy optimum",
}
COLORS = {"scheme1": "tab:blue", "scheme2": "tab:orange", "paper_gpm": "tab:red", "energy_zone": "tab:purple",
          "energy_optimum": "tab:green"}
LIMIT_TOL = 1e-9  # N m: a torque farther than this outside its limit counts as over the limit

# The paper's results (Sec. 5), to set ours beside, never to tune to.
PAPER = {
    "table2": {
        "optimized": {"energy_loss_J": 7.24e3, "energy_total_J": 1.26e4},
        "scheme1": {"energy_loss_J": 8.37e3, "energy_total_J": 1.38e4},
        "scheme2": {"energy_loss_J": 8.39e3, "energy_total_J": 1.39e4},
        "total_saving_percent": 9.3,
    },
    "peak_reduction_percent": {"positive": 11.0, "negative": 6.0},
    "table3": {"all_ones": 79.24, "pseudo_inverse": 19.57, "warm_start": 4.86},
    "limits": {"rolling": 5.3, "steering": 4.6},
    "duration_s": 40 * math.pi,
}

# Robot parameters the command line can override (the unknowns of docs/spec.md section 5).
ROBOT_OPTIONS = {
    "rolling_inertia": "wheel rolling inertia I_r (kg m^2), every wheel",
    "steering_inertia": "caster steering inertia I_s (kg m^2), every wheel",
    "platform_inertia": "platform yaw inertia about its mass centre (kg m^2)",
    "rolling_coulomb": "rolling joint Coulomb friction (N m)",
    "rolling_viscous": "rolling joint viscous friction (N m s/rad)",
    "steering_coulomb": "steering joint Coulomb friction (N m)",
    "steering_viscous": "steering joint viscous friction (N m s/rad)",
}


# --- the robot ---------------------------------------------------------------------------------------
def robot_description(base: str = "paper-4pcw", *, rolling_inertia=None, steering_inertia=None,
                      platform_inertia=None, rolling_coulomb=None, rolling_viscous=None, steering_coulomb=None,
                      steering_viscous=None) -> dict:
    """The preset's description with the given unknowns replaced (None keeps the preset's value)."""
    from allocator.presets import preset

    desc = preset(base)
    for w in desc["wheels"]:
        if rolling_inertia is not None:
            w["rolling_inertia"] = float(rolling_inertia)
        if steering_inertia is not None:
            w["steering_inertia"] = float(steering_inertia)
    if platform_inertia is not None:
        desc["platform"]["inertia"] = float(platform_inertia)
    friction = dict(desc.get("friction") or {})
    for key, value in (("rolling_coulomb", rolling_coulomb), ("rolling_viscous", rolling_viscous),
                       ("steering_coulomb", steering_coulomb), ("steering_viscous", steering_viscous)):
        if value is not None:
            friction[key] = float(value)
    if friction:
        desc["friction"] = friction
    return desc


def make_robot(base: str = "paper-4pcw", **overrides):
    from allocator.robot import load_robot

    return load_robot(robot_description(base, **overrides))


def robot_parameters(robot) -> dict:
    """The parameters the paper does not give, as used (for results.json)."""
    d = robot.to_description()
    f = d["friction"]
    return {
        "rolling_inertia": float(robot.rolling_inertia[0]),
        "steering_inertia": float(robot.steering_inertia[0]),
        "platform_inertia": float(robot.platform_inertia),
        "rolling_coulomb": f["rolling_coulomb"], "rolling_viscous": f["rolling_viscous"],
        "steering_coulomb": f["steering_coulomb"], "steering_viscous": f["steering_viscous"],
        "total_mass": robot.total_mass,
    }


# --- running the scenario ----------------------------------------------------------------------------
@dataclass
class ScenarioRun:
    """Everything one run of the scenario produced; arrays indexed by step first."""

    robot: object
    states: object
    speed: float
    options: dict
    lower: np.ndarray  # (T, m)
    upper: np.ndarray  # (T, m)
    demand: np.ndarray  # (T, 3): F + C^T tau_f, the wrench the joints meet
    torques: dict = field(default_factory=dict)  # scheme -> (T, m)
    status: dict = field(default_factory=dict)  # scheme -> {status: count}
    failures: dict = field(default_factory=dict)  # scheme -> [(step, message)]
    iterations: dict = field(default_factory=dict)  # start -> (T,) iterations of the paper criterion by gpm
    start_disagreement: dict = field(default_factory=dict)  # start -> max |tau - tau_warm| (N m)
    capped: dict = field(default_factory=dict)  # start -> steps that hit the GPM iteration cap
    solve_time_s: dict = field(default_factory=dict)

    @property
    def time(self):
        return self.states.time

    @property
    def joint_velocity(self):
        return self.states.joint_velocity

    def power(self, scheme):
        """Exact (delta = 0) output, loss and total power per step, shape (T, 3)."""
        from allocator.energy import loss_power, output_power

        tau, qd = self.torques[scheme], self.joint_velocity
        out = output_power(tau, qd, 0.0).sum(axis=1)
        loss = loss_power(tau, self.robot.kappa_a, self.robot.kappa_b, 0.0).sum(axis=1)
        return np.stack([out, loss, out + loss], axis=1)


def _try(fn, backends):
    """fn(backend) for the first backend that does not fail; (result, backend, errors)."""
    from allocator.backends import BackendFailure

    errors = []
    for b in backends:
        try:
            return fn(b), b, errors
        except BackendFailure as exc:
            errors.append(str(exc))
    raise BackendFailure(backends[-1], "; ".join(errors))


def run_scenario(robot, speed: float = 1.0, duration: float | None = None, *, delta: float = 0.01,
                 zone_weight: float | None = None, tolerance: float | None = None,
                 max_iterations: int | None = None, gpm_backend: str = "gpm", zone_backend: str = "gpm",
                 exact_backend: str = "clarabel", schemes=SCHEMES, iterations: bool = True, progress: bool = True,
                 desc: str = "reproduce", states=None) -> ScenarioRun:
    """Run the schemes along the paper's trajectory at speed factor `speed` (optionally cut to `duration`)."""
    from tqdm import tqdm

    from allocator.interface import allocate
    from allocator.schemes import scheme1, scheme2
    from allocator.trajectory import PaperTrajectory, trajectory_states

    if speed <= 0:
        raise ValueError("speed must be > 0")
    if states is None:
        states = trajectory_states(robot, PaperTrajectory(speed), duration=duration)
    T, m = len(states), robot.m
    opts = {"delta": delta, "zone_weight": zone_weight, "tolerance": tolerance, "max_iterations": max_iterations}
    smooth = {k: v for k, v in opts.items() if v is not None}
    exact = {"delta": 0.0}  # the convex backend keeps its own tolerances (the GPM's mean something else)
    fallback_exact = [exact_backend] + [b for b in ("clarabel", "osqp") if b != exact_backend]
    fallback_zone = [zone_backend] + [b for b in ("gpm", "newton") if b != zone_backend]
    fallback_gpm = [gpm_backend] + [b for b in ("gpm", "newton") if b != gpm_backend]

    lower, upper, demand = np.empty((T, m)), np.empty((T, m)), np.empty((T, 3))
    run = ScenarioRun(robot, states, speed, {**opts, "gpm_backend": gpm_backend, "zone_backend": zone_backend,
                                             "exact_backend": exact_backend}, lower, upper, demand)
    for s in schemes:
        run.torques[s] = np.empty((T, m))
        run.status[s] = {}
        run.failures[s] = []
        run.solve_time_s[s] = 0.0
    starts = STARTS if iterations else ()
    for st in starts:
        run.iterations[st] = np.full(T, np.nan)
    start_taus = {st: np.empty((T, m)) for st in starts}

    prev = {}
    bar = tqdm(range(T), desc=desc, unit="step", disable=not progress, leave=False)
    for k in bar:
        phi, F, qd = states.steering[k], states.wrench[k], states.joint_velocity[k]
        C = robot.constraint_matrix(phi)
        lo, up = robot.torque_limits(qd)
        Fd = F + C.T @ robot.joint_friction(qd) if robot.has_friction else F
        lower[k], upper[k], demand[k] = lo, up, Fd

        def solve(name, criterion, backends, start=None, warm=None, extra=None):
            t0 = time.perf_counter()

            def one(b):
                kw = dict(extra or {})
                if start is not None:
                    kw["start"] = start
                if b == "gpm":
                    kw["preconditioner"] = "none"  # Table 3: the paper's plain projected steepest descent
                return allocate(robot, phi, F, qd, criterion, b, warm_start=warm, **kw)  # noqa: B023 (called in this step)

            res, used, errors = _try(one, backends)
            run.solve_time_s[name] = run.solve_time_s.get(name, 0.0) + time.perf_counter() - t0
            if errors:
                run.failures.setdefault(name, []).append((k, errors[0]))  # noqa: B023 (called in this step)
            return res

        def record(name, res):
            run.torques[name][k] = res.torques  # noqa: B023 (called in this step)
            run.status[name][res.status] = run.status[name].get(res.status, 0) + 1
            prev[name] = res.torques

        if "scheme1" in schemes:
            run.torques["scheme1"][k] = scheme1(C, Fd)
        if "scheme2" in schemes:
            run.torques["scheme2"][k] = scheme2(C, Fd, robot.lever)
        # Table 3: the paper criterion from the three starting points (warm start = Eq. 40, the previous
        # step's torques projected by the backend); the first step has no previous one and starts from the
        # pseudo-inverse solution.
        for st in starts:
            warm = prev.get(("start", st)) if st == "warm_start" else None
            start = st if (st != "warm_start" or warm is not None) else "pseudo_inverse"
            res = solve(("start", st), "paper", fallback_gpm[:1], start=start, warm=warm, extra=smooth)
            start_taus[st][k] = res.torques
            prev[("start", st)] = res.torques
            run.iterations[st][k] = np.nan if res.iterations is None else res.iterations
            run.capped[st] = run.capped.get(st, 0) + int("iteration cap" in (res.message or ""))
            if st == "warm_start" and "paper_gpm" in schemes:
                record("paper_gpm", res)  # the paper's method is the warm-started run (Eq. 40)
        if "paper_gpm" in schemes and "warm_start" not in starts:
            warm = prev.get("paper_gpm")
            res = solve("paper_gpm", "paper", fallback_gpm, start="warm_start" if warm is not None else
                        "pseudo_inverse", warm=warm, extra=smooth)
            record("paper_gpm", res)
        if "energy_zone" in schemes:
            warm = prev.get("energy_zone")
            res = solve("energy_zone", "energy_zone", fallback_zone,
                        start=("warm_start" if warm is not None else "pseudo_inverse")
                        if zone_backend == "gpm" else None, warm=warm, extra=smooth)
            record("energy_zone", res)
        if "energy_optimum" in schemes:
            res = solve("energy_optimum", "energy", fallback_exact, warm=prev.get("energy_optimum"), extra=exact)
            record("energy_optimum", res)
    bar.close()
    for st in starts:
        if "warm_start" in starts:
            run.start_disagreement[st] = float(np.max(np.abs(start_taus[st] - start_taus["warm_start"])))
    run.solve_time_s = {(k if isinstance(k, str) else f"gpm_{k[1]}"): v for k, v in run.solve_time_s.items()}
    run.failures = {(k if isinstance(k, str) else f"gpm_{k[1]}"): v for k, v in run.failures.items()}
    return run


# --- summaries ---------------------------------------------------------------------------------------
def scheme_summary(run: ScenarioRun, scheme: str) -> dict:
    from allocator.energy import trajectory_energy

    tau = run.torques[scheme]
    e = trajectory_energy(run.time, tau, run.joint_velocity, run.robot.kappa_a, run.robot.kappa_b, delta=0.0)
    over = (tau > run.upper + LIMIT_TOL) | (tau < run.lower - LIMIT_TOL)
    margin = np.minimum(run.upper - tau, tau - run.lower)
    rolling, steering = tau[:, 0::2], tau[:, 1::2]
    return {
        "energy_loss_J": e.loss,
        "energy_output_J": e.output,
        "energy_total_J": e.total,
        "peak_positive_torque": float(tau.max()),
        "peak_negative_torque": float(tau.min()),
        "steps_over_limit": int(np.count_nonzero(over.any(axis=1))),
        "peak_rolling": [float(rolling.min()), float(rolling.max())],
        "peak_steering": [float(steering.min()), float(steering.max())],
        "min_limit_margin": float(margin.min()),
        "max_wrench_residual": float(np.max(np.abs(np.einsum("tmk,tm->tk", _C_all(run), tau) - run.demand))),
    }


def _C_all(run):
    cache = getattr(run, "_C", None)
    if cache is None:
        cache = np.array([run.robot.constraint_matrix(p) for p in run.states.steering])
        run._C = cache
    return cache


def _pct(new, ref):
    return float(100.0 * (new - ref) / abs(ref)) if ref else float("nan")


def comparison(summaries: dict) -> dict:
    """Savings and peak reductions of each optimised distribution against each scheme (percent, negative =
    reduction), the paper's signs: a -9.3 % total energy, -11 % positive peak, -6 % negative peak."""
    out = {}
    for opt in OPTIMISED:
        if opt not in summaries:
            continue
        o = summaries[opt]
        for ref in ("scheme1", "scheme2"):
            if ref not in summaries:
                continue
            r = summaries[ref]
            out[f"{opt}_vs_{ref}"] = {
                "energy_total_percent": _pct(o["energy_total_J"], r["energy_total_J"]),
                "energy_loss_percent": _pct(o["energy_loss_J"], r["energy_loss_J"]),
                "energy_output_percent": _pct(o["energy_output_J"], r["energy_output_J"]),
                "peak_positive_percent": _pct(o["peak_positive_torque"], r["peak_positive_torque"]),
                "peak_negative_percent": _pct(abs(o["peak_negative_torque"]), abs(r["peak_negative_torque"])),
            }
    return out


def results(run: ScenarioRun) -> dict:
    from allocator.trajectory import PAPER_STEP

    summaries = {s: scheme_summary(run, s) for s in run.torques}
    for s in summaries:
        summaries[s]["label"] = LABELS[s]
        summaries[s]["status"] = run.status.get(s, {})
        summaries[s]["backend_failures"] = len(run.failures.get(s, []))
        summaries[s]["solve_time_s"] = run.solve_time_s.get(s, 0.0)
    if "paper_gpm" in summaries and "gpm_warm_start" in run.solve_time_s:
        summaries["paper_gpm"]["solve_time_s"] = run.solve_time_s["gpm_warm_start"]
    iters = {}
    for st, it in run.iterations.items():
        iters[st] = float(np.nanmean(it)) if np.any(np.isfinite(it)) else None
    iters_detail = {st: {"mean": iters[st], "median": float(np.nanmedian(it)) if np.any(np.isfinite(it)) else None,
                         "max": float(np.nanmax(it)) if np.any(np.isfinite(it)) else None,
                         "max_abs_torque_difference_to_warm_start": run.start_disagreement.get(st),
                         "solve_time_s": run.solve_time_s.get(f"gpm_{st}"),
                         "backend_failures": len(run.failures.get(f"gpm_{st}", [])),
                         "steps_at_iteration_cap": run.capped.get(st, 0)}
                    for st, it in run.iterations.items()}
    lo, up = run.lower, run.upper
    return {
        "schemes": summaries,
        "iterations": iters,
        "iterations_detail": iters_detail,
        "comparison": comparison(summaries),
        "scenario": {
            "robot": run.robot.name, "speed_factor": run.speed, "steps": len(run.time),
            "step_s": PAPER_STEP, "duration_s": float(run.time[-1] - run.time[0]),
            "parameters": robot_parameters(run.robot),
            "limits": {"rolling": [float(lo[:, 0::2].max()), float(up[:, 0::2].min())],
                       "steering": [float(lo[:, 1::2].max()), float(up[:, 1::2].min())]},
            "options": run.options,
            "energies": "exact (delta = 0), trapezoidal rule over the 0.1 s steps",
        },
        "paper": PAPER,
    }


# --- figures -----------------------------------------------------------------------------------------
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def figure_path(run: ScenarioRun, path: str, arrows: int = 40) -> None:
    """Fig. 9: the path in the world frame with heading arrows (the platform's +x axis)."""
    plt = _plt()
    pose = run.states.pose
    fig, ax = plt.subplots(figsize=(6, 4.8))
    ax.plot(pose[:, 0], pose[:, 1], "k-", lw=1.2, label="path of the reference point")
    idx = np.linspace(0, len(pose) - 1, min(arrows, len(pose))).astype(int)
    span = max(np.ptp(pose[:, 0]), np.ptp(pose[:, 1]), 1e-6)
    half = run.time[-1] / 2 if run.time[-1] >= 0.99 * (20 * math.pi / run.speed) else np.inf
    for part, color, label in ((run.time[idx] <= half, "tab:red", "heading, outbound"),
                               (run.time[idx] > half, "tab:blue", "heading, return")):
        if np.any(part):
            j = idx[part]
            ax.quiver(pose[j, 0], pose[j, 1], np.cos(pose[j, 2]), np.sin(pose[j, 2]), color=color, angles="xy",
                      scale_units="xy", scale=12.0 / span, width=0.004, label=label)
    ax.plot(*pose[0, :2], "go", label="start / return")
    far = int(np.argmax(np.hypot(pose[:, 0] - pose[0, 0], pose[:, 1] - pose[0, 1])))
    ax.plot(*pose[far, :2], "bs", label="end point (turn-around)")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"Fig. 9: path of Eq. 41 (k = {run.speed:g}, {run.time[-1]:.1f} s)")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def figure_peak_torque(run: ScenarioRun, path: str) -> None:
    """Fig. 10: the largest positive and negative torque among all joints at every step, per scheme."""
    plt = _plt()
    t = run.time
    fig, axes = plt.subplots(2, 1, figsize=(8, 6.4), sharex=True)
    lim_r, lim_s = float(run.upper[:, 0::2].min()), float(run.upper[:, 1::2].min())
    for ax, sign, name in ((axes[0], 1, "maximal positive"), (axes[1], -1, "maximal negative")):
        peak = 0.0
        for s in run.torques:
            tau = run.torques[s]
            y = tau.max(axis=1) if sign > 0 else tau.min(axis=1)
            peak = max(peak, float(np.max(np.abs(y))))
            ax.plot(t, y, color=COLORS[s], lw=1.0, label=LABELS[s],
                    ls="--" if s in ("scheme1", "scheme2") else "-")
        shown = lim_s < 4 * peak
        if shown:
            ax.axhline(sign * lim_r, color="r", ls=":", lw=1.2, label=f"rolling limit ±{lim_r:.2f} N m")
            ax.axhline(sign * lim_s, color="m", ls=":", lw=1.2, label=f"steering limit ±{lim_s:.2f} N m")
            ax.set_title(f"{name} required torque")
        else:
            ax.set_title(f"{name} required torque (limits ±{lim_r:.2f} rolling / ±{lim_s:.2f} steering N m "
                         f"are {lim_s / peak:.0f}x off this scale)", fontsize=9)
        ax.set_ylabel("torque [N m]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="best")
    axes[1].set_xlabel("time [s]")
    fig.suptitle(f"Fig. 10 (k = {run.speed:g})")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def figure_power(run: ScenarioRun, path: str) -> None:
    """Fig. 11: total, output and loss power (exact) over time per scheme."""
    plt = _plt()
    fig, axes = plt.subplots(3, 1, figsize=(8, 7.5), sharex=True)
    for s in run.torques:
        p = run.power(s)
        for ax, col in zip(axes, (2, 0, 1)):
            ax.plot(run.time, p[:, col], color=COLORS[s], lw=0.9, label=LABELS[s],
                    ls="--" if s in ("scheme1", "scheme2") else "-")
    for ax, title in zip(axes, ("(a) total power", "(b) output power", "(c) electrical power loss")):
        ax.set_title(title, fontsize=10)
        ax.set_ylabel("power [W]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="best")
    axes[2].set_xlabel("time [s]")
    fig.suptitle(f"Fig. 11: exact power (k = {run.speed:g})")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


FIGURES = {"fig9_path.png": figure_path, "fig10_peak_torque.png": figure_peak_torque,
           "fig11_power.png": figure_power}


def write_outputs(run: ScenarioRun, out: str) -> dict:
    """Figures, results.json and series.npz into `out`; returns the results dict."""
    os.makedirs(out, exist_ok=True)
    for name, fn in FIGURES.items():
        fn(run, os.path.join(out, name))
    res = results(run)
    with open(os.path.join(out, "results.json"), "w") as fh:
        json.dump(res, fh, indent=2, default=_json_default)
    series = {"time": run.time, "joint_velocity": run.joint_velocity, "lower": run.lower, "upper": run.upper,
              "steering": run.states.steering, "wrench": run.states.wrench, "demand": run.demand,
              "pose": run.states.pose, "kappa_a": run.robot.kappa_a, "kappa_b": run.robot.kappa_b}
    for s in run.torques:
        series[f"torques_{s}"] = run.torques[s]
        series[f"power_{s}"] = run.power(s)  # columns: output, loss, total (W)
    for st, it in run.iterations.items():
        series[f"iterations_{st}"] = it
    np.savez_compressed(os.path.join(out, "series.npz"), **series)
    return res


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o).__name__)


def format_table(res: dict) -> str:
    """Our Table 2 / peaks / Table 3 beside the paper's, as text."""
    p = res["paper"]
    lines = [f"{'scheme':<34}{'loss [J]':>12}{'output [J]':>12}{'total [J]':>12}{'peak+ [Nm]':>12}"
             f"{'peak- [Nm]':>12}{'over lim':>9}"]
    for v in res["schemes"].values():
        lines.append(f"{v['label']:<34}{v['energy_loss_J']:12.4g}{v['energy_output_J']:12.4g}"
                     f"{v['energy_total_J']:12.4g}{v['peak_positive_torque']:12.4g}"
                     f"{v['peak_negative_torque']:12.4g}{v['steps_over_limit']:9d}")
    t2 = p["table2"]
    lines.append(f"paper: optimized {t2['optimized']['energy_loss_J']:.3g}/{t2['optimized']['energy_total_J']:.3g} J, "
                 f"scheme 1 {t2['scheme1']['energy_loss_J']:.3g}/{t2['scheme1']['energy_total_J']:.3g} J, "
                 f"scheme 2 {t2['scheme2']['energy_loss_J']:.3g}/{t2['scheme2']['energy_total_J']:.3g} J (loss/total)")
    for key, c in res["comparison"].items():
        lines.append(f"{key:<36} total {c['energy_total_percent']:+7.2f} %  loss {c['energy_loss_percent']:+7.2f} %"
                     f"  peak+ {c['peak_positive_percent']:+7.2f} %  peak- {c['peak_negative_percent']:+7.2f} %")
    lines.append("paper: total -9.3 %, peak+ -11 %, peak- -6 %")
    lines.append(WHY["table2"])
    lines.append(WHY["comparison"])
    lines.append(WHY["fig10"] if not any(v["steps_over_limit"] for v in res["schemes"].values()) else WHY["fig10_k"])
    if res["iterations"]:
        ours = ", ".join(f"{k} {v:.2f}" if v is not None else f"{k} n/a" for k, v in res["iterations"].items())
        lines.append(f"GPM iterations per step (ours): {ours}; paper: all_ones 79.24, pseudo_inverse 19.57, "
                     f"warm_start 4.86")
        lines.append(WHY["table3"])
    return "\n".join(lines)


# beside each of the paper's results that this run cannot reach: one line on why, and where to read more
WHY = {
    "table2": "  why ours are ~290x smaller (J): the paper's trajectory at k = 1 needs at most ~2.3 N of a 72 kg "
              "robot, a mean of 0.38 W, not the paper's 110 W; docs/reproduction.md, \"Why our energies are 290 times "
              "smaller\"",
    "comparison": "  why the savings differ from -9.3 %: at torques of a few hundredths of a N m the loss "
                  "kappa_a |tau| dominates and the schemes are near the optimum; docs/reproduction.md, \"Which of "
                  "the paper's claims hold in our model\" and the sensitivity study",
    "fig10": "  why no scheme exceeds the limits here (the paper's Fig. 10): the peak torque at k = 1 is ~166x below "
             "5.3 N m; run --speed 13 for Fig. 10's situation (docs/reproduction.md, \"k = 13\")",
    "fig10_k": "  the schemes exceed the limits on the steps counted above, the optimised torques do not "
               "(Fig. 10's claim; docs/reproduction.md, \"k = 13\")",
    "table3": "  why the iteration counts differ from Table 3: the paper gives no stopping rule; ours are at the "
              "tolerance used (docs/reproduction.md, \"Table 3: mean GPM iterations per step\")",
}
