"""`pcw-allocator simulate`: the robot in MuJoCo, a task-space controller, an allocator, in closed loop
(issue 25, docs/twin.md; needs the `[twin]` extra).

    pcw-allocator simulate [--mission paper|dash|FILE] [--backend B] [--criterion C]
                           [--feedforward rigid|paper] [--stream URL] [--out DIR] [--compare] [--update-docs]

Reports tracking error (RMS and max, position and heading), the energy measured from the simulator's joint
torques and velocities through docs/spec.md section 3's motor model beside the energy the model predicts, saturation
and slip; writes OUT/simulate.json, figures and a top-view animation. --compare runs the side-by-side study
(paper against rigid feed-forward; Scheme 1, Scheme 2, the paper's GPM and the exact energy optimum).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

CONTACT_TRANSIENT_S = 0.02  # twin.simulation.CONTACT_TRANSIENT (without importing the twin here)
MAX_GAIN_PERIOD = 0.25  # the PD's natural frequency times the control period (measured: 1.0 diverges)
TARGETS = {"twin_tracking_rms_mm": 1.0, "twin_energy_prediction_error": 0.01}  # paper mission, rigid feed-forward
ALLOCATORS = {  # the side-by-side study: name -> (label, criterion or scheme, backend, options)
    "scheme1": ("Scheme 1 (Eq. 28)", "scheme1", None, {}),
    "scheme2": ("Scheme 2 (Eq. 29)", "scheme2", None, {}),
    "paper_gpm": ("GPM, paper criterion (Eq. 38)", "paper", "gpm", {"preconditioner": "none", "delta": 0.01}),
    "energy_optimum": ("exact energy optimum", "energy", "clarabel", {"delta": 0.0}),
}


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--mission", default="paper", help="paper (Eq. 41), dash (the traction study's) or a "
                        "mission file (TOML/JSON, docs/twin.md) (default paper)")
    parser.add_argument("--speed", type=float, default=1.0, help="the paper mission's speed factor k (default 1)")
    parser.add_argument("--robot", default=None, help="the simulated robot: a preset, a URDF or an inline "
                        "description (*.json) (default: the mission's)")
    parser.add_argument("--backend", default="osqp", help="allocator backend (default osqp)")
    parser.add_argument("--criterion", default="energy", help="allocator criterion (default energy)")
    parser.add_argument("--options", default=None, help="allocator options as a JSON object")
    parser.add_argument("--feedforward", choices=("rigid", "paper"), default=None,
                        help="the controller's model (default: the robot's own dynamics)")
    parser.add_argument("--stream", default=None, metavar="URL",
                        help="allocate over a running service's /v1/stream (e.g. http://127.0.0.1:8000)")
    parser.add_argument("--rate", type=float, default=1000.0, help="physics rate (Hz, >= 1000; default 1000)")
    parser.add_argument("--control-rate", type=float, default=100.0, help="control rate (Hz, default 100)")
    parser.add_argument("--gain", type=float, default=20.0, help="PD natural frequency (rad/s, default 20)")
    parser.add_argument("--duration", type=float, default=None, help="cut the mission to this many seconds")
    parser.add_argument("--hold", type=float, default=None, help="seconds at the last pose after the mission "
                        "(default: the mission's when it runs to its end; the dash 1 s, the paper mission 0)")
    parser.add_argument("--min-load", type=float, default=0.05, help="the demand limit: every wheel keeps this "
                        "fraction of its static load M g / n (default 0.05; docs/twin.md)")
    parser.add_argument("--no-demand-limit", action="store_true", help="allocate every command as the PD "
                        "asks, even one the floor cannot give (the closed loop before the demand limit)")
    parser.add_argument("--mu", type=float, default=None, help="the floor's friction coefficient (default: "
                        "the robot's traction mu, else its rolling Coulomb coefficient)")
    parser.add_argument("--mcap", default=None, help="also record the run as MCAP (docs/mcap.md) to this file")
    parser.add_argument("--compare", action="store_true", help="the side-by-side study (docs/twin.md)")
    parser.add_argument("--no-animation", action="store_true", help="no GIF/MP4")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    from .outputs import add_arguments

    add_arguments(parser, "simulate", docs="docs/figures/twin_*.png and, with --compare, "
                  "docs/results/twin_compare_<mission>.json")


# --- building the pieces ------------------------------------------------------------------------------------
def feedforward_model(robot, kind: str | None):
    """The controller's model: the robot with `kind` dynamics (docs/spec.md section 9), or the robot itself."""
    from allocator import load_robot
    from allocator.errors import RobotDescriptionError

    if kind is None or getattr(robot, "dynamics", "paper") == kind:
        return robot
    desc = robot.to_description()
    desc["dynamics"] = kind
    try:
        return load_robot(desc)
    except RobotDescriptionError as e:
        raise ValueError(f"--feedforward {kind}: the robot cannot have {kind} dynamics: {e}") from None


