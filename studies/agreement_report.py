"""The agreement suite's report (studies/agreement.py): markdown tables, the verdict, the docs block."""

from __future__ import annotations

import math

from .agreement_suite import LOCAL, OBJECTIVE_TOL, TORQUE_TOL, WRENCH_TOL, Report


def format_report(rep: Report, full: bool = True) -> str:
    lines = [f"Solver agreement: {rep.n_cases} cases, {rep.seconds:.0f} s; tolerances |dtau| <= {TORQUE_TOL:g} N m, "
             f"|dH| <= {OBJECTIVE_TOL:g} max(1,|H|), unallocated wrench <= {WRENCH_TOL:g} (1+|F|).", ""]
    lines.append("Per backend (status counts, limit and wrench violations, per-call time in the suite; against the "
                 "outside reference, studies/reference.py: cases compared, converged optimal answers above its "
                 "optimum beyond 1e-6 |H| + 1e-9 + its resolution, the largest (H - H_ref) / max(1, |H_ref|)):")
    lines.append("")
    lines.append("| criterion | backend | optimal | saturated | errors | violations | median ms | p99 ms "
                 "| reference cases | above reference | max above reference |")
    lines.append("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for (label, name), s in rep.singles.items():
        worst = s.get("max_above_reference", -math.inf)
        lines.append(f"| {label} | {name} | {s['optimal']} | {s['saturated']} | {s['errors']} | "
                     f"{len(s['violations'])} | {s['median_ms']:.2f} | {s['p99_ms']:.2f} | "
                     f"{s.get('reference_cases', 0)} | {len(s.get('above_reference', []))} | "
                     f"{worst:.1e} |" if math.isfinite(worst) else
                     f"| {label} | {name} | {s['optimal']} | {s['saturated']} | {s['errors']} | "
                     f"{len(s['violations'])} | {s['median_ms']:.2f} | {s['p99_ms']:.2f} | "
                     f"{s.get('reference_cases', 0)} | {len(s.get('above_reference', []))} | - |")
    lines.append("")
    lines.append("Pairs (criterion x backend pair): cases, both optimal / both saturated, max torque deviation "
                 "(N m), max objective deviation (relative to max(1,|H|)), max unallocated-wrench deviation, "
                 "failures, unconverged (beyond tolerance where one side stopped at its iteration cap and said so), "
                 "worst case:")
    lines.append("")
    lines.append("| criterion | pair | cases | opt/sat | max dtau | max dH | max dwrench | beyond tol "
                 "| status mismatch | errors | unconverged | worst case |")
    lines.append("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    for (label, a, b), ps in rep.pairs.items():
        if not full and not ps.failures and ps.max_dtau < 1e-6:
            continue
        note = " (local, info)" if label in rep.informational else ""
        lines.append(f"| {label}{note} | {a} / {b} | {ps.cases} | {ps.both_optimal}/{ps.both_saturated} | "
                     f"{ps.max_dtau:.1e} | {ps.max_dH:.1e} | {ps.max_dwrench:.1e} | {ps.deviations} | "
                     f"{ps.mismatches} | {ps.errors} | {ps.unconverged} | {ps.worst} |")
    fails = [(k, f) for k, ps in rep.pairs.items() for f in ps.failures[:1]]
    viol = [(k, v) for k, s in rep.singles.items() for v in s["violations"][:3]]
    errs = [(k, e) for k, s in rep.singles.items() for e in s["error_examples"]]
    viol += [(k, v) for k, s in rep.singles.items() for v in s.get("above_reference", [])[:3]]
    if fails or viol or errs:
        lines.append("")
        lines.append("Failures (the first per pair, at most 60 pairs; then the first few per backend):")
        for (label, a, b), (case, msg) in fails[:60]:
            lines.append(f"- {label} {a}/{b} on {case}: {msg}")
        if len(fails) > 60:
            lines.append(f"- ... and {len(fails) - 60} more pairs with failures (see the table)")
        for (label, name), (case, msg) in viol:
            lines.append(f"- {label} {name} on {case}: {msg}")
        for (label, name), (case, msg) in errs:
            lines.append(f"- {label} {name} on {case}: error {msg[:200]}")
    lines.append("")
    local = set(LOCAL)

    def verdict(select):
        sel = {k: ps for k, ps in rep.pairs.items() if select(k)}
        dev = sum(ps.deviations for ps in sel.values())
        mis = sum(ps.mismatches for ps in sel.values())
        err = sum(ps.errors for ps in sel.values())
        unc = sum(ps.unconverged for ps in sel.values())
        worst = max((ps.max_dtau for ps in sel.values()), default=0.0)
        return f"{len(sel)} pairs, max |dtau| {worst:.1e} N m, {dev} beyond tolerance, {mis} status mismatches, " \
               f"{err} pair-cases with a failed solve, {unc} pair-cases unconverged (iteration cap)"

    lines.append("Summary: convex backends among themselves: " + verdict(
        lambda k: k[0] not in rep.informational and not ({k[1], k[2]} & local)) + ".")
    lines.append("Local backends (gpm, gpm-scaled, newton) against the rest on the convex criteria: " + verdict(
        lambda k: k[0] not in rep.informational and bool({k[1], k[2]} & local)) + ".")
    lines.append("paper (local backends, same start; informational): " + verdict(
        lambda k: k[0] in rep.informational) + ".")
    unconverged = sum(ps.unconverged for k, ps in rep.pairs.items() if k[0] not in rep.informational)
    if not rep.ok:
        verdict_line = "DISAGREEMENTS (see above)."
    elif unconverged:
        verdict_line = (f"every pair agrees wherever both converged; {unconverged} pair-cases where a backend "
                        "stopped at its iteration cap and said so (converged = False) are listed above.")
    else:
        verdict_line = "all pairs agree."
    lines.append("Result: " + verdict_line)
    return "\n".join(lines)


REPORT_BEGIN = "<!-- agreement-report:begin -->"
REPORT_END = "<!-- agreement-report:end -->"
CIRCLE_BEGIN = "<!-- circle-agreement-report:begin -->"
CIRCLE_END = "<!-- circle-agreement-report:end -->"


def write_into_docs(text: str, path="docs/solvers.md", begin=REPORT_BEGIN, end=REPORT_END):
    """Replace the report block of docs/solvers.md (between the markers) with text."""
    from .docblocks import write_block
    return write_block(path, begin, end, text)
