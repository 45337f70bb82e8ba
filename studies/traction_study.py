"""`pcw-allocator traction-study`: box traction (Eq. 33) against friction circles with load transfer (issue 15).

Scenarios (docs/traction.md states and justifies every parameter):

- ``paper_k1``, ``paper_k13``: the paper's scenario (docs/spec.md section 5, the trajectory `reproduce` runs: Eq. 41
  sampled every 0.1 s) at speed factors 1 and 13, on `paper-4pcw-rigid` (the paper robot with the bodies of
  docs/paper-4pcw.urdf: rigid-body dynamics, loads at the tyres' contact points) with its mass centre at the
  reference point and no height (the paper gives none): the normal forces are the static ones at each step's
  steering, the same for both models, so the only difference between them is the circle against the box;
- ``dash``: a scenario of our own where load transfer matters: the same robot with its mass centre
  `com_height` = 0.5 m above the floor (one wheelbase: a mobile manipulator with its arm up, or a tall service
  robot), dashing 1.6 m diagonally across an aisle from rest to rest in 1.4 s while turning 90 degrees
  (Eq. 41's 1 - cos profile on every coordinate, half a period: peak acceleration 4.0 m/s^2 = 0.41 g at
  launch and at the stop), sampled every 0.02 s. A wheel lifts off at launch and at the stop.

Traction models, all with the same mu (MU, the preset's rolling coefficient):

- ``box``: Eq. 33 with mu_c = mu for both joints, |tau_j| <= mu N_static lever_j (the static load split at
  the step's steering, docs/model.md "Normal forces"), within the motor limits
  (the preset's own steering coefficient 0.5663 would give the box a tighter steering limit than the circle
  has: not a like-for-like comparison);
- ``circle``: ||(tau_roll / r, tau_steer / b)|| <= mu N_i, N_i with load transfer from the platform's true
  body-frame acceleration (R^T a_world, omega_dot) at com_height, exact cones (--exact-backend, clarabel);
- ``polygon``: the same circles as the inscribed k-gon of a QP backend (--polygon-backend, daqp, default
  sides).

Every solve is the exact (delta = 0) energy criterion, chained (warm-started) with an Allocator per model.
Utilisation ||f_i|| / (mu N_i) is computed for every model with the circle model's N_i (the load the floor
actually carries); a step where the box solution has ||f_i|| > mu N_i on some wheel (1e-9 relative) is a step
where it would slip; a lifted wheel (N_i = 0) asked for any force counts as slipping (utilisation inf).

Writes OUT/traction_study.json and the figures into --out (studies/outputs.py); with --update-docs also
docs/results/traction/traction_study.json and the figures in docs/figures/.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import os
from dataclasses import dataclass

import numpy as np

from allocator.missions import DASH, DashTrajectory
from studies import outputs

MU = 0.6  # the preset's rolling Coulomb coefficient: Eq. 33 with N = 176.6 N gives the paper's 5.3 N m
ROBOT = "paper-4pcw-rigid"  # the paper robot with its URDF's bodies: loads at the contact points
SLIP_TOL = 1e-9  # relative: ||f|| > (1 + SLIP_TOL) mu N counts as slipping
MODELS = ("box", "circle", "polygon")
LABELS = {"box": "box (Eq. 33)", "circle": "circle (exact cones)", "polygon": "polygon (inscribed k-gon)"}
COLORS = {"box": "tab:red", "circle": "tab:blue", "polygon": "tab:green"}
WHEELS = ("front-left", "rear-left", "rear-right", "front-right")  # paper-4pcw's order (counter-clockwise)


# the scenario of our own, DashTrajectory and DASH, is in allocator/missions.py (a mission of the service's page)


@dataclass(frozen=True)
class Scenario:
    name: str
    title: str
    trajectory: object
    step: float
    com_height: float


def scenarios(which=("paper_k1", "paper_k13", "dash"), duration: float | None = None) -> list[Scenario]:
    from allocator.trajectory import PAPER_STEP, PaperTrajectory

    out = []
    for name in which:
        if name.startswith("paper_k"):
            k = float(name[len("paper_k"):])
            out.append(Scenario(name, f"paper scenario, k = {k:g}", PaperTrajectory(k), PAPER_STEP, 0.0))
        elif name == "dash":
            tr = DashTrajectory(DASH["distance_m"], DASH["time_s"], DASH["turn_rad"])
            out.append(Scenario(name, f"diagonal dash, com_height = {DASH['com_height_m']:g} m", tr, DASH["step_s"],
                                DASH["com_height_m"]))
        else:
            raise ValueError(f"unknown scenario {name!r}; scenarios: paper_k<speed>, dash")
    if duration is not None:
        out = [s if s.name == "dash" else Scenario(s.name, s.title, _Cut(s.trajectory, duration), s.step,
                                                   s.com_height) for s in out]
    return out


@dataclass(frozen=True)
class _Cut:
    """A trajectory cut to a shorter duration (--quick)."""

    inner: object
    length: float

    @property
    def duration(self) -> float:
        return min(self.length, self.inner.duration)  # type: ignore[attr-defined]

    def pose(self, t):
        return self.inner.pose(t)  # type: ignore[attr-defined]

    def velocity(self, t):
        return self.inner.velocity(t)  # type: ignore[attr-defined]

    def acceleration(self, t):
        return self.inner.acceleration(t)  # type: ignore[attr-defined]


# --- robots ------------------------------------------------------------------------------------------------
def study_robot(model: str, com_height: float = 0.0, mu: float = MU, base: str = ROBOT):
    """The preset with `model` traction at friction coefficient mu: box = Eq. 33 with mu_c = mu on both joints
    (no viscous term), circle = friction circles at mu; the mass centre at com_height."""
    from allocator.presets import preset
    from allocator.robot import load_robot

    d = copy.deepcopy(preset(base))
    tr = dict(d.get("traction") or {})
    if model == "box":
        tr.update(model="box", rolling_coulomb=mu, steering_coulomb=mu, viscous=0.0)
    else:
        tr.update(model="circle", mu=mu)
    d["traction"] = tr
    d["platform"] = dict(d["platform"], com_height=com_height)
    return load_robot(d)


def circle_kind(backend: str) -> str:
    """'exact' or 'polygon': how the backend solves friction circles, from the registry's data."""
    from allocator.backends import backend_spec

    kind = backend_spec(backend).circle
    if not kind:
        raise ValueError(f"backend {backend!r} does not solve friction circles")
    return "polygon" if kind == "polygon" else "exact"


