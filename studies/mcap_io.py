"""Recorded runs as MCAP (docs/mcap.md): reading the states and wanted wrenches of a run, writing them and
the allocation results back, as JSON messages with JSON Schema schemas (what Foxglove, and any MCAP reader,
open without plugins). Uses the `mcap` library.

Input topic (`/pcw/input`, schema `pcw_allocator.Input`), one message per control step:

    {"time": 0.1, "steering": [n], "joint_velocity": [2n] | "twist": [3], "wrench": [fx, fy, mz]}

(`time` optional, default the log time; with both joint_velocity and twist, the joint velocities are used.)

Output topics, one message per step each (log time = the input message's):

| topic | schema | fields |
|---|---|---|
| /pcw/torques | pcw_allocator.Torques | time, torques [2n], by_joint {name: torque} |
| /pcw/saturation | pcw_allocator.Saturation | time, status, saturated, joint_saturation [2n] (-1/0/+1), lower, upper |
| /pcw/unallocated_wrench | pcw_allocator.Wrench | time, fx, fy, mz (zero unless saturated) |
| /pcw/power | pcw_allocator.Power | time, output, loss, total (W; steps with joint velocities) |
| /pcw/solve | pcw_allocator.Solve | time, solve_time_ms, iterations, objective, wrench_residual, converged |
| /pcw/errors | pcw_allocator.Error | time, index, error (a step the backend failed; the replay goes on) |
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from pathlib import Path

import numpy as np

INPUT_TOPIC = "/pcw/input"
SATURATION_TOL = 1e-9  # docs/spec.md section 8: at a limit within 1e-9 (1 + |limit|)

_NUM = {"type": "number"}
_INT = {"type": "integer"}
_TIME = {"type": "number", "description": "time of the step (s)"}


def _array(desc: str, items=None, n: int | None = None) -> dict:
    d = {"type": "array", "items": items or _NUM, "description": desc}
    if n is not None:
        d.update(minItems=n, maxItems=n)
    return d


def _object(title: str, props: dict, required: Iterable[str]) -> dict:
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title, "type": "object",
            "properties": props, "required": list(required)}


SCHEMAS: dict[str, tuple[str, dict]] = {  # topic -> (schema name, JSON Schema)
    INPUT_TOPIC: ("pcw_allocator.Input", _object("pcw_allocator.Input", {
        "time": _TIME,
        "steering": _array("steering angles phi_i (rad), docs/spec.md section 1"),
        "joint_velocity": _array("joint velocities qdot (rad/s), order rho_1, phi_1, ..., rho_n, phi_n"),
        "twist": _array("platform twist (vx, vy, omega), platform frame", n=3),
        "wrench": _array("wanted wrench (fx, fy, mz) at the reference point (N, N, N m)", n=3),
    }, ("steering", "wrench"))),
    "/pcw/pose": ("pcw_allocator.Pose", _object("pcw_allocator.Pose", {
        "time": _TIME, "x": _NUM, "y": _NUM, "theta": _NUM}, ("time", "x", "y", "theta"))),
    "/pcw/torques": ("pcw_allocator.Torques", _object("pcw_allocator.Torques", {
        "time": _TIME, "torques": _array("joint torques (N m), joint order"),
        "by_joint": {"type": "object", "additionalProperties": _NUM, "description": "torques by joint name"},
    }, ("time", "torques", "by_joint"))),
    "/pcw/saturation": ("pcw_allocator.Saturation", _object("pcw_allocator.Saturation", {
        "time": _TIME, "status": {"type": "string", "enum": ["optimal", "saturated"]},
        "saturated": {"type": "boolean"},
        "joint_saturation": _array("-1 at the lower limit, +1 at the upper, 0 inside",
                                   items={"type": "integer", "enum": [-1, 0, 1]}),
        "lower": _array("lower torque limits (N m)"), "upper": _array("upper torque limits (N m)"),
    }, ("time", "status", "saturated", "joint_saturation", "lower", "upper"))),
    "/pcw/unallocated_wrench": ("pcw_allocator.Wrench", _object("pcw_allocator.Wrench", {
        "time": _TIME, "fx": _NUM, "fy": _NUM, "mz": _NUM}, ("time", "fx", "fy", "mz"))),
    "/pcw/power": ("pcw_allocator.Power", _object("pcw_allocator.Power", {
        "time": _TIME, "output": _NUM, "loss": _NUM, "total": _NUM}, ("time", "output", "loss", "total"))),
    "/pcw/solve": ("pcw_allocator.Solve", _object("pcw_allocator.Solve", {
        "time": _TIME, "solve_time_ms": _NUM, "iterations": {"type": ["integer", "null"]},
        "objective": {"type": ["number", "null"]}, "wrench_residual": _NUM, "converged": {"type": "boolean"},
    }, ("time", "solve_time_ms", "wrench_residual", "converged"))),
    "/pcw/errors": ("pcw_allocator.Error", _object("pcw_allocator.Error", {
        "time": _TIME, "index": _INT, "error": {"type": "string"}}, ("time", "index", "error"))),
}


def joint_saturation(torques, lower, upper) -> list[int]:
    """-1 where a torque is at its lower limit, +1 at its upper, 0 inside, within 1e-9 (1 + |limit|)
    (docs/spec.md section 8). A joint with lower == upper (a motor stuck) counts by the sign of its torque."""
    t, lo, up = (np.asarray(a, dtype=float) for a in (torques, lower, upper))
    at_lo = t <= lo + SATURATION_TOL * (1 + np.abs(lo))
    at_up = t >= up - SATURATION_TOL * (1 + np.abs(up))
    out = np.where(at_up, 1, 0) - np.where(at_lo, 1, 0)
    both = at_lo & at_up
    out[both] = np.sign(t[both]).astype(int)
    return [int(v) for v in out]


def _finite(x):
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


# --- reading ---------------------------------------------------------------------------------------------
def read_inputs(path: str | Path, topic: str = INPUT_TOPIC) -> list[tuple[int, dict]]:
    """(log time in ns, message) of every message on the input topic, in log-time order."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    out = []
    with path.open("rb") as f:
        try:
            reader = make_reader(f)
            for _schema, channel, message in reader.iter_messages(topics=[topic]):
                if channel.message_encoding != "json":
                    raise ValueError(f"{path}: topic {topic} has message encoding {channel.message_encoding!r}; "
                                     f"expected 'json' (docs/mcap.md)")
                k = len(out)
                try:
                    msg = json.loads(message.data)
                except ValueError as e:
                    raise ValueError(f"{path}: {topic} message {k} is not JSON: {e}") from None
                if not isinstance(msg, dict) or "steering" not in msg or "wrench" not in msg:
                    raise ValueError(f"{path}: {topic} message {k} needs 'steering' and 'wrench' (docs/mcap.md)")
                out.append((int(message.log_time), msg))
        except McapError as e:
            raise ValueError(f"{path}: not a readable MCAP file: {e}") from None
    if not out:
        raise ValueError(f"{path}: no messages on topic {topic!r}")
    return out


