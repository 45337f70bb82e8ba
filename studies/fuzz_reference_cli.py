"""`pcw-allocator fuzz-reference`: the documented fuzz of issue 26 against the outside reference.

    pcw-allocator fuzz-reference --cases 15000 --targeted 1000 --out DIR [--minutes 35] [--before OLD_DIR]

runs every case of the class corpus (seeds --start .. --start + --cases) and of each targeted corpus (seeds
0 .. --targeted) through the reference (studies/reference.py) and every backend asked (`allocate` with the
case's limits, failed joints, joint velocities and delta; default options unless --time-limit), writing one
JSON line per reference answer (DIR/reference.jsonl) and per allocation (DIR/run.jsonl) as it goes. Run the
same command again on the same DIR to go on where it stopped (--minutes stops it cleanly); nothing done is
done twice. Then it writes the report (DIR/report.md: counts per backend and class; DIR/bad.json: every bad
result with its case), with before/after columns when --before names the folder of a run of the same corpus on
other code. --update-docs copies them into docs/results/ and the per-backend table into docs/solvers.md.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import defaultdict
from pathlib import Path

from . import outputs
from .fuzz_reference import (
    COLUMNS,
    CORPORA,
    DEFAULT_BACKENDS,
    case_of,
    format_table,
    key_of,
    read_lines,
    reference_line,
    run_line,
    tally,
)

COMMAND = "fuzz-reference"
DOCS = "docs/results/fuzz_reference.md, docs/results/fuzz_reference_bad.json and the run's table in docs/solvers.md"
TABLE_BEGIN = "<!-- fuzz-reference-table:begin -->"
TABLE_END = "<!-- fuzz-reference-table:end -->"
QUICK = {"cases": 24, "targeted": 6}  # the classes' sample: 4 cases of each class, every configuration met


def configure(parser: argparse.ArgumentParser) -> None:
    parser.description = __doc__.split("\n\n")[0]
    parser.add_argument("--cases", type=int, default=2000, help="class-corpus cases (studies/fuzz_classes.py)")
    parser.add_argument("--start", type=int, default=0, help="the class corpus's first seed")
    parser.add_argument("--targeted", type=int, default=200,
                        help="cases of each targeted corpus (studies/fuzz_targeted.py: " + ", ".join(
                            c for c in CORPORA if c != "classes") + ")")
    parser.add_argument("--backends", default=DEFAULT_BACKENDS, help="comma-separated backend names")
    parser.add_argument("--time-limit", type=float, default=None,
                        help="options.time_limit (s) of every allocation (default: none, the default options)")
    parser.add_argument("--minutes", type=float, default=None,
                        help="stop cleanly after this many minutes (run again on the same --out to go on)")
    parser.add_argument("--before", metavar="DIR", default=None,
                        help="folder of a run of the same corpus on other code: before/after in the report")
    parser.add_argument("--report-only", action="store_true", help="write the report of what DIR holds, run nothing")
    parser.add_argument("--quick", action="store_true",
                        help=f"a small sample ({QUICK['cases']} class cases, {QUICK['targeted']} of each targeted)")
    outputs.add_arguments(parser, COMMAND, docs=DOCS, note="run again on the same DIR to resume")


def plan(args: argparse.Namespace) -> list[tuple[str, int]]:
    """The cases of this run, (corpus, seed), interleaved so that a partial run samples every corpus."""
    cases, targeted = (QUICK["cases"], QUICK["targeted"]) if args.quick else (args.cases, args.targeted)
    classes = [("classes", s) for s in range(args.start, args.start + cases)]
    others = [[(c, s) for s in range(targeted)] for c in CORPORA if c != "classes"]
    out: list[tuple[str, int]] = []
    every = max(1, len(classes) // max(targeted, 1)) if targeted else len(classes) + 1
    for i, key in enumerate(classes):
        out.append(key)
        if (i + 1) % every == 0 and others and others[0]:
            for lst in others:
                if lst:
                    out.append(lst.pop(0))
    for lst in others:
        out += lst
    return out


def _append(f, line: dict) -> None:
    f.write(json.dumps(line) + "\n")
    f.flush()


def execute(keys: list[tuple[str, int]], backends: list[str], out: Path, time_limit: float | None,
            minutes: float | None) -> bool:
    """Runs what is left of `keys` into out/reference.jsonl and out/run.jsonl; True when all of it is done."""
    from tqdm import tqdm

    ref_path, run_path = out / "reference.jsonl", out / "run.jsonl"
    have_ref = {key_of(line) for line in read_lines([ref_path])} if ref_path.exists() else set()
    done = {(key_of(line), line["backend"]) for line in read_lines([run_path])} if run_path.exists() else set()
    todo = [k for k in keys if k not in have_ref or any((k, b) not in done for b in backends)]
    print(f"{len(keys)} cases x {len(backends)} backends; {len(keys) - len(todo)} cases already done in {out}",
          file=sys.stderr)
    stop = None if minutes is None else time.monotonic() + 60.0 * minutes
    with open(ref_path, "a") as fr, open(run_path, "a") as fa:
        for key in tqdm(todo, unit="case", mininterval=10, smoothing=0.05, desc=COMMAND):
            if stop is not None and time.monotonic() > stop:
                print(f"stopped after {minutes:g} min: run the same command again to go on", file=sys.stderr)
                return False
            case = case_of(*key)
            if key not in have_ref:
                _append(fr, reference_line(case, key[0]))
            for b in backends:
                if (key, b) not in done:
                    _append(fa, run_line(case, b, time_limit, key[0]))
    return True


def summary_table(after: dict, before: dict | None) -> str:
    """One row per backend: the counts over every class, before -> after where a before run is given."""
    cols = ("false_optimal", "false_saturated", "failure_on_decided", "time_limit_on_decided", "unconverged",
            "out_of_limits", "escaped", "misses_wrench", "polygon_above", "polygon_saturated", "at_tolerance")
    heads = ("false optimal", "saturated, though reachable", "BackendFailure on decided cases",
             "TimeLimitReached on decided cases", "uncertified, said so (`converged = False`)", "out of limits",
             "escaped", "optimal, missing the wrench", "circles as a polygon, above the circles' optimum (by design)",
             "circles as a polygon, saturated within the circles' reach (by design)",
             "optimal within the wrench tolerance of a wrench just out of reach")
    arrow = " before → after" if before is not None else ""

    def totals(table: dict) -> dict:
        t: dict = defaultdict(lambda: defaultdict(int))
        for (backend, _), row in table.items():
            for c in COLUMNS:
                t[backend][c] += row[c]
        return t

    a, b = totals(after), totals(before) if before is not None else None
    lines = ["| backend | allocations | " + " | ".join(h + arrow for h in heads) + " |",
             "|---|---:|" + "---:|" * len(cols)]
    for backend in sorted(a):
        cells = []
        for c in cols:
            cells.append(f"{b[backend][c]} → {a[backend][c]}" if b is not None and backend in b else str(a[backend][c]))
        lines.append(f"| {backend} | {a[backend]['allocations']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def report(out: Path, before: Path | None) -> tuple[str, str, dict]:
    """(the markdown report, the per-backend summary table, the bad results) of what out (and before) hold,
    on the cases every run and the reference have."""
    refs = {key_of(r): r for r in read_lines([out / "reference.jsonl"])}
    runs = {"after": read_lines([out / "run.jsonl"])}
    if before is not None:
        runs = {"before": read_lines([before / "run.jsonl"]), **runs}
    common = set(refs)
    for lines in runs.values():
        common &= {key_of(line) for line in lines}
    undecided = sum(refs[k]["reachable"] is None for k in common)
    per_corpus = defaultdict(int)
    for corpus, _ in common:
        per_corpus[corpus] += 1
    text = [f"Cases compared: {len(common)} ({', '.join(f'{c} {n}' for c, n in sorted(per_corpus.items()))}; "
            f"those every run given and the reference have), {undecided} undecided by the reference (both "
            f"solvers failed: left out of the failure counts)."]
    cases: dict = {}
    tables, bad_all = {}, {}
    for label, lines in runs.items():
        table, bad = tally(cases, {k: refs[k] for k in common}, lines)
        tables[label] = table
        bad_all[label] = bad
        seconds = sum(line.get("seconds", 0.0) for line in lines if key_of(line) in common)
        allocations = sum(row["allocations"] for row in table.values())
        text += ["", format_table(table, f"{label}: {allocations} allocations ({seconds / 60:.0f} min of solves)")]
    summary = summary_table(tables["after"], tables.get("before"))
    return "\n".join(text) + "\n", summary, bad_all


def write_table_into_solvers_md(summary: str) -> None:
    path = outputs.docs_path("solvers.md")
    text = path.read_text()
    if TABLE_BEGIN not in text or TABLE_END not in text:
        raise ValueError(f"{path} has no {TABLE_BEGIN} ... {TABLE_END} block")
    head, rest = text.split(TABLE_BEGIN, 1)
    _, tail = rest.split(TABLE_END, 1)
    path.write_text(head + TABLE_BEGIN + "\n" + summary + "\n" + TABLE_END + tail)
    print(f"  updated {path.relative_to(outputs.CHECKOUT)}", file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    out = outputs.out_dir(args, COMMAND)
    backends = [b.strip() for b in args.backends.split(",") if b.strip()]
    complete = True
    if not args.report_only:
        complete = execute(plan(args), backends, out, args.time_limit, args.minutes)
    outputs.refuse_partial(args, "--quick" if args.quick else None if complete else "stopped by --minutes")
    if not (out / "reference.jsonl").exists() or not (out / "run.jsonl").exists():
        raise FileNotFoundError(f"{out} holds no run (reference.jsonl, run.jsonl)")
    text, summary, bad = report(out, Path(args.before) if args.before else None)
    (out / "report.md").write_text(text + "\n" + summary + "\n")
    (out / "bad.json").write_text(json.dumps(bad, indent=1) + "\n")
    print(text + "\n" + summary)
    if outputs.updating_docs(args):
        outputs.publish(out / "report.md", "results", "fuzz_reference.md")
        outputs.publish(out / "bad.json", "results", "fuzz_reference_bad.json")
        write_table_into_solvers_md(summary)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog=f"pcw-allocator {COMMAND}")
    configure(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