# --- running ---------------------------------------------------------------------------------------------
@dataclass
class Run:
    scenario: Scenario
    states: object
    acceleration: np.ndarray  # (T, 3) body-frame (a_x, a_y, omega_dot) given to the circle model
    torques: dict  # model -> (T, m)
    status: dict  # model -> (T,) str
    objective: dict  # model -> (T,)
    unallocated: dict  # model -> (T,) max |unallocated wrench|
    normal_forces: np.ndarray  # (T, n), the circle model's
    static_forces: np.ndarray  # (T, n), the box's: the static split at each step's steering
    radius: np.ndarray
    offset: np.ndarray
    kappa: tuple
    polygon_sides: int | None
    failures: list  # steps where a backend gave no answer (BackendFailure): zero torques, status "failed"

    def power(self, model: str) -> np.ndarray:
        """(T,) exact total power (W)."""
        from allocator.energy import power_split

        return np.array([power_split(t, q, *self.kappa, 0.0).total
                         for t, q in zip(self.torques[model], self.states.joint_velocity)])

    def utilisation(self, model: str) -> np.ndarray:
        """(T, n) ||f_i|| / (mu N_i) with the circle model's N_i (inf: force on a lifted wheel)."""
        f = np.linalg.norm(self.torques[model].reshape(len(self.states.time), -1, 2)
                           / np.column_stack([self.radius, self.offset]), axis=2)
        cap = MU * self.normal_forces
        safe = np.where(cap > 0, cap, 1.0)
        return np.where(cap > 0, f / safe, np.where(f > 1e-9, np.inf, 0.0))


def body_acceleration(states, trajectory) -> np.ndarray:
    """The reference point's body-frame acceleration along the states (allocator.missions.body_acceleration)."""
    from allocator.missions import body_acceleration as along

    return along(states.pose, trajectory.acceleration(states.time))