def plant_robot(mission, ref: str | None):
    from allocator import load_robot

    from .replay import robot_ref

    return load_robot(robot_ref(ref) if ref is not None else mission.robot)


def in_process(robot, criterion: str, backend: str | None, options: dict):
    """An allocate callable for the loop: an Allocator in this process, or one of the paper's schemes."""
    from allocator import Allocator
    from twin.control import InProcess, Scheme

    if criterion in ("scheme1", "scheme2"):
        return Scheme(robot, int(criterion[-1]))
    return InProcess(Allocator(robot, criterion, backend, **options))


def settings_for(args):
    from twin.mjcf import ContactSettings

    if args.rate < 1000:
        raise ValueError(f"--rate: the physics runs at >= 1000 Hz, got {args.rate:g}")
    if not args.control_rate > 0 or args.control_rate > args.rate:
        raise ValueError("--control-rate: must be > 0 and at most --rate")
    if not args.gain > 0 or args.gain / args.control_rate > MAX_GAIN_PERIOD:
        # a sampled PD with its torques held over the period: stable with margin only well below omega T = 1
        raise ValueError(f"--gain: must be > 0 and at most {MAX_GAIN_PERIOD:g} x --control-rate "
                         f"({MAX_GAIN_PERIOD * args.control_rate:g} rad/s at {args.control_rate:g} Hz), "
                         f"got {args.gain:g}")
    return ContactSettings(timestep=1.0 / args.rate, friction=args.mu)


# --- one run ------------------------------------------------------------------------------------------------
def demand_limit(args):
    """--min-load / --no-demand-limit: the loop's twin.demand.DemandLimit, or None."""
    from twin.demand import DemandLimit

    if args.no_demand_limit:
        return None
    if not 0.0 <= args.min_load < 1.0:
        raise ValueError(f"--min-load: a fraction of the static load in [0, 1), got {args.min_load:g}")
    return DemandLimit(min_load=args.min_load)


def run_one(robot, mission, make_allocate, ff_kind, settings, *, control_rate=100.0, gain=20.0, duration=None,
            progress=True, label="simulate", on_tick=None, predict=True, hold=None, limit="default") -> dict:
    """One closed-loop run and its summary (dict), with the Run under "_run". hold: s at the goal after the
    mission (None: the mission's own); limit: a twin.demand.DemandLimit, None (none) or "default"."""
    from tqdm import tqdm

    from twin.control import Gains, TaskSpaceController
    from twin.demand import DEFAULT_LIMIT
    from twin.simulation import predicted_energy, simulate

    model = feedforward_model(robot, ff_kind)
    tr = mission.trajectory
    total = tr.duration if duration is None else min(float(duration), tr.duration)
    if hold is None:  # the mission's own hold when it runs to its end (a cut mission stops where it is cut)
        hold = getattr(mission, "hold", 0.0) if total >= tr.duration else 0.0
    hold = float(hold)
    if hold < 0:
        raise ValueError(f"--hold: must be >= 0 s, got {hold:g}")
    steps = int(round((total + hold) / settings.timestep))
    bar = tqdm(total=steps, desc=label, unit="step", unit_scale=True, disable=not progress, leave=False)
    done = [0]

    def advance(k):
        bar.update(k - done[0])
        done[0] = k

    t0 = time.perf_counter()
    run = simulate(robot, tr, make_allocate(), TaskSpaceController(model, Gains(gain)), settings=settings,
                   control_period=1.0 / control_rate, duration=total, hold=hold, on_tick=on_tick, progress=advance,
                   limit=DEFAULT_LIMIT if limit == "default" else limit)
    wall = time.perf_counter() - t0
    bar.close()
    predicted = predicted_energy(model, tr, make_allocate(), step=1.0 / control_rate,
                                 duration=total) if predict else None
    out = summary(run, predicted)
    out.update(feedforward=getattr(model, "dynamics", "paper"), wall_s=wall, _run=run)
    return out


