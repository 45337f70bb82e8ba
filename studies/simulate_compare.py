"""`pcw-allocator simulate --compare`: the side-by-side study of docs/twin.md.

On one mission, in one process, one after the other: the chosen allocator with `paper` and with `rigid`
feed-forward, then Scheme 1, Scheme 2, the paper's GPM (criterion `paper`, plain steepest descent) and the
exact energy optimum (clarabel, delta = 0), all with the robot's own dynamics as the feed-forward. The
energy each spends is measured in MuJoCo with feedback; the paper's claim (-9.3 % against the schemes) is
read off as the optimum's and the GPM's saving against Scheme 1 and Scheme 2.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def compare(args, mission, robot, settings, out: Path) -> int:
    from .simulate import ALLOCATORS, demand_limit, in_process, print_summary, public, run_one

    options = json.loads(args.options) if args.options else {}
    rows: dict[str, dict] = {}
    runs = []
    for ff in ("paper", "rigid"):
        if ff == "rigid" and getattr(robot, "dynamics", "paper") != "rigid":
            try:
                from .simulate import feedforward_model

                feedforward_model(robot, "rigid")
            except ValueError as e:
                print(f"compare: no rigid feed-forward: {e}", file=sys.stderr)
                continue
        name = f"{args.backend}_{args.criterion}_ff_{ff}"
        r = run_one(robot, mission, lambda: in_process(robot, args.criterion, args.backend, options), ff, settings,
                    control_rate=args.control_rate, gain=args.gain, duration=args.duration,
                    progress=not args.no_progress, label=name, hold=args.hold, limit=demand_limit(args))
        print_summary(name, r)
        rows[name] = {"label": f"{args.backend}/{args.criterion}, {ff} feed-forward", **public(r)}
        runs.append((name, r["_run"]))
    ff_own = getattr(robot, "dynamics", "paper")
    for name, (label, criterion, backend, opts) in ALLOCATORS.items():
        r = run_one(robot, mission, lambda: in_process(robot, criterion, backend, opts), ff_own,  # noqa: B023
                    settings, control_rate=args.control_rate, gain=args.gain, duration=args.duration,
                    progress=not args.no_progress, label=name, hold=args.hold, limit=demand_limit(args))
        print_summary(name, r)
        rows[name] = {"label": f"{label}, {ff_own} feed-forward", **public(r)}
        runs.append((name, r["_run"]))
    claims = savings(rows)
    report = {"mission": mission.name, "mission_title": mission.title, "robot": robot.name, "runs": rows,
              "savings": claims}
    for k, v in claims.items():
        pred = "n/a" if v["predicted"] is None else f"{100 * v['predicted']:+.2f} %"
        print(f"  {k}: measured in MuJoCo {100 * v['measured']:+.2f} %, predicted by the model {pred}")
    (out / "compare.json").write_text(json.dumps(report, indent=2))
    from .simulate_figures import compare_figure

    path = compare_figure(rows, mission.title, out / f"twin_compare_{mission.name}.png")
    from .outputs import publish, updating_docs

    if updating_docs(args):
        publish(path, "figures", f"twin_compare_{mission.name}.png")
        publish(out / "compare.json", "results", f"twin_compare_{mission.name}.json")
    print(f"wrote {out / 'compare.json'}, {path}", file=sys.stderr)
    return 0


def savings(rows: dict) -> dict:
    """Each optimised allocator's energy against each scheme's, measured in MuJoCo and predicted by the model:
    (E_opt - E_scheme) / E_scheme (the paper's -9.3 % is this for its Table 2 totals)."""
    out = {}
    for opt in ("energy_optimum", "paper_gpm"):
        for base in ("scheme1", "scheme2"):
            if opt not in rows or base not in rows:
                continue
            a, b = rows[opt]["energy"], rows[base]["energy"]
            pred = None
            if a["predicted_j"] is not None and b["predicted_j"] is not None:
                pred = (a["predicted_j"] - b["predicted_j"]) / b["predicted_j"]
            out[f"{opt}_vs_{base}"] = {"measured": (a["measured_j"] - b["measured_j"]) / b["measured_j"],
                                       "predicted": pred}
    return out