def run_scenario(sc: Scenario, exact_backend: str = "clarabel", polygon_backend: str = "daqp",
                 bar=None, base: str = ROBOT) -> Run:
    from allocator import Allocator
    from allocator.errors import BackendFailure
    from allocator.trajectory import trajectory_states

    robots = {"box": study_robot("box", sc.com_height, base=base),
              "circle": study_robot("circle", sc.com_height, base=base)}
    robots["polygon"] = robots["circle"]
    backends = {"box": exact_backend, "circle": exact_backend, "polygon": polygon_backend}
    allocs = {m: Allocator(robots[m], "energy", backends[m], delta=0.0) for m in MODELS}
    states = trajectory_states(robots["circle"], sc.trajectory, step=sc.step)  # type: ignore[arg-type]
    acc = body_acceleration(states, sc.trajectory)
    T, robot = len(states.time), robots["circle"]
    torques = {m: np.empty((T, robot.m)) for m in MODELS}
    status = {m: np.empty(T, dtype=object) for m in MODELS}
    objective = {m: np.empty(T) for m in MODELS}
    unallocated = {m: np.zeros(T) for m in MODELS}
    N = np.empty((T, robot.n))
    failures: list[dict] = []
    sides = None
    for k in range(T):
        for m in MODELS:
            extra = {"acceleration": acc[k]} if m != "box" else {}
            try:
                r = allocs[m].step(states.steering[k], states.wrench[k], states.joint_velocity[k], **extra)
            except BackendFailure as e:  # a solver that gives no answer: no torques, the wrench unallocated
                torques[m][k], status[m][k], objective[m][k] = 0.0, "failed", np.nan
                unallocated[m][k] = float(np.abs(states.wrench[k]).max())
                failures.append({"model": m, "step": k, "time_s": float(states.time[k]), "error": str(e)})
                allocs[m].reset()
                continue
            torques[m][k], status[m][k], objective[m][k] = r.torques, r.status, r.objective
            if r.unallocated_wrench is not None:
                unallocated[m][k] = float(np.abs(r.unallocated_wrench).max())
            if m == "circle":
                N[k] = r.normal_forces
            if m == "polygon":
                sides = r.polygon_sides
        if bar is not None:
            bar.update(1)
    static = np.array([robots["box"].static_normal_forces(phi) for phi in states.steering])
    return Run(sc, states, acc, torques, status, objective, unallocated, N, static,
               robot.radius.copy(), robot.offset.copy(), (robot.kappa_a, robot.kappa_b), sides, failures)


# --- summaries -------------------------------------------------------------------------------------------
def model_summary(run: Run, model: str) -> dict:
    from allocator.energy import trajectory_energy

    e = trajectory_energy(run.states.time, run.torques[model], run.states.joint_velocity, *run.kappa, delta=0.0)
    u = run.utilisation(model)
    over = u > 1.0 + SLIP_TOL
    st = run.status[model]
    return {
        "energy_total_J": e.total, "energy_loss_J": e.loss, "energy_output_J": e.output,
        "status": {s: int(np.count_nonzero(st == s)) for s in sorted(set(st.tolist()))},
        "peak_utilisation": [_finite(x) for x in u.max(axis=0)],
        "peak_utilisation_all": _finite(float(u.max())),
        "slip_steps": int(np.count_nonzero(over.any(axis=1))),
        "slip_steps_per_wheel": [int(x) for x in over.sum(axis=0)],
        "slip_steps_on_lifted_wheels": int(np.count_nonzero((over & (run.normal_forces == 0)).any(axis=1))),
        "max_unallocated_wrench": float(run.unallocated[model].max()),
        "failures": [f for f in run.failures if f["model"] == model],
    }


def _finite(x: float):
    return "inf" if not np.isfinite(x) else float(x)


