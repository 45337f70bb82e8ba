"""The scaling section of `pcw-allocator bench`: `Allocator.step` cost against the number of wheels.

Regular n-gon robots (radius 0.35 m) of the paper's PCWs run the paper trajectory with the energy
criterion, warm-started, for every selected backend; growth is the log-log slope of the median against n.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from allocator import backend_specs, installed_backends
from allocator.robot import build_robot
from allocator.trajectory import trajectory_states

from .bench_inprocess import step_latency
from .benchtools import not_measured, target

DEFAULT_WHEELS = (2, 4, 8, 16, 32)


def polygon_robot(n: int, radius: float = 0.35):
    """A regular n-gon of the paper's PCWs (5 kg, r = 0.05 m, b = 0.046 m) on a 52 kg platform."""
    angles = 2 * np.pi * np.arange(n) / n + np.pi / 4
    wheels = [{"x": float(radius * np.cos(a)), "y": float(radius * np.sin(a)), "radius": 0.05, "offset": 0.046,
               "mass": 5.0, "rolling_inertia": 0.002, "steering_inertia": 0.01} for a in angles]
    return build_robot({"name": f"polygon-{n}", "wheels": wheels,
                        "platform": {"mass": 52.0, "inertia": 52.0 * (2 * radius) ** 2 / 6.0},
                        "traction": {"rolling_coulomb": 0.6, "steering_coulomb": 0.5663, "viscous": 0.0}})


def growth(points: list[tuple[int, float]]) -> dict:
    """Log-log slope of the median time against n (all points, and n >= 8) and a phrase for it."""
    if len(points) < 2:
        return {"exponent": None, "exponent_large_n": None, "factor": None, "phrase": "not enough points"}
    slope = float(np.polyfit(np.log([p[0] for p in points]), np.log([p[1] for p in points]), 1)[0])
    big = [p for p in points if p[0] >= 8]
    slope_big = float(np.polyfit(np.log([p[0] for p in big]), np.log([p[1] for p in big]), 1)[0]) \
        if len(big) >= 2 else None
    s = slope_big if slope_big is not None else slope
    first, last = points[0], points[-1]
    shapes = ((0.15, "flat: per-call overhead dominates"), (0.6, f"sublinear, about n^{s:.1f}"),
              (1.3, f"about linear, n^{s:.1f}"), (1.75, f"superlinear, n^{s:.1f}"),
              (2.3, f"about quadratic, n^{s:.1f}"), (float("inf"), f"steeply, n^{s:.1f}"))
    shape = next(phrase for bound, phrase in shapes if s < bound)
    peak = max(points, key=lambda p: p[1])
    if peak[1] > 3 * max(first[1], last[1]):
        shape = f"irregular, peak {peak[1]:.3g} ms at n={peak[0]} (iteration counts vary with the geometry)"
    factor = last[1] / first[1]
    return {"exponent": slope, "exponent_large_n": slope_big, "factor": factor,
            "phrase": f"{shape}; x{factor:.1f} from n={first[0]} to n={last[0]}"}


def run(cfg, log) -> dict:
    specs = backend_specs(include_missing=False)
    names = [b for b in (cfg.backends or installed_backends()) if "energy" in specs[b].criteria]
    out = {"criterion": "energy", "wheels": list(cfg.wheels), "steps": cfg.scaling_steps,
           "robots": "regular polygons of radius 0.35 m, the paper's PCWs, paper trajectory (Eq. 41)",
           "results": [], "growth": {}}
    log(f"scaling: n = {list(cfg.wheels)}, {len(names)} backends, {cfg.scaling_steps} steps each (energy)")
    for n in cfg.wheels:
        robot = polygon_robot(n)
        states = trajectory_states(robot)
        start = len(states) // 4  # in motion, away from the rest at t = 0
        items = list(range(start, min(start + cfg.scaling_steps + 1, len(states))))
        for backend in names:
            row = step_latency(robot, states, backend, "energy", items, cfg.budget / 2)
            out["results"].append({**row, "wheels": n})
        log(f"  n={n:>2}: " + ", ".join(f"{r['backend']} {r['median_ms'] or float('nan'):.3f}"
                                        for r in out["results"] if r["wheels"] == n))
    for backend in names:
        pts = [(r["wheels"], r["median_ms"]) for r in out["results"]
               if r["backend"] == backend and r["median_ms"] and r["errors"] == 0]
        out["growth"][backend] = growth(pts)
    out["targets"] = [dual_scaling_target(out)]
    return out


