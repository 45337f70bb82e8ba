"""`pcw-allocator bench`: allocation latency, the service's latency and throughput, and scaling, measured
side by side in one run, with the speed targets (issues 11 and 29) in the JSON's top-level `targets` list.

Built-in sections (``--section``, comma-separated; default all):

- ``inprocess`` (studies.bench_inprocess): `Allocator.step` of every backend x criterion along the paper
  trajectory, and the in-process targets, each side by side with its reference: `step_vs_bare_daqp`,
  `step_vs_cvxpygen` (where cvxpygen builds), `batch_allocations_per_s`, `naive_cvxpy_speedup`,
  `osqp_overhead`, `step_p99_newton_ms`, `step_p99_dual_ms`.
- ``http`` (studies.bench_http): real uvicorn servers; `http_vs_naive_fastapi`, `batch_vs_inprocess`,
  throughput and p99 at concurrency 16.
- ``scaling`` (studies.bench_scaling): `Allocator.step` against the number of wheels; `dual_scaling_factor`.

Registered sections (SECTIONS): a module of studies/ providing ``measure(quick: bool) -> dict`` whose
``"targets"`` list (see studies.benchtools) joins the run's. A registered module that is not there is
reported as "not available"; one whose measure() raises is reported with the error (and the exit code is 1).

Timings on a shared machine are noisy: every target is a ratio of two medians measured in the same loop,
in rotating order, with the p99s beside them. Nothing here is a test: the test suite checks the structure
of the JSON only.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import importlib
import json
import sys
import traceback
from pathlib import Path

from . import bench_report, outputs
from .benchtools import OPS, jsonable, loadavg, machine_info, met, not_measured, perf

BUILTIN = ("inprocess", "http", "scaling")
# registered sections: name -> module with measure(quick: bool) -> dict (its "targets" join the run's)
SECTIONS = {
    "gpm": "studies.bench_gpm",
    "metrics": "studies.bench_metrics",
    "sweep": "studies.bench_sweep",
    "stream": "studies.bench_stream",
    "service": "studies.bench_service",
    "contention": "studies.bench_contention",
    "ui": "studies.bench_ui",
    "twin": "studies.bench_twin",  # the physics twin's targets (MuJoCo; reported not measured without it)
}
# the built-in targets by the section that measures them (a section not run lists them as not measured)
BUILTIN_TARGETS = {
    "inprocess": ("step_vs_bare_daqp", "step_vs_cvxpygen", "batch_allocations_per_s", "naive_cvxpy_speedup",
                  "osqp_overhead", "step_p99_newton_ms", "step_p99_dual_ms"),
    "http": ("http_vs_naive_fastapi", "batch_vs_inprocess"),
    "scaling": ("dual_scaling_factor",),
}
# the code path profiled behind a missed built-in target (several targets share one; see run_profiles)
PROFILED = {"step_vs_bare_daqp": "step:dual", "step_p99_dual_ms": "step:dual", "step_p99_newton_ms": "step:newton",
            "osqp_overhead": "allocate:osqp", "http_vs_naive_fastapi": "server", "batch_vs_inprocess": "server",
            # not profiled: a batch is one compiled call, the scaling factor a comparison of latency rows
            "batch_allocations_per_s": None, "dual_scaling_factor": None, "step_vs_cvxpygen": "step:dual"}
DEFAULT_WHEELS = (2, 4, 8, 16, 32)


# --- command line ---------------------------------------------------------------------------------------
def configure(parser: argparse.ArgumentParser) -> None:
    all_sections = ",".join((*BUILTIN, *SECTIONS))
    parser.add_argument("--quick", action="store_true", help="a short run (about a minute)")
    outputs.add_arguments(parser, "bench", "docs/benchmarks.json, the generated block of docs/benchmarks.md and "
                          "docs/figures/scaling.png (a full run)")
    parser.add_argument("--json", metavar="PATH", help="the results as JSON (default: OUT/benchmarks.json)")
    parser.add_argument("--markdown", metavar="PATH",
                        help="the report, into PATH's generated block (a new page if it has none; default: "
                             "OUT/benchmarks.md)")
    parser.add_argument("--plot", metavar="PATH", help="the scaling plot (PNG; default: OUT/scaling.png)")
    parser.add_argument("--section", default=all_sections, help=f"comma-separated sections (default: {all_sections})")
    parser.add_argument("--backends", help="comma-separated backends of the latency table and the scaling section "
                                           "(default: every installed backend; the targets always run theirs)")
    parser.add_argument("--criteria", help="comma-separated criteria of the latency table (default: all)")
    parser.add_argument("--steps", type=int, help="trajectory steps per backend x criterion and per target loop "
                                                  "(default 1257; quick 120)")
    parser.add_argument("--budget", type=float, help="seconds per backend x criterion (default 20; quick 1.5)")
    parser.add_argument("--requests", type=int, help="HTTP requests per measurement (default 2000; quick 200)")
    parser.add_argument("--http-backend", default="dual", help="backend used over HTTP (default dual)")
    parser.add_argument("--wheels", default=",".join(map(str, DEFAULT_WHEELS)),
                        help="wheel counts of the scaling section (default 2,4,8,16,32)")
    parser.add_argument("--profile", choices=("auto", "always", "never"), default="auto",
                        help="pyinstrument behind missed targets (auto), behind every target, or never")
    parser.add_argument("--profile-dir", metavar="DIR", help="write the full pyinstrument reports to DIR")
    parser.add_argument("--cpu-latency-us", type=int, metavar="US",
                        help="hold the CPU wake-up latency at US microseconds for the run (Linux PM QoS, "
                             "/dev/cpu_dma_latency: allocator/realtime.py); recorded in the report's meta")
    parser.add_argument("--render", metavar="JSON",
                        help="measure nothing: print and write (--markdown, --plot) an earlier --json")


def _split(text: str | None) -> list[str]:
    return [t.strip() for t in (text or "").split(",") if t.strip()]


class Config:
    """The settings of one run, from the parsed arguments."""

    def __init__(self, args: argparse.Namespace):
        self.quick = bool(args.quick)
        self.sections = _split(args.section) or [*BUILTIN, *SECTIONS]
        bad = [s for s in self.sections if s not in BUILTIN and s not in SECTIONS]
        if bad:
            raise ValueError(f"--section: unknown {bad[0]!r}; sections: {[*BUILTIN, *SECTIONS]}")
        self.backends = _split(args.backends) or None
        self.criteria = _split(args.criteria) or None
        self.steps = args.steps or (120 if self.quick else 1257)
        if self.steps < 3:
            raise ValueError("--steps must be >= 3")
        self.budget = args.budget or (1.5 if self.quick else 20.0)
        self.requests = args.requests or (200 if self.quick else 2000)
        self.http_backend = args.http_backend
        self.wheels = [int(w) for w in _split(args.wheels)] or list(DEFAULT_WHEELS)
        if any(w < 2 for w in self.wheels):
            raise ValueError("--wheels: every wheel count must be >= 2")
        self.plot = args.plot
        self.profile = args.profile
        self.profile_dir = args.profile_dir
        # loop sizes of the target measurements
        self.compare_steps = self.steps  # step_vs_bare_daqp, step_vs_cvxpygen
        self.one_shot_steps = min(self.steps, 100 if self.quick else 400)  # osqp_overhead
        self.naive_steps = min(self.steps, 30 if self.quick else 150)  # cvxpy rebuilt per step is slow
        self.scaling_steps = min(self.steps, 30 if self.quick else 200)
        self.batch_size = min(self.steps, 50 if self.quick else 200)
        self.batch_repeats = 6 if self.quick else 20
        self.profile_steps = 60 if self.quick else 400


# --- registered sections --------------------------------------------------------------------------------
def check_target(t: dict, section: str) -> dict:
    """A registered section's target, with its `met` recomputed from value, op and goal."""
    missing = [k for k in ("name", "value", "goal", "op") if k not in t]
    if missing:
        raise ValueError(f"section {section!r}: target {t.get('name')!r} has no {missing[0]!r}")
    if t["op"] not in OPS:
        raise ValueError(f"section {section!r}: target {t['name']!r}: op must be one of {OPS}, got {t['op']!r}")
    return {**t, "met": met(t["value"], t["op"], t["goal"]), "section": section}


