"""The `pcw-allocator` command line. Each subcommand lives in its own module, which provides
configure(parser) and run(args) -> exit code; heavy imports stay inside run()."""

from __future__ import annotations

import argparse
import importlib
import sys

SUBCOMMANDS = {
    "serve": ("api.server", "run the HTTP service (uvicorn)"),
    "scenario": ("studies.scenario", "print the paper scenario's per-step summary"),
    "reproduce": ("studies.reproduce_cli", "reproduce the paper's Tables 2-3 and Figures 9-11"),
    "agree": ("studies.agreement", "run the solver-agreement suite and print the report"),
    "bench": ("studies.bench", "benchmarks: allocation latency, service throughput, scaling"),
    "sweep": ("studies.sweep", "design sweeps on Dask: robots x trajectories x allocators -> Parquet rows"),
    "sweep-report": ("studies.sweep_report", "a sweep's report again from its stored rows (summary, figures, "
                     "the sensitivity study's tables)"),
    "gpm-study": ("studies.gpm_study", "GPM iterations per starting point along the paper trajectory (Table 3)"),
    "traction-study": ("studies.traction_study", "box traction (Eq. 33) vs friction circles with load transfer: "
                       "energy, contact-force utilisation, slip, lift-off"),
    "fuzz-reference": ("studies.fuzz_reference_cli", "the fuzz of issue 26: every backend against the outside "
                       "reference (cvxpy + Clarabel) on the classes that broke, resumable"),
    "robot": ("studies.robot_cli", "robot descriptions: import a URDF as an inline description"),
    "simulate": ("studies.simulate", "the physics twin: the robot in MuJoCo, a task-space controller and the "
                 "allocator in closed loop (needs the [twin] extra)"),
    "spec": ("studies.spec_doc", "the field tables of docs/spec.md, from the HTTP contract's models "
             "(--update-docs rewrites them)"),
    "replay": ("studies.replay", "allocate every step of a recorded run (MCAP) and write the results as MCAP"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pcw-allocator", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Energy-optimal torque allocation for omnidirectional robots with powered caster wheels: "
                    "the HTTP service,\nthe paper's reproduction, the studies and the benchmarks.",
        epilog="Commands that write files write them into --out DIR (default: a new folder ./<command>-out, "
               "printed at the start)\nand never into the repository; --update-docs regenerates the committed "
               "docs. `pcw-allocator COMMAND --help`\nfor each command. The contract: docs/spec.md; the "
               "service: docs/api.md; the optional extras: README.md, \"Extras\".")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module, help_) in SUBCOMMANDS.items():
        p = sub.add_parser(name, help=help_, description=help_)
        p.set_defaults(_module=module)
        try:
            importlib.import_module(module).configure(p)
        except ModuleNotFoundError as exc:  # a subcommand whose optional module is absent
            if exc.name != module:
                raise
            p.set_defaults(_missing=str(exc))
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "_missing", None):
        print(f"pcw-allocator {args.command}: not available: {args._missing}", file=sys.stderr)
        return 2
    try:
        module = importlib.import_module(args._module)
        return int(module.run(args) or 0)
    except KeyboardInterrupt:
        return 130
    except ModuleNotFoundError as exc:  # an optional dependency: name its extra, no traceback
        from allocator.extras import extra_of, missing_message

        if not exc.name or extra_of(exc.name) is None:
            raise
        print(f"pcw-allocator {args.command}: error: {missing_message(exc.name.split('.')[0], args.command)}",
              file=sys.stderr)
        return 2
    except (ValueError, FileNotFoundError) as exc:
        print(f"pcw-allocator {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