def read_topic(path: str | Path, topic: str) -> list[dict]:
    """Every JSON message of a topic (tests, docs)."""
    from mcap.reader import make_reader

    with Path(path).open("rb") as f:
        return [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=[topic])]


# --- writing ---------------------------------------------------------------------------------------------
class RunWriter:
    """An MCAP file of JSON messages with JSON Schema schemas; channels registered on first use."""

    def __init__(self, path: str | Path, metadata: dict | None = None):
        from mcap.writer import Writer

        import allocator

        self.path = Path(path)
        self._file = self.path.open("wb")
        self._writer = Writer(self._file)
        self._writer.start(profile="", library=f"pcw-allocator {allocator.__version__}")
        self._channels: dict[str, int] = {}
        self._sequence = 0
        self.counts: dict[str, int] = {}
        if metadata:
            self._writer.add_metadata("pcw-allocator", {k: str(v) for k, v in metadata.items()})

    def _channel(self, topic: str) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            name, schema = SCHEMAS[topic]
            sid = self._writer.register_schema(name=name, encoding="jsonschema", data=json.dumps(schema).encode())
            cid = self._writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            self._channels[topic] = cid
        return cid

    def write(self, topic: str, log_time: int, message: dict) -> None:
        self._sequence += 1
        self._writer.add_message(self._channel(topic), log_time=log_time, publish_time=log_time,
                                 sequence=self._sequence, data=json.dumps(message, allow_nan=False).encode())
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def result(self, log_time: int, t: float, robot, result) -> None:
        """The channels of one allocation result."""
        torques = [float(v) for v in result.torques]
        self.write("/pcw/torques", log_time, {"time": t, "torques": torques, "by_joint": robot.by_joint_name(torques)})
        saturated = result.status == "saturated"
        self.write("/pcw/saturation", log_time, {
            "time": t, "status": result.status, "saturated": saturated,
            "joint_saturation": joint_saturation(result.torques, result.lower, result.upper),
            "lower": [float(v) for v in result.lower], "upper": [float(v) for v in result.upper]})
        u = result.unallocated_wrench if saturated and result.unallocated_wrench is not None else np.zeros(3)
        self.write("/pcw/unallocated_wrench", log_time, {"time": t, "fx": float(u[0]), "fy": float(u[1]),
                                                         "mz": float(u[2])})
        if result.power is not None:
            p = result.power
            self.write("/pcw/power", log_time, {"time": t, "output": float(p.output), "loss": float(p.loss),
                                                "total": float(p.total)})
        self.write("/pcw/solve", log_time, {
            "time": t, "solve_time_ms": float(result.solve_time_ms),
            "iterations": None if result.iterations is None else int(result.iterations),
            "objective": _finite(result.objective), "wrench_residual": float(result.wrench_residual),
            "converged": bool(result.converged)})

    def close(self) -> None:
        try:
            self._writer.finish()
        finally:
            self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        self.close()
        if exc_type is not None:  # no half-written file is left behind
            self.path.unlink(missing_ok=True)


