"""`pcw-allocator replay RUN.mcap --robot R --backend B --out OUT.mcap`: allocate every step of a recorded
run through one Allocator and write the inputs and the results as MCAP (docs/mcap.md)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run", help="the recorded run (MCAP with a JSON topic of states and wanted wrenches)")
    parser.add_argument("--robot", default="paper-4pcw",
                        help="a preset name, a URDF file (*.urdf, with its side file) or an inline description "
                             "(*.json) (default: paper-4pcw)")
    parser.add_argument("--backend", default="osqp", help="backend (default osqp)")
    parser.add_argument("--criterion", default="energy", help="criterion (default energy)")
    parser.add_argument("--options", default=None, help="backend options as a JSON object, e.g. '{\"delta\": 0}'")
    parser.add_argument("--topic", default="/pcw/input", help="input topic (default /pcw/input)")
    parser.add_argument("--out", default=None, metavar="FILE.mcap|DIR",
                        help="the MCAP file to write, or a directory for RUN-BACKEND.mcap (default: a new folder "
                             "./replay-out under the current directory)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def robot_ref(ref: str):
    """What --robot names: a preset, a URDF path, or a JSON file holding an inline description."""
    if ref.lower().endswith(".json"):
        try:
            return json.loads(Path(ref).read_text())
        except OSError as e:
            raise FileNotFoundError(f"--robot {ref}: {e}") from None
    return ref


def run(args) -> int:
    from allocator import Allocator, load_robot

    from .mcap_io import RunWriter, allocate_run, read_inputs

    options = json.loads(args.options) if args.options else {}
    if not isinstance(options, dict):
        raise ValueError("--options must be a JSON object")
    robot = load_robot(robot_ref(args.robot))
    alloc = Allocator(robot, args.criterion, args.backend, **options)
    inputs = read_inputs(args.run, args.topic)
    if not (args.out or "").endswith(".mcap"):
        from studies import outputs

        name = f"{Path(args.run).stem}-{args.backend.replace(':', '_')}.mcap"
        args.out = str(outputs.out_dir(args, "replay") / name)
    if Path(args.out).resolve() == Path(args.run).resolve():
        raise ValueError("--out must not be the input file")
    meta = {"robot": robot.name, "backend": args.backend, "criterion": args.criterion,
            "options": json.dumps(options), "joint_names": json.dumps(list(robot.joint_labels())),
            "source": str(args.run)}
    with RunWriter(args.out, meta) as writer:
        failures = allocate_run(inputs, alloc, writer, progress=not args.no_progress)
    print(f"{args.out}: {len(inputs)} steps of {robot.name} with {args.backend}/{args.criterion}, "
          f"{writer.counts.get('/pcw/saturation', 0)} results, "
          f"{failures} backend failures", file=sys.stderr)
    return 0 if failures == 0 else 1
