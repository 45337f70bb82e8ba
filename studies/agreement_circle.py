"""The agreement suite on friction circles (issue 15): exact circle backends among themselves, polygon
backends within their bound of the exact answer, every answer inside mu N."""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, field

import numpy as np

from .agreement_corpus import circle_corpus
from .agreement_suite import (
    OBJECTIVE_TOL,
    TORQUE_TOL,
    VARIANTS,
    WRENCH_TOL,
    _compare,
    _single_stats,
    available_backends,
    config_label,
    run_case,
)

CIRCLE_CONFIGS = (("energy", 0.01), ("energy", 0.0), ("min_norm", None))
CONTACT_TOL = 1e-9  # relative: ||f_i|| <= (1 + 1e-9) mu N_i at every returned solution


def circle_backends(criterion: str, delta) -> dict[str, str]:
    """The installed backends (and variants) that solve this criterion under friction circles, from the
    registry's data: name -> "exact" (circle = cone or any other exact method) or "polygon"."""
    from allocator.backends import backend_specs

    specs = backend_specs(include_missing=False)
    out = {}
    for name in available_backends(criterion, delta):
        spec = specs.get(VARIANTS.get(name, (name, {}))[0])
        if spec is not None and spec.circle:
            out[name] = "polygon" if spec.circle == "polygon" else "exact"
    return out


@dataclass
class PolygonStats:
    """A polygon backend against the exact reference on the same cases: E_exact(mu) <= E_polygon <=
    E_exact(mu cos(pi/k)) (the k-gon holds the circle of radius cos(pi/k) mu N), and the statuses in that
    order (saturated under the circles => saturated under the polygon => ...)."""

    reference: str
    sides: int | None = None
    cases: int = 0
    both_optimal: int = 0
    max_gap: float = 0.0  # (H_polygon - H_exact) / max(1, |H_exact|)
    max_gap_bound: float = 0.0  # (H_exact(mu cos(pi/k)) - H_exact) / max(1, |H_exact|) where both optimal
    violations: int = 0
    failures: list = field(default_factory=list)


@dataclass
class CircleReport:
    pairs: dict  # (criterion label, a, b) -> PairStats, among the exact backends
    singles: dict  # (criterion label, backend) -> dict of counts, times and violations
    kinds: dict  # backend -> "exact" | "polygon"
    polygons: dict  # (criterion label, backend) -> PolygonStats
    n_cases: int
    seconds: float

    @property
    def ok(self) -> bool:
        return (all(not (ps.deviations or ps.mismatches or ps.errors) for ps in self.pairs.values())
                and all(not s["violations"] and not s["errors"] for s in self.singles.values())
                and all(not p.violations for p in self.polygons.values()))


def run_circle_suite(cases=None, configs=CIRCLE_CONFIGS, backends=None, log=None) -> CircleReport:
    """The circle corpus through every backend that solves circles: exact backends pairwise (the usual
    tolerances), polygon backends against the first exact one (clarabel if installed) within their bound,
    and every returned solution inside mu N_i (CONTACT_TOL) and its claim (exact / polygon) as the registry's."""
    from allocator.backends import backend_spec

    t_start = time.perf_counter()
    cases = circle_corpus() if cases is None else cases
    instances: dict = {}
    pairs, singles, polygons, kinds = {}, {}, {}, {}

    def solve_all(name, criterion, delta, bound_scale=None):
        out = []
        for case in cases:
            key = (name, case.robot.m)
            if key not in instances:
                instances[key] = backend_spec(VARIANTS.get(name, (name, {}))[0]).create()
            out.append(run_case(instances[key], name, case, criterion, delta, bound_scale=bound_scale))
        return out

    for criterion, delta in configs:
        label = config_label(criterion, delta)
        able = circle_backends(criterion, 0.01 if delta is None else delta)
        if backends is not None:
            able = {n: k for n, k in able.items() if n in backends}
        kinds.update(able)
        results = {}
        for name, kind in able.items():
            t0 = time.perf_counter()
            out = solve_all(name, criterion, delta)
            results[name] = out
            s = _single_stats(out, cases)
            expected = "polygon" if kind == "polygon" else "circle"
            for o, c in zip(out, cases):
                if o.status == "error":
                    continue
                if o.traction != expected:
                    s["violations"].append((c.label, f"result says traction {o.traction!r}, registry {kind!r}"))
                if o.contact_excess > CONTACT_TOL:
                    s["violations"].append((c.label, f"contact force beyond mu N by {o.contact_excess:.2e}"))
            s["max_contact_excess"] = max((o.contact_excess for o in out if o.status != "error"), default=-math.inf)
            s["seconds"] = time.perf_counter() - t0
            singles[(label, name)] = s
            if log:
                log(f"circle {label:14s} {name:20s} {s['optimal']:4d} optimal {s['saturated']:4d} saturated "
                    f"{s['errors']:3d} errors {len(s['violations'])} violations ({s['seconds']:.1f} s)")
        exact = sorted((n for n, k in able.items() if k == "exact"), key=lambda n: (n != "clarabel", n))
        for i, a in enumerate(exact):
            for b in exact[i + 1:]:
                pairs[(label, a, b)] = _compare(results[a], results[b], cases)
        if not exact:
            continue
        ref = exact[0]
        for name in (n for n, k in able.items() if k == "polygon"):
            polygons[(label, name)] = _polygon_stats(results[name], results[ref], cases, ref,
                                                     functools.partial(solve_all, ref, criterion, delta))
    return CircleReport(pairs, singles, kinds, polygons, len(cases), time.perf_counter() - t_start)