def run_registered(name: str, cfg: Config, log) -> dict:
    """SECTIONS[name]'s measure(quick=...), or "not available" when its module is not there."""
    module_name = SECTIONS[name]
    entry = {"module": module_name}
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name != module_name:
            raise
        log(f"{name}: not available (no module {module_name})")
        return {**entry, "status": "not available"}
    log(f"{name}: {module_name}.measure(quick={cfg.quick})")
    t0 = perf()
    try:
        result = jsonable(module.measure(quick=cfg.quick))
        result["targets"] = [check_target(t, name) for t in result.get("targets", [])]
    except Exception as exc:  # noqa: BLE001 - one section's failure is reported; the run's other results stand
        log(traceback.format_exc())
        return {**entry, "status": "error", "error": f"{type(exc).__name__}: {exc}"}
    return {**entry, "status": "ok", "elapsed_s": perf() - t0, "result": result}


# --- the run --------------------------------------------------------------------------------------------
def bench(cfg: Config, command: str, log) -> dict:
    """Run the selected sections; the report as a JSON-serialisable dict."""
    from . import bench_http, bench_inprocess, bench_scaling
    t_start = perf()
    report: dict = {"meta": {"command": command, "quick": cfg.quick, "sections": cfg.sections,
                             "machine": machine_info()}}
    paper = bench_inprocess.Paper() if {"inprocess", "http"} & set(cfg.sections) else None
    targets: list[dict] = []
    for name in cfg.sections:
        if name == "inprocess":
            result = report["inprocess"] = bench_inprocess.run(cfg, paper, log)
        elif name == "http":
            try:
                result = report["http"] = bench_http.run(cfg, paper, log)
            except bench_http.ServerError as exc:  # no server to measure: its targets are not measured
                log(f"http: {exc}")
                report["http"] = {"error": str(exc)}
                result = {"targets": [not_measured(n, str(exc)) for n in BUILTIN_TARGETS["http"]]}
        elif name == "scaling":
            result = report["scaling"] = bench_scaling.run(cfg, log)
            if cfg.plot:
                report["meta"]["plot"] = bench_scaling.plot(result, cfg.plot)
        else:
            entry = report.setdefault("registered", {})[name] = run_registered(name, cfg, log)
            result = entry.get("result") or {}
        targets += [{**t, "section": name} for t in result.get("targets", [])]
    for section, names in BUILTIN_TARGETS.items():
        if section not in cfg.sections:
            targets += [{**not_measured(n, f"section {section} not run"), "section": section} for n in names]
    report["targets"] = targets
    report["profiles"] = run_profiles(cfg, report, paper, log)
    report["meta"]["loadavg_end"] = loadavg()
    report["meta"]["elapsed_s"] = perf() - t_start
    return jsonable(report)


