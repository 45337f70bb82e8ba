"""Figures and the top-view animation of a twin run (`pcw-allocator simulate`, docs/twin.md)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

WHEEL_COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink",
                "tab:olive")


def run_figure(run, title: str, path: Path) -> Path:
    """Tracking error, joint torques, cumulative energy and friction use of one run (2 x 2 panels)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = run.data
    t = d["time"]
    fig, ax = plt.subplots(2, 2, figsize=(12, 7.5), constrained_layout=True)
    a = ax[0, 0]
    a.plot(t, 1e3 * run.position_error, color="tab:blue", label="position |p_ref - p| (mm)")
    a.plot(t, 1e3 * run.heading_error, color="tab:red", label="heading |theta_ref - theta| (mrad)")
    a.set_xlabel("time (s)")
    a.set_ylabel("tracking error (mm, mrad)")
    a.set_title("tracking error")
    a.legend(loc="upper right", fontsize=8)
    a = ax[0, 1]
    tau = d["torques"]
    for i in range(run.robot.n):
        c = WHEEL_COLORS[i % len(WHEEL_COLORS)]
        a.plot(t, tau[:, 2 * i], color=c, lw=0.8, label=f"rolling {i + 1}")
        a.plot(t, tau[:, 2 * i + 1], color=c, lw=0.8, ls="--", label=f"steering {i + 1}")
    a.set_xlabel("time (s)")
    a.set_ylabel("torque (N m)")
    a.set_title("joint torques applied in MuJoCo")
    a.legend(ncol=2, fontsize=7, loc="upper right")
    a = ax[1, 0]
    p = np.asarray(d["model_power"])
    a.plot(t, np.cumsum(p) * run.control_period, color="tab:green", label="the allocator's power, integrated")
    a.axhline(run.energy, color="k", ls=":", label=f"measured in MuJoCo: {run.energy:.4g} J")
    a.set_xlabel("time (s)")
    a.set_ylabel("energy (J)")
    a.set_title("electrical energy (docs/spec.md section 3)")
    a.legend(loc="upper left", fontsize=8)
    a = ax[1, 1]
    u = run.utilisation()
    for i in range(run.robot.n):
        a.plot(t, u[:, i], color=WHEEL_COLORS[i % len(WHEEL_COLORS)], lw=0.8, label=f"wheel {i + 1}")
    a.axhline(1.0, color="k", ls=":", label="friction circle (mu N)")
    a.set_xlabel("time (s)")
    a.set_ylabel("|friction force| / (mu N)")
    a.set_title(f"friction use in MuJoCo (mu = {run.mu:g})")
    a.legend(ncol=2, fontsize=7, loc="upper right")
    fig.suptitle(f"physics twin: {title}")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def loads_figure(run, title: str, path: Path) -> Path:
    """The normal forces along a run: MuJoCo's per wheel against the load split the allocator used (top); the
    largest difference per tick as a share of the static load, beside the fraction of the controller's
    command the demand limit let through (bottom)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from twin.simulation import CONTACT_TRANSIENT

    d, robot = run.data, run.robot
    t = d["time"]
    static = robot.total_mass * 9.81 / robot.n
    fig, ax = plt.subplots(2, 1, figsize=(11, 7.5), sharex=True, constrained_layout=True,
                           gridspec_kw={"height_ratios": [3, 2]})
    a = ax[0]
    for i in range(robot.n):
        c = WHEEL_COLORS[i % len(WHEEL_COLORS)]
        a.plot(t, d["contact_force"][:, i, 2], color=c, lw=1.6, label=f"wheel {i + 1}: MuJoCo")
        a.plot(t, d["model_normal_force"][:, i], color="k", lw=0.8, ls="--",
               label="the allocator's load split" if i == 0 else None)
    a.axhline(static, color="0.6", lw=0.8, ls=":", label=f"static load M g / n = {static:.1f} N")
    a.set_ylabel("normal force (N)")
    a.set_title("normal forces: MuJoCo's contacts against the load split at the allocated acceleration")
    a.legend(ncol=3, fontsize=8, loc="upper left")
    a = ax[1]
    err = np.abs(d["model_normal_force"] - d["contact_force"][..., 2]).max(axis=1)
    a.plot(t, 100 * err / static, color="tab:purple", lw=1.2, label="max over wheels |N_model - N_MuJoCo|")
    a.axhline(1.0, color="tab:purple", ls=":", lw=1, label="1 % of the static load")
    a.axvspan(0, CONTACT_TRANSIENT, color="0.85", label=f"first {1e3 * CONTACT_TRANSIENT:.0f} ms (contacts settle)")
    a.set_ylim(0, max(3.0, 1.1 * float(np.nanmax(100 * err[t >= CONTACT_TRANSIENT] / static))))
    a.set_ylabel("difference (% of static load)")
    a.set_xlabel("time (s)")
    b = a.twinx()
    b.plot(t, d["demand_scale"], color="tab:green", lw=1.0, label="demand limit: fraction of the command allocated")
    b.set_ylim(0, 1.05)
    b.set_ylabel("fraction of the command", color="tab:green")
    if np.isfinite(run.reference_end) and run.reference_end < t[-1]:
        for x in ax:
            x.axvline(run.reference_end, color="k", lw=0.8, ls="-.")
        ax[0].text(run.reference_end, ax[0].get_ylim()[1], " end of the trajectory (then: hold)", fontsize=8,
                   va="top")
    lines = a.get_legend_handles_labels()
    more = b.get_legend_handles_labels()
    a.legend(lines[0] + more[0], lines[1] + more[1], fontsize=8, loc="upper right")
    fig.suptitle(f"physics twin: {title}")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _outline(robot) -> np.ndarray:
    """The platform drawn as the box around its steering axes (platform frame), closed polygon."""
    lo = np.array([robot.x.min(), robot.y.min()]) - 0.03
    hi = np.array([robot.x.max(), robot.y.max()]) + 0.03
    return np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]], [lo[0], lo[1]]])


def animation(run, title: str, stem: Path, frames: int = 120, fps: int = 15) -> Path:
    """Top view following the robot: the path, the platform, each caster (axis to tyre), the floor's force
    on each tyre against its friction circle mu N (both drawn to one scale). MP4 when ffmpeg is on PATH,
    else GIF (matplotlib's PillowWriter)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter

    d, robot = run.data, run.robot
    T = len(d["time"])
    idx = np.unique(np.linspace(0, T - 1, min(frames, T)).astype(int))
    scale = 0.12 / max(run.mu * float(np.max(robot.normal_force)), 1e-9)  # m per N: the static circle 0.12 m
    reach = float(np.max(np.hypot(robot.x, robot.y))) + 0.35
    fig, ax = plt.subplots(figsize=(6, 6))
    ax.set_aspect("equal")
    ref, pose = d["reference"], d["pose"]
    ax.plot(ref[:, 0], ref[:, 1], color="0.6", ls="--", lw=1, label="reference")
    (trace,) = ax.plot([], [], color="tab:blue", lw=1.2, label="robot (reference point)")
    (body,) = ax.plot([], [], color="k", lw=1.5)
    casters = [ax.plot([], [], color=WHEEL_COLORS[i % 8], lw=2.5)[0] for i in range(robot.n)]
    circles = [plt.Circle((0, 0), 0.0, fill=False, color=WHEEL_COLORS[i % 8], lw=0.8) for i in range(robot.n)]
    for c in circles:
        ax.add_patch(c)
    arrows = [ax.plot([], [], color=WHEEL_COLORS[i % 8], lw=1.5)[0] for i in range(robot.n)]
    text = ax.text(0.02, 0.98, "", transform=ax.transAxes, va="top", fontsize=8)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{title}\nforce on each tyre (line) against its friction circle mu N", fontsize=9)
    ax.legend(loc="lower right", fontsize=7)

    def draw(k):
        x, y, th = pose[k]
        c, s = np.cos(th), np.sin(th)
        R = np.array([[c, -s], [s, c]])
        o = _outline(robot) @ R.T + (x, y)
        body.set_data(o[:, 0], o[:, 1])
        trace.set_data(pose[: k + 1, 0], pose[: k + 1, 1])
        for i in range(robot.n):
            axis = R @ (robot.x[i], robot.y[i]) + (x, y)
            ang = th + d["steering"][k, i]
            e = np.array([np.cos(ang), np.sin(ang)])
            n = np.array([-e[1], e[0]])
            tyre = axis - robot.offset[i] * e
            casters[i].set_data([axis[0], tyre[0]], [axis[1], tyre[1]])
            f = d["contact_force"][k, i]
            circles[i].center = tuple(tyre)
            circles[i].set_radius(scale * run.mu * max(f[2], 0.0))
            tip = tyre + scale * (f[0] * e + f[1] * n)
            arrows[i].set_data([tyre[0], tip[0]], [tyre[1], tip[1]])
        ax.set_xlim(x - reach, x + reach)
        ax.set_ylim(y - reach, y + reach)
        text.set_text(f"t = {d['time'][k]:.2f} s   position error {1e3 * run.position_error[k]:.3f} mm")
        return [body, trace, text, *casters, *circles, *arrows]

    anim = FuncAnimation(fig, draw, frames=idx, blit=False)
    if shutil.which("ffmpeg"):
        path = stem.with_suffix(".mp4")
        anim.save(path, writer=FFMpegWriter(fps=fps), dpi=80)
    else:
        path = stem.with_suffix(".gif")
        anim.save(path, writer=PillowWriter(fps=fps), dpi=80)
    plt.close(fig)
    return path


def compare_figure(rows: dict, title: str, path: Path) -> Path:
    """Energy measured in MuJoCo beside the model's prediction, and the tracking error, per run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(rows)
    labels = [rows[k]["label"] for k in names]
    meas = [rows[k]["energy"]["measured_j"] for k in names]
    pred = [rows[k]["energy"]["predicted_j"] or np.nan for k in names]
    rms = [rows[k]["tracking"]["position_rms_mm"] for k in names]
    y = np.arange(len(names))
    fig, ax = plt.subplots(1, 2, figsize=(13, 0.55 * len(names) + 2.8), constrained_layout=True,
                           gridspec_kw={"width_ratios": [3, 2]})
    ax[0].barh(y - 0.2, meas, 0.4, color="tab:blue", label="measured in MuJoCo (with feedback)")
    ax[0].barh(y + 0.2, pred, 0.4, color="tab:gray", label="predicted by the model (open loop)")
    for k, v in enumerate(meas):
        ax[0].text(v, k - 0.2, f" {v:.4g} J", va="center", fontsize=7)
    ax[0].set_yticks(y, labels, fontsize=8)
    ax[0].invert_yaxis()
    ax[0].set_xlabel("electrical energy (J)")
    ax[0].set_xlim(0, 1.25 * max(meas + [p for p in pred if p == p]))
    ax[0].legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2)
    ax[0].set_title("energy of the mission")
    ax[1].barh(y, rms, 0.5, color="tab:green")
    for k, v in enumerate(rms):
        ax[1].text(v, k, f" {v:.3g}", va="center", fontsize=7)
    ax[1].set_yticks(y, [""] * len(y))
    ax[1].invert_yaxis()
    ax[1].set_xlim(0, 1.3 * max(rms))
    ax[1].set_xlabel("position tracking error, RMS (mm)")
    ax[1].set_title("tracking")
    fig.suptitle(f"physics twin, side by side: {title}")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
