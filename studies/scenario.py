"""`pcw-allocator scenario`: the paper scenario's states and per-step summary (SPEC section 5)."""

from __future__ import annotations

import argparse
import sys

import numpy as np


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--robot", default="paper-4pcw", help="preset name (default: paper-4pcw)")
    parser.add_argument("--speed", type=float, default=1.0, help="trajectory speed factor k (default 1)")
    parser.add_argument("--every", type=int, default=50, help="print every Nth step (default 50)")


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
    return 0
