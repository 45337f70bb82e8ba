"""The sweep's report: a summary table, the Pareto front of energy against peak torque-limit utilisation, a
heat map over two swept parameters and, for `[report] kind = "sensitivity"`, the sensitivity study's table
and figure (studies.sensitivity's format)."""

from __future__ import annotations

import json
import math
import os

import numpy as np

SUMMARY_METRICS = ("energy_total_J", "util_peak", "util_peak_rolling", "util_peak_steering", "steps_saturated",
                   "unallocated_max", "solve_time_ms_mean", "iterations_mean")


def pareto_mask(x, y) -> np.ndarray:
    """Rows not dominated in (x, y), both minimised (NaN rows are never on the front)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y)
    mask = np.zeros(len(x), bool)
    idx = np.flatnonzero(ok)
    for i in idx:
        dominated = np.any((x[idx] <= x[i]) & (y[idx] <= y[i]) & ((x[idx] < x[i]) | (y[idx] < y[i])))
        mask[i] = not dominated
    return mask


def varied_keys(spec, df) -> list:
    return [k for k in spec.swept_keys if k in df.columns and df[k].astype(str).nunique() > 1]


def _fmt(v) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if isinstance(v, (float, np.floating)):
        return f"{v:.4g}"
    return str(v)


def summary_table(spec, df, outcome=None, limit: int = 30) -> str:
    keys = varied_keys(spec, df)
    ok = df[df["error"].isna()] if "error" in df else df
    bad = df[df["error"].notna()] if "error" in df else df.iloc[:0]
    lines = [f"# sweep {spec.name}", ""]
    if outcome is not None:
        rate = outcome.ran / outcome.wall_s if outcome.wall_s > 0 else float("nan")
        lines += [f"{outcome.total} tasks: {outcome.skipped} already done, {outcome.ran} run in "
                  f"{outcome.wall_s:.1f} s ({rate:.2f} tasks/s) on {outcome.workers} worker(s), "
                  f"{outcome.batches} batches of <= {outcome.batch_size}; {len(bad)} failed.", ""]
    if len(ok):
        front = pareto_mask(ok["energy_total_J"], ok["util_peak"])
        ok = ok.assign(pareto=front).sort_values("energy_total_J")
        cols = keys + [m for m in SUMMARY_METRICS if m in ok.columns]
        lines += [f"Successful rows (cheapest {min(limit, len(ok))} of {len(ok)}; * = on the Pareto front of "
                  "energy and peak utilisation):", "",
                  "| | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
        for _, r in ok.head(limit).iterrows():
            lines.append(f"| {'*' if r['pareto'] else ''} | " + " | ".join(_fmt(r[c]) for c in cols) + " |")
        lines.append("")
    if len(bad):
        lines += [f"Failed rows ({len(bad)}):", "", "| task_id | " + " | ".join(keys) + " | error |",
                  "|---|" + "---|" * (len(keys) + 1)]
        for _, r in bad.head(limit).iterrows():
            err = str(r["error"]).replace("|", "/").replace("\n", " ")[:160]
            lines.append(f"| {r['task_id']} | " + " | ".join(_fmt(r[c]) for c in keys) + f" | {err} |")
        lines.append("")
    return "\n".join(lines)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def pareto_figure(df, path: str, title: str = "") -> None:
    plt = _plt()
    ok = df[df["error"].isna()] if "error" in df else df
    x, y = ok["util_peak"].to_numpy(float), ok["energy_total_J"].to_numpy(float)
    front = pareto_mask(y, x)
    fig, ax = plt.subplots(figsize=(6, 4.2))
    ax.scatter(x[~front], y[~front], s=14, color="tab:blue", alpha=0.7, label="design")
    order = np.argsort(x[front])
    ax.plot(x[front][order], y[front][order], "o-", color="tab:red", ms=5, lw=1.2, label="Pareto front")
    if len(y) and np.nanmin(y) > 0 and np.nanmax(y) / np.nanmin(y) > 20:
        ax.set_yscale("log")
    ax.set_xlabel("peak torque-limit utilisation |tau| / limit")
    ax.set_ylabel("total exact energy [J]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title or "energy against peak utilisation", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def heatmap_figure(df, a: str, b: str, metric: str, path: str) -> None:
    import pandas as pd

    plt = _plt()
    ok = df[df["error"].isna()] if "error" in df else df
    table = pd.pivot_table(ok, values=metric, index=b, columns=a, aggfunc="mean")
    fig, ax = plt.subplots(figsize=(1.2 * max(4, table.shape[1]) + 1.5, 0.6 * max(4, table.shape[0]) + 1.2))
    im = ax.imshow(table.to_numpy(float), origin="lower", aspect="auto", cmap="viridis")
    ax.set_xticks(range(table.shape[1]), [_fmt(v) for v in table.columns], fontsize=8, rotation=30)
    ax.set_yticks(range(table.shape[0]), [_fmt(v) for v in table.index], fontsize=8)
    for i in range(table.shape[0]):
        for j in range(table.shape[1]):
            v = table.iat[i, j]
            if np.isfinite(v):
                ax.text(j, i, f"{v:.3g}", ha="center", va="center", fontsize=7, color="w")
    ax.set_xlabel(a)
    ax.set_ylabel(b)
    fig.colorbar(im, ax=ax, label=metric + (" (mean over the other parameters)" if len(ok) > table.size else ""))
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def write_report(out, spec, tasks, df, outcome=None, plots=True, heatmap=None, metric=None) -> str:
    text = summary_table(spec, df, outcome)
    figures = []
    if plots and "energy_total_J" in df and df["energy_total_J"].notna().any():
        pareto_figure(df, os.path.join(out, "pareto.png"), f"sweep {spec.name}")
        figures.append("pareto.png")
        keys = heatmap or spec.report.get("heatmap") or varied_keys(spec, df)[:2]
        m = metric or spec.report.get("metric", "energy_total_J")
        if len(keys) >= 2 and all(k in df.columns for k in keys[:2]):
            heatmap_figure(df, keys[0], keys[1], m, os.path.join(out, "heatmap.png"))
            figures.append("heatmap.png")
    if spec.report.get("kind") == "sensitivity":
        from studies import sensitivity

        study = sensitivity_study(tasks, df, spec.report.get("names"))
        with open(os.path.join(out, "sensitivity.json"), "w") as fh:
            json.dump({"sweeps": study}, fh, indent=1)
        with open(os.path.join(out, "sensitivity.md"), "w") as fh:
            fh.write(sensitivity.markdown(study, [], []))
        if plots:
            sensitivity.figure(study, os.path.join(out, "sensitivity.png"))
            figures.append("sensitivity.png")
    if figures:
        text += "\nFigures: " + ", ".join(figures) + "\n"
    with open(os.path.join(out, "summary.md"), "w") as fh:
        fh.write(text)
    return text


# --- the sensitivity study from sweep rows -----------------------------------------------------------
DEFAULT_NAMES = {"paper": "paper_gpm", "energy": "energy_optimum"}


def sensitivity_study(tasks, df, names=None) -> dict:
    """{part: [{"value": v, "scheme1_total_J", ..., "paper_gpm": {...}, "energy_optimum": {...}}]} as
    studies.sensitivity.sweep() returns it, from rows that carry the scheme1/scheme2 references."""
    names = names or DEFAULT_NAMES
    rows = {r["task_id"]: r for r in df.to_dict("records")}
    study: dict = {}
    for t in tasks:
        r = rows.get(t.task_id)
        if r is None:
            continue
        for part, point in t.labels:
            (value,) = point.values() if len(point) == 1 else (None,)
            pts = study.setdefault(part, {})
            pt = pts.setdefault(value, {"value": value})
            if r.get("error") is None or (isinstance(r.get("error"), float) and math.isnan(r["error"])):
                pt.update({"scheme1_total_J": r["scheme1_energy_total_J"],
                           "scheme1_loss_J": r["scheme1_energy_loss_J"],
                           "scheme2_total_J": r["scheme2_energy_total_J"], "duration_s": r["duration_s"],
                           "scheme_steps_over_limit": int(max(r["scheme1_steps_over_limit"],
                                                              r["scheme2_steps_over_limit"]))})
                ref_pos = max(r["scheme1_peak_positive_torque"], r["scheme2_peak_positive_torque"])
                ref_neg = max(abs(r["scheme1_peak_negative_torque"]), abs(r["scheme2_peak_negative_torque"]))
                name = names.get(r["criterion"], r["criterion"])
                pt[name] = {
                    "total_J": r["energy_total_J"],
                    "saving_vs_scheme2_percent": 100.0 * (1 - r["energy_total_J"] / r["scheme2_energy_total_J"]),
                    "peak_positive_reduction_percent": 100.0 * (1 - r["peak_positive_torque"] / ref_pos),
                    "peak_negative_reduction_percent": 100.0 * (1 - abs(r["peak_negative_torque"]) / ref_neg),
                    "steps_over_limit": int(r["steps_over_limit"]),
                    "steps_saturated": int(r["steps_saturated"]),
                }
    return {p: [pts[v] for v in sorted(pts, key=lambda x: (x is None, x))] for p, pts in study.items()}