def polygon_vs_exact(run: Run) -> dict:
    both = (run.status["polygon"] == "optimal") & (run.status["circle"] == "optimal")
    e, p = run.objective["circle"][both], run.objective["polygon"][both]
    gap = (p - e) / np.maximum(np.abs(e), 1e-12)
    touching = run.utilisation("circle")[both].max(axis=1) >= 1.0 - 1e-6  # the exact answer on a circle
    sides = run.polygon_sides or 0
    diff = run.status["polygon"] != run.status["circle"]
    return {
        "polygon_sides": run.polygon_sides, "cos_pi_over_k": math.cos(math.pi / sides) if sides else None,
        "steps_both_optimal": int(both.sum()), "steps_status_differs": int(diff.sum()),
        "status_differs_examples": [(float(run.states.time[k]), str(run.status["circle"][k]),
                                     str(run.status["polygon"][k])) for k in np.flatnonzero(diff)[:5]],
        "steps_exact_on_a_circle": int(touching.sum()),
        "max_step_gap": float(gap.max()) if gap.size else 0.0,
        "median_step_gap_on_a_circle": float(np.median(gap[touching])) if touching.any() else 0.0,
        "min_step_gap": float(gap.min()) if gap.size else 0.0,
        "max_polygon_utilisation": float(run.utilisation("polygon").max()),
    }


def summary(run: Run) -> dict:
    sc = run.scenario
    models = {m: model_summary(run, m) for m in MODELS}
    for m in MODELS:
        models[m]["label"] = LABELS[m]
    lifted = run.normal_forces == 0
    box_e = models["box"]["energy_total_J"]
    common = np.logical_and.reduce([run.status[m] == "optimal" for m in MODELS])
    for m in MODELS:  # the energies over the steps every model meets the wrench (rectangle rule)
        p = run.power(m)
        models[m]["energy_common_optimal_J"] = float(p[common].sum() * run.scenario.step)
    out = {
        "title": sc.title, "steps": len(run.states.time), "step_s": sc.step,
        "duration_s": float(run.states.time[-1]), "com_height_m": sc.com_height,
        "models": models,
        "energy_circle_vs_box_percent": 100.0 * (models["circle"]["energy_total_J"] - box_e) / box_e,
        "energy_polygon_vs_circle_percent": 100.0 * (models["polygon"]["energy_total_J"]
                                                     - models["circle"]["energy_total_J"])
                                            / models["circle"]["energy_total_J"],
        "steps_all_optimal": int(common.sum()),
        "energy_common_circle_vs_box_percent": 100.0 * (models["circle"]["energy_common_optimal_J"]
                                                        / models["box"]["energy_common_optimal_J"] - 1.0)
                                               if common.any() else None,
        "polygon_vs_exact": polygon_vs_exact(run),
        "normal_forces": {"static_min_N": run.static_forces.min(axis=0).tolist(),
                          "static_max_N": run.static_forces.max(axis=0).tolist(),
                          "min_N": run.normal_forces.min(axis=0).tolist(),
                          "max_N": run.normal_forces.max(axis=0).tolist(),
                          "max_transfer_N": float(np.abs(run.normal_forces - run.static_forces).max()),
                          "lift_off_steps": int(lifted.any(axis=1).sum()),
                          "lift_off_steps_per_wheel": [int(x) for x in lifted.sum(axis=0)]},
        "peak_acceleration_m_s2": float(np.hypot(run.acceleration[:, 0], run.acceleration[:, 1]).max()),
        "peak_yaw_acceleration_rad_s2": float(np.abs(run.acceleration[:, 2]).max()),
        "peak_wrench": np.abs(run.states.wrench).max(axis=0).tolist(),
    }
    if isinstance(sc.trajectory, DashTrajectory):
        out["trajectory"] = {**DASH, "peak_acceleration_g": sc.trajectory.peak_acceleration / 9.81,
                             "profile": "a (1 - cos(pi t / T)) on x, y (distance / sqrt 2 each) and heading"}
    return out