def run_profiles(cfg: Config, report: dict, paper, log) -> dict:
    """pyinstrument behind each missed target (every measured one with --profile always), one profile per
    code path, keyed by it; each lists the targets it stands behind."""
    if cfg.profile == "never":
        return {}
    wanted: dict[str, list[str]] = {}
    for t in report["targets"]:
        if t["met"] is None or (t["met"] and cfg.profile != "always"):
            continue
        if t["name"] == "naive_cvxpy_speedup":
            path = f"step:{t['fastest']}"
        elif t["name"] in PROFILED:
            path = PROFILED[t["name"]]
            if path is None:
                continue
        else:
            path = f"section:{t['section']}"
        wanted.setdefault(path, []).append(t["name"])
    from . import bench_http, bench_profile
    profiles = {}
    for path, names in wanted.items():
        kind, _, what = path.partition(":")
        log(f"profile {path} ({', '.join(names)})")
        if kind == "server":
            prof = bench_http.profile_server(cfg, paper, cfg.profile_dir)
        elif kind == "section":
            measure = importlib.import_module(SECTIONS[what]).measure
            prof = bench_profile.profile(functools.partial(measure, quick=True), path.replace(":", "_"),
                                         cfg.profile_dir)
        else:
            loop = (bench_profile.step_loop if kind == "step" else bench_profile.allocate_loop)(
                paper, what, cfg.profile_steps)
            prof = bench_profile.profile(loop, path.replace(":", "_"), cfg.profile_dir)
        profiles[path] = {**prof, "targets": names}
    return profiles


