"""The solver-agreement suite (`pcw-allocator agree`): every backend against every other on a fixed corpus.

Corpus (fixed seeds, see `corpus()`): the paper robot along the paper trajectory (every 10th step as
computed, and every 20th step with the wrench scaled up 50x and 150x, towards and beyond the limits), and
random robots with n = 2..8 PCWs at random positions, radii, offsets and steering angles, traction or random
asymmetric explicit limits, joint velocities of mixed signs (C times a random twist, plus independent noise),
and wrenches along random directions at fractions of the largest feasible wrench in that direction (an LP):
1e-4, 1e-2, 0.3, 0.7, 0.95 (near the limits), 0.999 and beyond (1.05, 2).

Runner: for every strictly convex criterion (energy and energy_zone at the default delta and at delta = 0,
min_norm, feasible_zone) and every installed backend that solves it, each case goes through the shared
interface (build_problem + solve_with, the body of allocate(); backend instances are shared across robots of
the same size, their caches being keyed by structure). Checks, for every pair of backends on every case:

- both optimal: max |tau_a - tau_b| <= 1e-4 N m and |H_a - H_b| <= 1e-6 max(1, |H|);
- both saturated: the unallocated wrenches agree to 1e-6 (1 + |F|) (the saturated tau is not unique);
- a status mismatch (one optimal, the other saturated or failed) is a failure;
and for every result: C^T tau = F to 1e-6 (1 + |F|) when optimal, l <= tau <= u always.

The torques are unique wherever the criterion is strictly convex on the feasible set: energy is (kappa_b > 0,
also at delta = 0), min_norm (weights > 0) and the barriers (1/g strictly convex) are; only saturated
results are not, hence the unallocated wrench there.

`gpm` runs as the paper's plain method (options.preconditioner = "none") and again as `gpm-scaled` (the scaled
gradient projection, preconditioner "diagonal"): VARIANTS.

`paper` (non-convex) is run on the local backends (gpm, gpm-scaled, newton) that exist here, from the same start
(options.start = "pseudo_inverse"); their deviation is reported, and counted against the tolerance only as
information (local methods may legitimately reach different local minima).
"""

from __future__ import annotations

import argparse
import sys

from studies import outputs

from .agreement_circle import (  # noqa: F401 - the suite's names, one import for the CLI and the tests
    CIRCLE_CONFIGS,
    CONTACT_TOL,
    CircleReport,
    PolygonStats,
    circle_backends,
    format_circle_report,
    run_circle_suite,
)
from .agreement_corpus import (  # noqa: F401
    CIRCLE_FRACTIONS,
    FRACTIONS,
    Case,
    circle_corpus,
    circle_description,
    corpus,
    failed_motor_cases,
    max_wrench_scale,
    random_robot_description,
    transmission_cases,
    transmission_corpus,
)
from .agreement_report import CIRCLE_BEGIN, CIRCLE_END, format_report, write_into_docs
from .agreement_suite import (  # noqa: F401
    CONFIGS,
    LOCAL,
    OBJECTIVE_TOL,
    PAPER_CONFIG,
    TORQUE_TOL,
    VARIANTS,
    WRENCH_TOL,
    Outcome,
    PairStats,
    Report,
    available_backends,
    config_label,
    contact_excess,
    run_case,
    run_suite,
)


def run(args_or_none=None, *, cases=None, configs=CONFIGS, backends=None, include_paper=True, log=None) -> Report:
    """Run the suite. With an argparse namespace (the CLI) prints and writes the report; returns the Report
    when called as a function (cases/configs/backends select a subset)."""
    if isinstance(args_or_none, argparse.Namespace):
        return _cli(args_or_none)
    return run_suite(cases=cases, configs=configs, backends=backends, include_paper=include_paper, log=log)


# --- CLI ---------------------------------------------------------------------------------------------
def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--subset", type=int, default=1, help="use every Nth corpus case (default 1: all)")
    parser.add_argument("--backends", default=None, help="comma-separated backend names (default: all installed)")
    parser.add_argument("--no-paper", action="store_true", help="skip the local-backend comparison on 'paper'")
    parser.add_argument("--brief", action="store_true", help="only pairs with deviations >= 1e-6 or failures")
    g = parser.add_mutually_exclusive_group()
    g.add_argument("--no-circle", action="store_true", help="skip the friction-circle corpus")
    g.add_argument("--circle-only", action="store_true", help="only the friction-circle corpus")
    outputs.add_arguments(parser, "agree", "the agreement blocks of docs/solvers.md (full corpus, all backends)")


def _cli(args) -> int:
    backends = None if not args.backends else [b.strip() for b in args.backends.split(",")]
    outputs.refuse_partial(args, (f"--subset {args.subset}" if args.subset > 1 else None)
                           or ("--backends" if backends else None) or ("--no-paper" if args.no_paper else None))
    out = outputs.out_dir(args, "agree")
    docs = str(outputs.docs_path("solvers.md")) if outputs.updating_docs(args) else None
    log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    ok = True
    if not args.circle_only:
        cases = corpus()[:: max(args.subset, 1)]
        rep = run_suite(cases=cases, backends=backends, include_paper=not args.no_paper, log=log)
        text = format_report(rep, full=not args.brief)
        print(text)
        ok = rep.ok
        (out / "agreement.md").write_text(text + "\n")
        if docs and write_into_docs(text, docs):
            print(f"(report written into {docs})", file=sys.stderr)
    if not args.circle_only:  # the transmission corpus (issue 30): the same suite, its own report
        trep = run_suite(cases=transmission_corpus()[:: max(args.subset, 1)], backends=backends,
                         include_paper=not args.no_paper, log=log)
        text = "Transmission corpus (coupled-4pcw, differential-4pcw):\n\n" + format_report(trep, full=not args.brief)
        print(text)
        ok = ok and trep.ok
        (out / "transmission_agreement.md").write_text(text + "\n")
    if not args.no_circle:
        crep = run_circle_suite(cases=circle_corpus()[:: max(args.subset, 1)], backends=backends, log=log)
        text = format_circle_report(crep)
        print(text)
        ok = ok and crep.ok
        (out / "circle_agreement.md").write_text(text + "\n")
        if docs and write_into_docs(text, docs, CIRCLE_BEGIN, CIRCLE_END):
            print(f"(circle report written into {docs})", file=sys.stderr)
    return 0 if ok else 1