# --- figures ---------------------------------------------------------------------------------------------
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def figure_utilisation(run: Run, path: str) -> None:
    """Per wheel over time: ||f|| / (mu N) of the box and of the circle solution, the slip line at 1, the steps
    where the wheel is lifted shaded (a box force there is drawn at the top edge, marked x)."""
    plt = _plt()
    t = run.states.time
    ub, uc, up = run.utilisation("box"), run.utilisation("circle"), run.utilisation("polygon")
    finite_max = max(1.0, float(np.nanmax(np.where(np.isfinite(ub), ub, np.nan))))
    top = min(max(1.25, 1.08 * finite_max), 4.0)
    fig, axes = plt.subplots(2, 2, figsize=(10, 6.4), sharex=True, sharey=True)
    for i, ax in enumerate(axes.ravel()):
        lifted = run.normal_forces[:, i] == 0
        if lifted.any():
            ax.fill_between(t, 0, top, where=lifted, color="0.85", step="mid", label="wheel lifted (N = 0)")
        y = np.minimum(ub[:, i], top)
        ax.plot(t, y, color=COLORS["box"], lw=1.3, label=LABELS["box"])
        clipped = ub[:, i] > top
        if clipped.any():
            ax.plot(t[clipped], np.full(clipped.sum(), top), "x", color=COLORS["box"], ms=5,
                    label="box, off scale (inf on a lifted wheel)")
        ax.plot(t, uc[:, i], color=COLORS["circle"], lw=1.3, label=LABELS["circle"])
        ax.plot(t, up[:, i], color=COLORS["polygon"], lw=0.9, ls="--", label=LABELS["polygon"])
        ax.axhline(1.0, color="k", lw=1.0, ls=":", label="slip: ||f|| = mu N")
        ax.set_title(f"wheel {i + 1} ({WHEELS[i]})" if run.normal_forces.shape[1] == 4 else f"wheel {i + 1}",
                     fontsize=10)
        ax.set_ylim(0, top)
        ax.grid(alpha=0.3)
    for ax in axes[:, 0]:
        ax.set_ylabel("||f|| / (mu N)")
    for ax in axes[1]:
        ax.set_xlabel("time [s]")
    handles, labels = [], []
    for ax in axes.ravel():
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=8, frameon=False)
    s = summary_cache(run)
    fig.suptitle(f"Contact-force utilisation, {run.scenario.title} (mu = {MU:g}): box slips on "
                 f"{s['models']['box']['slip_steps']} of {s['steps']} steps", fontsize=11)
    fig.tight_layout(rect=(0, 0.08, 1, 0.96))
    fig.savefig(path, dpi=90)
    plt.close(fig)


def summary_cache(run: Run) -> dict:
    cached = getattr(run, "_summary", None)
    if cached is None:
        cached = summary(run)
        run._summary = cached  # type: ignore[attr-defined]
    return cached