def _polygon_stats(poly, exact, cases, ref, solve_scaled) -> PolygonStats:
    ps = PolygonStats(ref)
    sides = {o.polygon_sides for o in poly if o.polygon_sides}
    if len(sides) != 1:
        ps.violations += 1
        ps.failures.append(("all", f"polygon sides reported: {sorted(sides)}"))
        return ps
    (k,) = sides
    ps.sides = k
    small = solve_scaled(math.cos(math.pi / k))  # the exact optimum in the circles of radius cos(pi/k) mu N
    for p, e, s, c in zip(poly, exact, small, cases):
        ps.cases += 1
        if "error" in (p.status, e.status, s.status):
            ps.violations += 1
            ps.failures.append((c.label, f"error: {p.message or e.message or s.message}"))
            continue
        wtol = WRENCH_TOL * (1 + float(np.max(np.abs(c.wrench))))
        bad = []
        if e.status == "saturated" and p.status != "saturated":
            bad.append("optimal in the polygon but saturated in the circles")
        if s.status == "optimal" and p.status != "optimal":
            bad.append(f"saturated in the polygon but optimal in the circles of radius cos(pi/{k})")
        if p.status == e.status == "optimal":
            ps.both_optimal += 1
            scale = max(1.0, abs(e.objective))
            gap = (p.objective - e.objective) / scale
            ps.max_gap = max(ps.max_gap, gap)
            if gap < -OBJECTIVE_TOL:
                bad.append(f"polygon below the exact optimum by {-gap:.2e}")
            if s.status == "optimal":
                ps.max_gap_bound = max(ps.max_gap_bound, (s.objective - e.objective) / scale)
                if p.objective > s.objective + OBJECTIVE_TOL * scale:
                    bad.append(f"polygon above the cos(pi/k) bound by {(p.objective - s.objective) / scale:.2e}")
        if p.status == "saturated":
            miss_p = float(np.linalg.norm(p.unallocated))
            if e.status == "saturated" and miss_p < float(np.linalg.norm(e.unallocated)) - wtol:
                bad.append("polygon misses less of the wrench than the circles")
            if s.status == "saturated" and miss_p > float(np.linalg.norm(s.unallocated)) + wtol:
                bad.append(f"polygon misses more of the wrench than the circles of radius cos(pi/{k})")
        if bad:
            ps.violations += 1
            ps.failures.append((c.label, "; ".join(bad)))
    return ps


def format_circle_report(rep: CircleReport) -> str:
    lines = [f"Friction circles (traction.model = \"circle\"): {rep.n_cases} cases, {rep.seconds:.0f} s; exact "
             f"backends pairwise to |dtau| <= {TORQUE_TOL:g} N m, |dH| <= {OBJECTIVE_TOL:g} max(1,|H|); polygon "
             f"backends between the exact optimum at mu and at mu cos(pi/k); every solution "
             f"||f_i|| <= (1 + {CONTACT_TOL:g}) mu N_i.", "",
             "| criterion | backend | solves circles | optimal | saturated | errors | violations | max (‖f‖ − μN)/μN "
             "| median ms |", "|---|---|---|---:|---:|---:|---:|---:|---:|"]
    for (label, name), s in rep.singles.items():
        lines.append(f"| {label} | {name} | {rep.kinds.get(name, '?')} | {s['optimal']} | {s['saturated']} | "
                     f"{s['errors']} | {len(s['violations'])} | {s['max_contact_excess']:.1e} | {s['median_ms']:.2f} |")
    if rep.pairs:
        lines += ["", "| criterion | exact pair | opt/sat | max dtau | max dH | max dwrench | beyond tol | status "
                      "mismatch | errors |", "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
        for (label, a, b), ps in rep.pairs.items():
            lines.append(f"| {label} | {a} / {b} | {ps.both_optimal}/{ps.both_saturated} | {ps.max_dtau:.1e} | "
                         f"{ps.max_dH:.1e} | {ps.max_dwrench:.1e} | {ps.deviations} | {ps.mismatches} | {ps.errors} |")
    if rep.polygons:
        lines += ["", "| criterion | polygon backend | reference | k | both optimal | max gap | max gap allowed "
                      "(exact at μ cos(π/k)) | violations |", "|---|---|---|---:|---:|---:|---:|---:|"]
        for (label, name), p in rep.polygons.items():
            lines.append(f"| {label} | {name} | {p.reference} | {p.sides} | {p.both_optimal} | {p.max_gap:.1e} | "
                         f"{p.max_gap_bound:.1e} | {p.violations} |")
    fails = [((k, a, b), f) for (k, a, b), ps in rep.pairs.items() for f in ps.failures[:1]]
    fails += [(k, v) for k, s in rep.singles.items() for v in s["violations"][:3]]
    fails += [(k, f) for k, p in rep.polygons.items() for f in p.failures[:3]]
    if fails:
        lines += ["", "Failures:"] + [f"- {' '.join(key)} on {case}: {msg}" for key, (case, msg) in fails[:60]]
    lines += ["", "Result (circles): " + ("all agree, every solution inside its circles." if rep.ok
                                          else "DISAGREEMENTS (see above).")]
    return "\n".join(lines)
