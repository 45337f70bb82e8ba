"""A twin run recorded as MCAP (docs/mcap.md): every control tick's input (steering, joint velocities, the
controller's wrench) on /pcw/input, so that `pcw-allocator replay` can allocate it again, the pose on
/pcw/pose and, in process, the allocation's channels (/pcw/torques, /pcw/saturation, ...)."""

from __future__ import annotations

import json


def recorder(path, robot, args):
    """(writer, on_tick) for twin.simulation.simulate: on_tick writes one control tick."""
    from .mcap_io import INPUT_TOPIC, RunWriter, input_message

    writer = RunWriter(path, {"robot": robot.name, "backend": args.backend, "criterion": args.criterion,
                              "mission": args.mission, "source": "pcw-allocator simulate",
                              "joint_names": json.dumps(list(robot.joint_labels()))})
    state = {"k": 0}

    def on_tick(t, allocation, inputs):
        log_time = int(round(t * 1e9))
        steering, wrench, qd, pose = inputs
        writer.write(INPUT_TOPIC, log_time, input_message(t, steering, wrench, joint_velocity=qd))
        writer.write("/pcw/pose", log_time, {"time": t, "x": float(pose[0]), "y": float(pose[1]),
                                             "theta": float(pose[2])})
        raw = allocation.raw
        if raw is not None and hasattr(raw, "torques"):
            writer.result(log_time, t, robot, raw)
        else:
            torques = [float(v) for v in allocation.torques]
            writer.write("/pcw/torques", log_time, {"time": t, "torques": torques,
                                                    "by_joint": robot.by_joint_name(torques)})
        state["k"] += 1

    return writer, on_tick