def input_message(t: float, steering, wrench, joint_velocity=None, twist=None) -> dict:
    msg = {"time": float(t), "steering": [float(v) for v in steering], "wrench": [float(v) for v in wrench]}
    if joint_velocity is not None:
        msg["joint_velocity"] = [float(v) for v in joint_velocity]
    if twist is not None:
        msg["twist"] = [float(v) for v in twist]
    return msg


def allocate_run(inputs: list[tuple[int, dict]], alloc, writer: RunWriter, *, progress: bool = True,
                 desc: str = "allocating") -> int:
    """Step `alloc` through every input, writing the input and the results, with a progress bar on stderr.
    Returns the number of steps the backend failed (each written to /pcw/errors)."""
    from tqdm import tqdm

    from allocator import AllocationInputError, BackendFailure

    robot, failures = alloc.robot, 0
    for k, (log_time, msg) in enumerate(tqdm(inputs, desc=desc, unit="step", disable=not progress)):
        t = float(msg.get("time", log_time / 1e9))
        writer.write(INPUT_TOPIC, log_time, msg)
        try:
            qd = msg.get("joint_velocity")  # when a message has both, the joint velocities are used
            result = alloc.step(msg["steering"], msg["wrench"], qd, twist=msg.get("twist") if qd is None else None)
        except AllocationInputError as e:
            raise ValueError(f"{INPUT_TOPIC} message {k} (t = {t:g} s): {e}") from None
        except BackendFailure as e:
            writer.write("/pcw/errors", log_time, {"time": t, "index": k, "error": str(e)})
            failures += 1
            continue
        writer.result(log_time, t, robot, result)
    return failures