def normal_force_agreement(run) -> dict:
    """The load split the allocator used (the model's N at the acceleration allocated) against MuJoCo's normal
    forces, per control tick along the trajectory after the contacts' first CONTACT_TRANSIENT s (the start's
    step in acceleration, which MuJoCo's soft contacts take ~10 ms to carry), relative to the static load
    M g / n; the start's ticks reported beside them."""
    from twin.simulation import CONTACT_TRANSIENT

    d = run.data
    static = run.robot.total_mass * 9.81 / run.robot.n
    err = np.abs(d["model_normal_force"] - d["contact_force"][..., 2]).max(axis=1)
    t = d["time"]
    along = (t >= CONTACT_TRANSIENT - 1e-9) & (t <= run.reference_end + 1e-9)
    start = t < CONTACT_TRANSIENT - 1e-9
    worst = int(np.nanargmax(np.where(along, err, -np.inf)))
    return {"static_load_n": static, "max_error_n": float(np.nanmax(err[along])),
            "max_error_of_static": float(np.nanmax(err[along]) / static), "worst_tick_s": float(t[worst]),
            "median_error_n": float(np.nanmedian(err[along])), "ticks": int(along.sum()),
            "ticks_tipping": int(np.isnan(err).sum()),
            "start_max_error_n": float(np.nanmax(err[start])) if start.any() else None,
            "after_max_error_n": float(np.nanmax(err[t > run.reference_end + 1e-9]))
            if (t > run.reference_end + 1e-9).any() else None}


def summary(run, predicted: float | None) -> dict:
    """Tracking, energy, saturation, slip, the demand limit and the normal forces of a run (docs/twin.md)."""
    d = run.data
    pos, head = run.position_error, run.heading_error
    util = run.utilisation()
    static = run.robot.normal_force
    loaded = d["contact_force"][..., 2] > 0.05 * static  # wheels carrying at least 5 % of their static load
    sliding = (util >= 0.99) & loaded
    sat = np.asarray(d["status"]) == "saturated"
    out = {
        "duration_s": float(d["time"][-1] + run.control_period), "ticks": int(len(d["time"])),
        "physics_rate_hz": 1.0 / run.timestep, "control_rate_hz": 1.0 / run.control_period,
        "tracking": {"position_rms_mm": 1e3 * float(np.sqrt(np.mean(pos ** 2))),
                     "position_max_mm": 1e3 * float(pos.max()),
                     "heading_rms_mrad": 1e3 * float(np.sqrt(np.mean(head ** 2))),
                     "heading_max_mrad": 1e3 * float(head.max())},
        "energy": {"measured_j": run.energy, "measured_loss_j": run.energy_loss,
                   "measured_output_j": run.energy_output, "predicted_j": predicted,
                   "prediction_error": None if predicted is None else (predicted - run.energy) / run.energy},
        "saturation": {"ticks_saturated": int(sat.sum()), "fraction": float(sat.mean()),
                       "ticks_backend_failed": int((np.asarray(d["status"]) == "failed").sum()),
                       "joint_fraction_at_limit": np.mean(np.asarray(d["joint_saturation"]) != 0, axis=0).tolist()},
        "slip": {"max_slip_speed_mm_s": 1e3 * float(d["slip"].max()),
                 "max_slip_speed_loaded_mm_s": 1e3 * float(np.where(loaded, d["slip"], 0.0).max()),
                 "max_utilisation_loaded": float(np.where(loaded, util, 0.0).max()),
                 "ticks_a_loaded_wheel_slides": int(sliding.any(axis=1).sum()),
                 "min_normal_force_n": float(d["contact_force"][..., 2].min()),
                 "mu": run.mu},
        "demand": {"ticks_limited": int((d["demand_scale"] < 1.0).sum()),
                   "min_scale": float(d["demand_scale"].min())},
        "normal_forces": normal_force_agreement(run),
        "end": {"position_error_mm": 1e3 * float(pos[-1]), "heading_error_mrad": 1e3 * float(head[-1]),
                "trajectory_end_position_error_mm": 1e3 * float(pos[d["time"] <= run.reference_end + 1e-9][-1])},
        "solve_time_ms_median": float(np.median(d["solve_time_ms"])),
    }
    return out


def public(result: dict) -> dict:
    return {k: v for k, v in result.items() if not k.startswith("_")}


def print_summary(label: str, r: dict) -> None:
    t, e, s, sl = r["tracking"], r["energy"], r["saturation"], r["slip"]
    pred = "" if e["predicted_j"] is None else (f", predicted {e['predicted_j']:.4g} J "
                                                 f"({100 * e['prediction_error']:+.2f} %)")
    print(f"{label}: {r['duration_s']:.1f} s at {r['physics_rate_hz']:.0f} Hz physics / "
          f"{r['control_rate_hz']:.0f} Hz control, feed-forward {r['feedforward']}\n"
          f"  tracking: position RMS {t['position_rms_mm']:.4g} mm, max {t['position_max_mm']:.4g} mm; "
          f"heading RMS {t['heading_rms_mrad']:.4g} mrad, max {t['heading_max_mrad']:.4g} mrad\n"
          f"  energy: measured {e['measured_j']:.4g} J{pred}\n"
          f"  saturated ticks: {s['ticks_saturated']} ({100 * s['fraction']:.1f} %), backend failures "
          f"{s['ticks_backend_failed']}; slip: max "
          f"{sl['max_slip_speed_loaded_mm_s']:.3g} mm/s on a loaded wheel, friction use up to "
          f"{sl['max_utilisation_loaded']:.3f} of mu N, {sl['ticks_a_loaded_wheel_slides']} ticks with a loaded "
          f"wheel sliding; wall {r['wall_s']:.1f} s")
    dm, nf, end = r["demand"], r["normal_forces"], r["end"]
    print(f"  demand limited on {dm['ticks_limited']} ticks (smallest fraction {dm['min_scale']:.3f}); normal "
          f"forces against MuJoCo's: max {nf['max_error_n']:.3g} N ({100 * nf['max_error_of_static']:.2f} % of "
          f"the static load) along the mission after its first {1e3 * CONTACT_TRANSIENT_S:.0f} ms; position "
          f"error at the end {end['position_error_mm']:.3g} mm")


