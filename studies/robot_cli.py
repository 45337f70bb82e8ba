"""`pcw-allocator robot import ROBOT.urdf`: print a URDF's inline robot description (docs/spec.md section 6, with
`joint_names`) as JSON, ready for a request's `robot` field or `load_robot(dict)` (docs/urdf.md)."""

from __future__ import annotations

import argparse
import json
import sys


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="robot_command", required=True, metavar="ACTION")
    p = sub.add_parser("import", help="read a URDF (and its side file) and print the inline description",
                       description="Read a URDF with its side file (ROBOT.urdf.toml or ROBOT.urdf.json next to "
                                   "it, or --side) and print the inline robot description as JSON.")
    p.add_argument("urdf", help="the URDF file")
    p.add_argument("--side", help="side file (TOML or JSON) with motor, energy, ... (default: next to the URDF)")
    p.add_argument("--full", action="store_true",
                   help="every parameter, defaults filled in (default: what the files give)")


def run(args) -> int:
    from allocator.robot import build_robot
    from allocator.urdf import read_side, urdf_description

    options = read_side(args.side) if args.side else None
    desc = urdf_description(args.urdf, options)
    robot = build_robot(desc)  # validated: what is printed loads
    out = robot.to_description() if args.full else desc
    if out.get("limits") is None:
        out.pop("limits", None)
    json.dump(out, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0
