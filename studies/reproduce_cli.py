"""`pcw-allocator reproduce`: the paper scenario (studies.reproduce) and, on request, the sensitivity study
(studies.sensitivity), which builds on it; kept apart so that neither study module imports the other's
caller."""

from __future__ import annotations

import argparse
import os

from studies import outputs
from studies.reproduce import FIGURES, ROBOT_OPTIONS, format_table, make_robot, run_scenario, write_outputs


def configure(parser: argparse.ArgumentParser) -> None:
    outputs.add_arguments(parser, "reproduce", "docs/results/reproduction_k<speed>.json and the "
                          "reproduction_fig*_k<speed>.png in docs/figures/ (with --sensitivity-only: "
                          "docs/results/sensitivity_inprocess.json)")
    parser.add_argument("--robot", default="paper-4pcw", help="preset name (default: paper-4pcw)")
    parser.add_argument("--speed", type=float, default=1.0, help="trajectory speed factor k (default 1, the paper's)")
    parser.add_argument("--quick", action="store_true", help="shortened run (first 20 s of the trajectory)")
    parser.add_argument("--duration", type=float, default=None, help="cut the trajectory to this many seconds")
    parser.add_argument("--delta", type=float, default=0.01,
                        help="smoothing width for the GPM criteria (N m, default 0.01); energies are exact")
    parser.add_argument("--zone-weight", type=float, default=None, help="w of energy_zone (default: the library's)")
    parser.add_argument("--tolerance", type=float, default=None, help="GPM stopping tolerance (default: the library's)")
    parser.add_argument("--max-iterations", type=int, default=None, help="GPM iteration cap (default: the library's)")
    parser.add_argument("--zone-backend", default="gpm", choices=("gpm", "newton"), help="backend for energy_zone")
    parser.add_argument("--exact-backend", default="clarabel",
                        help="convex backend for the exact energy (default clarabel; osqp)")
    parser.add_argument("--no-iterations", action="store_true",
                        help="skip the Table 3 runs from all-ones and pseudo-inverse starts")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    for key, help_ in ROBOT_OPTIONS.items():
        parser.add_argument("--" + key.replace("_", "-"), type=float, default=None, help=help_)
    g = parser.add_argument_group("sensitivity study (studies.sensitivity)")
    g.add_argument("--sensitivity", action="store_true",
                   help="also run the sensitivity study and the one-row calibration into OUT/sensitivity/")
    g.add_argument("--sensitivity-only", action="store_true", help="run only the sensitivity study")
    g.add_argument("--sweep", action="append", default=None,
                   help="parameter(s) to sweep (repeatable; default all): " + "speed, delta, rolling_inertia, "
                        "steering_inertia, platform_inertia, rolling_coulomb, rolling_viscous, steering_coulomb")


def run(args) -> int:
    overrides = {k: getattr(args, k, None) for k in ROBOT_OPTIONS}
    duration = args.duration if args.duration is not None else (20.0 if args.quick else None)
    progress = not args.no_progress
    if args.speed <= 0:
        raise ValueError("--speed must be > 0")
    outputs.refuse_partial(args, ("--quick" if args.quick else None) or
                           (f"--duration {args.duration:g}" if args.duration is not None else None) or
                           (", ".join(f"--{k.replace('_', '-')}" for k, v in overrides.items() if v is not None)
                            or None))
    robot = make_robot(args.robot, **overrides)
    out = outputs.out_dir(args, "reproduce")
    if not args.sensitivity_only:
        run_ = run_scenario(robot, args.speed, duration, delta=args.delta, zone_weight=args.zone_weight,
                            tolerance=args.tolerance, max_iterations=args.max_iterations,
                            zone_backend=args.zone_backend, exact_backend=args.exact_backend,
                            iterations=not args.no_iterations, progress=progress)
        res = write_outputs(run_, str(out))
        print(format_table(res))
        print(f"wrote {', '.join(FIGURES)}, results.json, series.npz into {out}")
        if outputs.updating_docs(args):
            publish_run(out, args.speed)
    if args.sensitivity or args.sensitivity_only:
        from studies import sensitivity

        sensitivity.run_study(os.path.join(out, "sensitivity"), base=args.robot,
                              overrides={**overrides, "speed": args.speed},
                              duration=duration, sweeps=args.sweep, delta=args.delta,
                              exact_backend=args.exact_backend, progress=progress, quick=args.quick)
        if outputs.updating_docs(args):
            outputs.publish(out / "sensitivity" / "sensitivity.json", "results", "sensitivity_inprocess.json")
    return 0


# the run's files -> their names in docs/ (k: the speed factor)
PUBLISHED = {"results.json": ("results", "reproduction_k{k}.json"),
             "fig9_path.png": ("figures", "reproduction_fig9_path.png"),
             "fig10_peak_torque.png": ("figures", "reproduction_fig10_k{k}.png"),
             "fig11_power.png": ("figures", "reproduction_fig11_k{k}.png")}


def publish_run(out, speed: float) -> None:
    """--update-docs: the run's results and figures under their docs/ names."""
    k = f"{speed:g}"
    for name, (folder, target) in PUBLISHED.items():
        if name == "fig9_path.png" and speed != 1:
            continue  # the path is the same at every speed: docs keep the k = 1 one
        outputs.publish(out / name, folder, target.format(k=k))
