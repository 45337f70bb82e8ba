"""Drive the paper trajectory (docs/spec.md section 5) through /v1/stream, as a controller beside the robot would.

Start a server (`pcw-allocator serve`), then:

    python docs/examples/stream_paper_trajectory.py [--url http://127.0.0.1:8000] [--backend osqp]
        [--criterion energy] [--token TOKEN] [--duration SECONDS]

Each of the trajectory's 0.1 s steps (1,257 over the whole 40 pi s) is one stream step, warm-started on the
server from the one before; the script prints a summary: round-trip times, solver iterations, saturated
steps and joints, peak torques and the exact electrical energy.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from allocator import load_robot
from allocator.trajectory import PAPER_STEP, trajectory_states
from api.client import StreamClient


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--url", default="http://127.0.0.1:8000")
    p.add_argument("--backend", default="osqp")
    p.add_argument("--criterion", default="energy")
    p.add_argument("--token", default=None, help="the server's PCW_TOKEN, if it has one (sent as a header)")
    p.add_argument("--duration", type=float, default=None, help="seconds of the trajectory (default: all)")
    args = p.parse_args(argv)

    robot = load_robot("paper-4pcw")
    traj = trajectory_states(robot, duration=args.duration)
    rtt, its, torques, power, saturated, flagged = [], [], [], [], 0, np.zeros(robot.m, dtype=int)
    with StreamClient(args.url, robot="paper-4pcw", criterion=args.criterion, backend=args.backend,
                      token=args.token) as s:
        print(f"ready: {s.ready}")
        for k in range(len(traj)):
            state = {"steering": traj.steering[k], "joint_velocity": traj.joint_velocity[k]}
            t0 = time.perf_counter()
            r = s.step(state, traj.wrench[k])
            rtt.append(time.perf_counter() - t0)
            its.append(r["iterations"] if r["iterations"] is not None else 0)
            torques.append(r["torques"])
            power.append(r["power"]["total"])
            saturated += r["status"] == "saturated"
            flagged += np.abs(r["joint_saturation"])
    rtt_ms = np.array(rtt) * 1e3
    tau = np.array(torques)
    print(f"steps: {len(traj)} ({args.backend}, {args.criterion})")
    print(f"round trip: p50 {np.percentile(rtt_ms, 50):.3f} ms, p99 {np.percentile(rtt_ms, 99):.3f} ms, "
          f"max {rtt_ms.max():.3f} ms")
    print(f"iterations: first step {its[0]}, mean of the rest {np.mean(its[1:]) if len(its) > 1 else 0:.2f}")
    print(f"saturated steps: {saturated}; steps at a limit per joint: {flagged.tolist()}")
    print(f"peak torque: {tau.max():.4f} N m, lowest {tau.min():.4f} N m")
    print(f"energy (exact, sum of P dt): {np.sum(power) * PAPER_STEP:.2f} J")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