# --- the command ----------------------------------------------------------------------------------------------
def run(args) -> int:
    try:
        import twin  # noqa: F401
    except ModuleNotFoundError as e:
        print(f"pcw-allocator simulate: {e}", file=sys.stderr)
        return 2
    from .simulate_missions import mission as make_mission

    options = json.loads(args.options) if args.options else {}
    if not isinstance(options, dict):
        raise ValueError("--options must be a JSON object")
    m = make_mission(args.mission, args.speed)
    robot = plant_robot(m, args.robot)
    settings = settings_for(args)
    from .outputs import out_dir, refuse_partial

    refuse_partial(args, "--duration cuts the mission" if args.duration is not None else None)
    out = out_dir(args, "simulate")
    if args.compare:
        from .simulate_compare import compare

        return compare(args, m, robot, settings, out)
    ff = args.feedforward
    on_tick, writer = None, None
    if args.mcap:
        from .simulate_record import recorder

        writer, on_tick = recorder(args.mcap, robot, args)
    try:
        if args.stream:
            from api.client import StreamClient
            from twin.control import OverStream

            with StreamClient(args.stream, robot=robot.to_description(), criterion=args.criterion,
                              backend=args.backend, options=options or None) as client:
                result = run_one(robot, m, lambda: OverStream(client, robot.traction_model == "circle"), ff,
                                 settings, control_rate=args.control_rate, gain=args.gain, duration=args.duration,
                                 progress=not args.no_progress, on_tick=on_tick, predict=False, hold=args.hold,
                                 limit=demand_limit(args))
            result["energy"]["predicted_j"] = None
        else:
            result = run_one(robot, m, lambda: in_process(robot, args.criterion, args.backend, options), ff,
                             settings, control_rate=args.control_rate, gain=args.gain, duration=args.duration,
                             progress=not args.no_progress, on_tick=on_tick, hold=args.hold, limit=demand_limit(args))
    finally:
        if writer is not None:
            writer.close()
    result.update(mission=m.name, mission_title=m.title, robot=robot.name, backend=args.backend,
                  criterion=args.criterion, allocation="stream" if args.stream else "in process")
    print_summary(f"{m.name} ({args.backend}/{args.criterion})", result)
    from .outputs import publish, updating_docs
    from .simulate_figures import animation, loads_figure, run_figure

    paths = [run_figure(result["_run"], m.title, out / f"twin_{m.name}.png")]
    if updating_docs(args):
        paths.append(publish(paths[0], "figures", f"twin_{m.name}.png"))
    if robot.com_height > 0:  # load transfer: the normal forces against MuJoCo's
        paths.append(loads_figure(result["_run"], m.title, out / f"twin_{m.name}_loads.png"))
        if updating_docs(args):
            paths.append(publish(paths[-1], "figures", paths[-1].name))
    if not args.no_animation:
        paths.append(animation(result["_run"], m.title, out / f"twin_{m.name}"))
        if updating_docs(args):
            paths.append(publish(paths[-1], "figures", paths[-1].name))
    report = public(result)
    measured = report["energy"]["prediction_error"] is not None
    if m.name.startswith("paper") and report["feedforward"] == "rigid" and measured:
        report["targets"] = {
            "twin_tracking_rms_mm": {"value": report["tracking"]["position_rms_mm"],
                                     "target": TARGETS["twin_tracking_rms_mm"]},
            "twin_energy_prediction_error": {"value": abs(report["energy"]["prediction_error"]),
                                             "target": TARGETS["twin_energy_prediction_error"]}}
        for k, v in report["targets"].items():
            v["met"] = bool(v["value"] < v["target"])
            print(f"  target {k}: {v['value']:.4g} (< {v['target']:g}: {'met' if v['met'] else 'missed'})")
    (out / "simulate.json").write_text(json.dumps(report, indent=2))
    for p in paths:
        print(f"wrote {p}", file=sys.stderr)
    return 0