def dual_scaling_target(section: dict) -> dict:
    """`dual_scaling_factor`: the largest over the smallest median of the dual backend's step across the wheel
    counts measured (issue 29: flat to within 2x from 2 to 32 casters)."""
    desc = "dual's Allocator.step median, largest / smallest over the scaling section's wheel counts"
    rows = sorted((r for r in section["results"] if r["backend"] == "dual" and r["median_ms"] and not r["errors"]),
                  key=lambda r: r["wheels"])
    if len(rows) < 2:
        return not_measured("dual_scaling_factor", "dual not measured at two wheel counts or more (--backends, "
                            "--wheels)", desc)
    top = max(rows, key=lambda r: r["median_ms"])
    low = min(rows, key=lambda r: r["median_ms"])
    return target("dual_scaling_factor", top["median_ms"] / low["median_ms"], desc,
                  ours=(f"dual at n={top['wheels']}", top), reference=(f"dual at n={low['wheels']}", low),
                  method=f"The scaling section's dual rows (energy, warm, paper trajectory on regular polygons), "
                         f"n = {[r['wheels'] for r in rows]}", medians_ms={r["wheels"]: r["median_ms"] for r in rows})


def plot(section: dict, path: str) -> str:
    """Median time per Allocator.step against n, one line per backend (qpsolvers ones dashed)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(9.0, 5.0), dpi=120)
    backends = sorted({r["backend"] for r in section["results"]}, key=lambda b: (b.startswith("qpsolvers:"), b))
    # one hue and marker per solver (osqp and qpsolvers:osqp share them); the qpsolvers route dashed, with
    # open markers: 14 lines told apart by hue, marker and line style, and labelled at their right end too
    solvers = sorted({b.split(":", 1)[-1] for b in backends})
    colors, markers = plt.get_cmap("tab10").colors, "os^Dv<>pPX*h"
    style = {name: (colors[i % len(colors)], markers[i % len(markers)]) for i, name in enumerate(solvers)}
    for b in backends:
        rows = sorted((r for r in section["results"] if r["backend"] == b and r["median_ms"]),
                      key=lambda r: r["wheels"])
        if rows:
            color, marker = style[b.split(":", 1)[-1]]
            via = b.startswith("qpsolvers:")
            ax.plot([r["wheels"] for r in rows], [r["median_ms"] for r in rows], marker=marker, ms=5, lw=1.6,
                    ls="--" if via else "-", color=color, mfc="white" if via else color, label=b)
            ax.annotate(b, (rows[-1]["wheels"], rows[-1]["median_ms"]), xytext=(4, 0), textcoords="offset points",
                        fontsize=6.5, color=color, va="center")
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xticks(section["wheels"])
    ax.set_xticklabels([str(w) for w in section["wheels"]])
    ax.set_xlabel("number of wheels n (2n joints)")
    ax.set_ylabel("median time per Allocator.step [ms]")
    ax.set_title("Allocation cost against robot size (energy criterion, warm-started, paper trajectory)")
    ax.grid(True, which="both", alpha=0.3)
    ax.set_xlim(min(section["wheels"]) / 1.15, max(section["wheels"]) * 2.0)  # room for the end labels
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), title="backend (dashed: via qpsolvers)",
              title_fontsize=8)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
