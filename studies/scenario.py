"""`pcw-allocator scenario`: the paper scenario's states and per-step summary (docs/spec.md section 5)."""

from __future__ import annotations

import argparse
import sys

import numpy as np


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--robot", default="paper-4pcw", help="preset name (default: paper-4pcw)")
    parser.add_argument("--speed", type=float, default=1.0, help="trajectory speed factor k (default 1)")
    parser.add_argument("--every", type=int, default=50, help="print every Nth step (default 50)")
    parser.add_argument("--mcap", metavar="FILE", nargs="?", const="",
                        help="also write the scenario as MCAP (docs/mcap.md): the input topic /pcw/input (states "
                        "and wanted wrenches) and /pcw/pose, ready for `pcw-allocator replay`; into FILE, or "
                        "without one OUT/paper.mcap")
    from studies import outputs

    outputs.add_arguments(parser, "scenario", note="with a bare --mcap")
    parser.add_argument("--backend", help="with --mcap: also allocate every step with this backend and write the "
                        "results (the channels of `replay`)")
    parser.add_argument("--criterion", default="energy", help="with --mcap --backend: criterion (default energy)")


def run(args) -> int:
    from allocator.energy import trajectory_energy
    from allocator.robot import load_robot
    from allocator.schemes import scheme1
    from allocator.trajectory import PaperTrajectory, trajectory_states

    if args.speed <= 0:
        raise ValueError("--speed must be > 0")
    robot = load_robot(args.robot)
    states = trajectory_states(robot, PaperTrajectory(args.speed))
    out = sys.stdout
    out.write(f"# {robot.name}: {len(states)} steps of 0.1 s, speed factor {args.speed}\n")
    out.write(f"{'t [s]':>7} {'x':>7} {'y':>7} {'theta':>7} {'vx':>7} {'vy':>7} {'omega':>7} "
              f"{'fx [N]':>8} {'fy [N]':>8} {'mz [Nm]':>8} {'max|tau1|':>9}\n")
    taus = []
    for k in range(len(states)):
        tau = scheme1(robot.constraint_matrix(states.steering[k]), states.wrench[k])
        taus.append(tau)
        if k % max(args.every, 1) == 0 or k == len(states) - 1:
            p, tw, F = states.pose[k], states.twist[k], states.wrench[k]
            out.write(f"{states.time[k]:7.1f} {p[0]:7.3f} {p[1]:7.3f} {p[2]:7.3f} {tw[0]:7.3f} {tw[1]:7.3f} "
                      f"{tw[2]:7.3f} {F[0]:8.3f} {F[1]:8.3f} {F[2]:8.3f} {np.max(np.abs(tau)):9.4f}\n")
    e = trajectory_energy(states.time, np.array(taus), states.joint_velocity, robot.kappa_a, robot.kappa_b)
    out.write(f"# Scheme 1 energy: output {e.output:.2f} J, loss {e.loss:.2f} J, total {e.total:.2f} J\n")
    if args.mcap is not None:
        if not args.mcap:
            from studies import outputs

            args.mcap = str(outputs.out_dir(args, "scenario") / "paper.mcap")
        write_mcap(args.mcap, robot, states, args)
    return 0


def write_mcap(path, robot, states, args) -> None:
    """The scenario's states and wanted wrenches on /pcw/input (and poses on /pcw/pose); with --backend, the
    allocation of every step too, through one Allocator."""
    from .mcap_io import RunWriter, allocate_run, input_message

    inputs = []
    for k in range(len(states)):
        t = float(states.time[k])
        inputs.append((int(round(t * 1e9)), input_message(t, states.steering[k], states.wrench[k],
                                                          joint_velocity=states.joint_velocity[k],
                                                          twist=states.twist[k])))
    meta = {"robot": robot.name, "scenario": "paper (docs/spec.md section 5)", "speed": args.speed}
    if args.backend:
        meta.update(backend=args.backend, criterion=args.criterion)
    with RunWriter(path, meta) as w:
        for (log_time, _), pose in zip(inputs, states.pose):
            w.write("/pcw/pose", log_time, {"time": log_time / 1e9, "x": float(pose[0]), "y": float(pose[1]),
                                            "theta": float(pose[2])})
        if args.backend:
            from allocator import Allocator

            allocate_run(inputs, Allocator(robot, args.criterion, args.backend), w, desc="scenario")
        else:
            for log_time, msg in inputs:
                w.write("/pcw/input", log_time, msg)
    sys.stderr.write(f"# wrote {path}: {len(inputs)} steps on /pcw/input\n")