def figure_energy(runs: list[Run], path: str) -> None:
    """Total energy per scenario and model (bars, each scenario on its own scale), saturated steps noted."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(runs), figsize=(3.6 * len(runs), 4.2), squeeze=False)
    for ax, run in zip(axes[0], runs):
        s = summary_cache(run)
        vals = [s["models"][m]["energy_total_J"] for m in MODELS]
        bars = ax.bar(range(len(MODELS)), vals, color=[COLORS[m] for m in MODELS])
        base = vals[0]
        for b, v, m in zip(bars, vals, MODELS):
            sat = s["models"][m]["status"].get("saturated", 0)
            note = f"{v:.5g} J\n{100 * (v - base) / base:+.3g} %" + (f"\n{sat} sat." if sat else "")
            ax.annotate(note, (b.get_x() + b.get_width() / 2, v), ha="center", va="bottom", fontsize=8,
                        xytext=(0, 2), textcoords="offset points")
        ax.set_xticks(range(len(MODELS)), ["box", "circle", "polygon"])
        ax.set_ylim(0, max(vals) * 1.3)
        ax.set_title(run.scenario.title, fontsize=9)
        ax.set_ylabel("total energy [J] (exact)")
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle("Energy: box vs friction circles (% against the box; 'sat.' = steps where the wrench is "
                 "beyond the traction)", fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    fig.savefig(path, dpi=90)
    plt.close(fig)


def figure_normal_forces(run: Run, path: str) -> None:
    """The circle model's N_i over time against the static split at the same steering (dotted, the box's),
    lift-off shaded; acceleration below."""
    plt = _plt()
    t = run.states.time
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(8.5, 7.0), sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    for i in range(run.normal_forces.shape[1]):
        name = WHEELS[i] if run.normal_forces.shape[1] == 4 else f"{i + 1}"
        line, = ax.plot(t, run.normal_forces[:, i], lw=1.4, label=f"N{i + 1} ({name})")
        ax.plot(t, run.static_forces[:, i], ls=":", lw=1.1, color=line.get_color())
    ax.plot([], [], color="k", ls=":", lw=1.1, label="static split at that steering (box)")
    lifted = (run.normal_forces == 0).any(axis=1)
    if lifted.any():
        top = float(run.normal_forces.max()) * 1.05
        ax.fill_between(t, 0, top, where=lifted, color="0.88", step="mid", label="a wheel lifted")
        ax.set_ylim(0, top)
    ax.set_ylabel("normal force [N]")
    what = "with load transfer" if run.scenario.com_height > 0 else "(com_height = 0: no load transfer; the " \
        "static split at each steering)"
    ax.set_title(f"Normal forces at the contact points {what}\n{run.scenario.title}", fontsize=10, pad=36)
    ax.legend(fontsize=8, ncol=4, loc="lower center", bbox_to_anchor=(0.5, 1.0), frameon=False)
    ax.grid(alpha=0.3)
    ax2.plot(t, run.acceleration[:, 0], label="a_x (body)")
    ax2.plot(t, run.acceleration[:, 1], label="a_y (body)")
    ax2.plot(t, np.hypot(run.acceleration[:, 0], run.acceleration[:, 1]), "k", lw=1.2, label="|a|")
    ax2.set_ylabel("acceleration [m/s²]")
    ax2.set_xlabel("time [s]")
    ax2.legend(fontsize=8, ncol=3)
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def write_outputs(runs: list[Run], out: str, figures: str | None, options: dict) -> dict:
    os.makedirs(out, exist_ok=True)
    res = {"mu": MU, "slip_tolerance": SLIP_TOL, "options": options,
           "robot": options.get("robot", ROBOT),
           "box": "Eq. 33 with mu_c = mu on both joints, the static N at each step's steering (docs/model.md, "
                  "Normal forces)",
           "circle_normal_forces": "least-norm split at the contact points with load transfer and lift-off "
                                   "(docs/model.md T1-T5), from the body-frame acceleration R^T a_world and "
                                   "omega_dot",
           "utilisation": "||f_i|| / (mu N_i) with the circle model's N_i, for every model",
           "energies": "exact (delta = 0), trapezoidal rule over the steps",
           "scenarios": {r.scenario.name: summary_cache(r) for r in runs}}
    with open(os.path.join(out, "traction_study.json"), "w") as fh:
        json.dump(res, fh, indent=2)
    written = []
    if figures:
        os.makedirs(figures, exist_ok=True)
        for r in runs:
            p = os.path.join(figures, f"traction_utilisation_{r.scenario.name}.png")
            figure_utilisation(r, p)
            written.append(p)
        p = os.path.join(figures, "traction_energy.png")
        figure_energy(runs, p)
        written.append(p)
        for r in runs:  # with a rigid robot's contact points the loads move with the steering even at h = 0
            if r.scenario.com_height > 0 or np.ptp(r.static_forces, axis=0).max() > 1e-9:
                p = os.path.join(figures, f"traction_normal_forces_{r.scenario.name}.png")
                figure_normal_forces(r, p)
                written.append(p)
    res["figures"] = written
    return res


def format_table(res: dict) -> str:
    lines = [f"mu = {res['mu']:g}; utilisation ||f|| / (mu N) with the circle model's N; energies exact", "",
             f"{'scenario':<12}{'model':<10}{'energy [J]':>12}{'vs box':>11}{'peak util per wheel':>34}"
             f"{'slip steps':>12}{'saturated':>11}"]
    for name, s in res["scenarios"].items():
        box = s["models"]["box"]["energy_total_J"]
        for m, v in s["models"].items():
            peaks = " ".join(f"{p:6.3f}" if p != "inf" else "   inf" for p in v["peak_utilisation"])
            rel = 100 * (v["energy_total_J"] - box) / box
            lines.append(f"{name:<12}{m:<10}{v['energy_total_J']:12.5g}{rel:+10.4f}%"
                         f"{peaks:>34}{v['slip_steps']:>7d}/{s['steps']:<4d}{v['status'].get('saturated', 0):>11d}")
        for m, v in s["models"].items():
            for f in v["failures"]:
                lines.append(f"{'':<12}{m} failed at step {f['step']} (t = {f['time_s']:.2f} s): {f['error']}")
        pv = s["polygon_vs_exact"]
        lines.append(f"{'':<12}polygon k={pv['polygon_sides']}: max step gap {pv['max_step_gap']:.2e} (bound: "
                     f"inside the circle of radius cos(pi/k) = {pv['cos_pi_over_k']:.4f}), max utilisation "
                     f"{pv['max_polygon_utilisation']:.6f}, status differs on {pv['steps_status_differs']} steps")
        if s["energy_common_circle_vs_box_percent"] is not None:
            lines.append(f"{'':<12}on the {s['steps_all_optimal']} steps where every model is optimal: circle "
                         f"{s['energy_common_circle_vs_box_percent']:+.4f} % energy against the box")
        nf = s["normal_forces"]
        lines.append(f"{'':<12}N min {np.round(nf['min_N'], 1).tolist()} max {np.round(nf['max_N'], 1).tolist()}, "
                     f"lift-off on {nf['lift_off_steps']} steps")
    return "\n".join(lines)


# --- CLI -------------------------------------------------------------------------------------------------
def configure(parser: argparse.ArgumentParser) -> None:
    outputs.add_arguments(parser, "traction-study",
                          "docs/results/traction/traction_study.json and the traction_*.png in docs/figures/")
    parser.add_argument("--figures", default=None, help="directory of the figures (default: --out; '' to skip)")
    parser.add_argument("--robot", default=ROBOT, help="the preset to study (its traction is replaced by "
                        "the study's box and circle at mu = 0.6)")
    parser.add_argument("--scenarios", default="paper_k1,paper_k13,dash",
                        help="comma-separated: paper_k<speed> (the paper's trajectory at that k) and dash")
    parser.add_argument("--exact-backend", default="clarabel", help="backend for the box and the exact circles")
    parser.add_argument("--polygon-backend", default="daqp", help="QP backend for the inscribed polygons "
                        "(daqp: osqp does not converge on some exact-energy steps, docs/traction.md)")
    parser.add_argument("--quick", action="store_true", help="the paper scenarios cut to their first 10 s")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args) -> int:
    from tqdm import tqdm

    if circle_kind(args.exact_backend) != "exact":
        raise ValueError(f"--exact-backend {args.exact_backend!r} solves circles by polygons, not exactly")
    if circle_kind(args.polygon_backend) != "polygon":
        raise ValueError(f"--polygon-backend {args.polygon_backend!r} does not solve circles by polygons")
    partial = [flag for flag, on in (("--quick", args.quick), (f"--robot {args.robot}", args.robot != ROBOT),
                                     ("--scenarios", args.scenarios != "paper_k1,paper_k13,dash")) if on]
    outputs.refuse_partial(args, ", ".join(partial) or None)
    out = outputs.out_dir(args, "traction-study")
    figures = str(out) if args.figures is None else args.figures
    scs = scenarios(tuple(s.strip() for s in args.scenarios.split(",") if s.strip()),
                    duration=10.0 if args.quick else None)
    total = sum(int(math.floor(s.trajectory.duration / s.step + 1e-9)) + 1 for s in scs)  # type: ignore[attr-defined]
    runs = []
    with tqdm(total=total, desc="traction-study", unit="step", disable=args.no_progress, leave=False) as bar:
        for sc in scs:
            runs.append(run_scenario(sc, args.exact_backend, args.polygon_backend, bar=bar, base=args.robot))
    res = write_outputs(runs, str(out), figures or None,
                        {"robot": args.robot, "exact_backend": args.exact_backend,
                         "polygon_backend": args.polygon_backend, "quick": bool(args.quick)})
    print(format_table(res))
    print(f"wrote {out / 'traction_study.json'}" + (f" and {', '.join(res['figures'])}" if res["figures"] else ""))
    if outputs.updating_docs(args):
        from pathlib import Path

        outputs.publish(out / "traction_study.json", "results", "traction", "traction_study.json")
        for f in res["figures"]:
            outputs.publish(Path(f), "figures", Path(f).name)
    return 0


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    configure(p)
    raise SystemExit(run(p.parse_args()))