def _cpu_latency(microseconds: int | None):
    """hold_cpu_latency(microseconds), or a block that holds nothing (yielding None) without the flag."""
    if microseconds is None:
        return contextlib.nullcontext(None)
    from allocator.realtime import hold_cpu_latency
    return hold_cpu_latency(microseconds)


def run(args: argparse.Namespace) -> int:
    cfg = Config(args)
    if not args.render:
        full = set(cfg.sections) == {*BUILTIN, *SECTIONS}
        outputs.refuse_partial(args, ("--quick" if cfg.quick else None) or (None if full else "--section"))
    out = outputs.out_dir(args, "bench")
    cfg.plot = cfg.plot or str(out / "scaling.png")

    def log(msg):
        print(msg, file=sys.stderr, flush=True)

    if args.render:
        report = json.loads(Path(args.render).read_text())
        if cfg.plot and report.get("scaling"):
            from .bench_scaling import plot
            report["meta"]["plot"] = plot(report["scaling"], cfg.plot)
    else:
        argv = sys.argv[1:] if sys.argv[1:2] == ["bench"] else ["bench"]
        with _cpu_latency(args.cpu_latency_us) as held:
            report = bench(cfg, "pcw-allocator " + " ".join(argv), log)
        report["meta"]["cpu_latency"] = (None if args.cpu_latency_us is None
                                         else {"requested_us": args.cpu_latency_us, "held": held})
    print(bench_report.text(report))
    write_report(report, Path(args.json or out / "benchmarks.json"), Path(args.markdown or out / "benchmarks.md"))
    if outputs.updating_docs(args):
        publish(report, rendered=bool(args.render))
    failed = [n for n, e in (report.get("registered") or {}).items() if e["status"] == "error"]
    return 1 if failed else 0


def write_report(report: dict, json_path: Path, md: Path) -> None:
    """The report as JSON at json_path and into md's generated block (a new page if it has none)."""
    for p in (json_path, md):
        p.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(report, indent=1, allow_nan=False) + "\n")
    md.write_text(bench_report.markdown_page(report, str(md)))


def publish(report: dict, rendered: bool) -> None:
    """--update-docs: the scaling plot, docs/benchmarks.md's generated block and (for a run that measured,
    not --render) the record docs/benchmarks.json."""
    plot = report["meta"].get("plot")
    if plot and Path(plot).exists():
        outputs.publish(Path(plot), "figures", "scaling.png")
        report["meta"]["plot"] = str(outputs.docs_path("figures", "scaling.png"))
    md = outputs.docs_path("benchmarks.md")
    md.write_text(bench_report.markdown_page(report, str(md)))
    if not rendered:
        outputs.docs_path("benchmarks.json").write_text(json.dumps(report, indent=1, allow_nan=False) + "\n")
    print("  updated docs/benchmarks.md" + ("" if rendered else ", docs/benchmarks.json"), file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="pcw-allocator bench", description=__doc__.split("\n")[0])
    configure(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
