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


# readable axis labels of the usual sweep keys and metrics (unit in brackets); others: label()
LABELS = {"speed": "speed factor k (t -> k t)", "energy_total_J": "total exact energy [J]",
          "energy_loss_J": "motor loss [J]", "energy_output_J": "mechanical output [J]",
          "util_peak": "peak torque-limit utilisation |tau| / limit", "delta": "smoothing width delta [N m]"}
UNITS = {"x": "m", "y": "m", "radius": "m", "offset": "m", "mass": "kg", "inertia": "kg m^2", "com_height": "m",
         "rolling_torque": "N m", "steering_torque": "N m", "mu": "-"}
NAMES = {"offset": "caster offset b", "radius": "wheel radius r"}


def label(key: str) -> str:
    """An axis label for a sweep key or metric: 'robot.wheels[*].offset' -> 'caster offset b, every wheel [m]'."""
    if key in LABELS:
        return LABELS[key]
    last = key.rsplit(".", 1)[-1]
    where = key[:-len(last)].rstrip(".").removeprefix("robot.").replace("wheels[*]", "every wheel")
    name = NAMES.get(last, last.replace("_", " "))
    unit = UNITS.get(last) or next((u for s, u in (("_J", "J"), ("_W", "W"), ("_ms", "ms"), ("_s", "s"))
                                    if key.endswith(s)), None)
    return f"{name}{', ' + where if where else ''}" + (f" [{unit}]" if unit else "")


GROUP_KEYS = ("mission", "scenario", "trajectory", "speed")  # what a Pareto plot must tell apart


def pareto_figure(df, path: str, title: str = "") -> None:
    plt = _plt()
    ok = df[df["error"].isna()] if "error" in df else df
    group = next((k for k in GROUP_KEYS if k in ok and ok[k].nunique() > 1), None)
    groups = [(None, ok)] if group is None else [(v, ok[ok[group] == v]) for v in sorted(ok[group].unique())]
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    colors = plt.get_cmap("tab10").colors
    ally = ok["energy_total_J"].to_numpy(float)
    for k, (value, part) in enumerate(groups):
        x, y = part["util_peak"].to_numpy(float), part["energy_total_J"].to_numpy(float)
        front = pareto_mask(y, x)  # each mission's own front: designs are compared within a mission
        c = colors[k % len(colors)]
        name = "" if group is None else f"{'k' if group == 'speed' else group} = {_fmt(value)}: "
        ax.scatter(x[~front], y[~front], s=14, color=c, alpha=0.5, label=f"{name}design")
        order = np.argsort(x[front])
        ax.plot(x[front][order], y[front][order], "o-", color=c if group else "tab:red", ms=5, lw=1.2,
                label=f"{name}Pareto front")
    if len(ally) and np.nanmin(ally) > 0 and np.nanmax(ally) / np.nanmin(ally) > 20:
        ax.set_yscale("log")
    ax.set_xlabel(label("util_peak") + " [-]")
    ax.set_ylabel(label("energy_total_J"))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(title or "energy against peak utilisation" + (f", per {group}" if group else ""), fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def heatmap_figure(df, a: str, b: str, metric: str, path: str) -> None:
    import pandas as pd

    plt = _plt()
    ok = df[df["error"].isna()] if "error" in df else df
    table = pd.pivot_table(ok, values=metric, index=b, columns=a, aggfunc="mean")
    fig, ax = plt.subplots(figsize=(1.2 * max(4, table.shape[1]) + 2.5, 0.6 * max(4, table.shape[0]) + 1.6))
    im = ax.imshow(table.to_numpy(float), origin="lower", aspect="auto", cmap="viridis")
    ax.set_xticks(range(table.shape[1]), [_fmt(v) for v in table.columns], fontsize=8, rotation=30)
    ax.set_yticks(range(table.shape[0]), [_fmt(v) for v in table.index], fontsize=8)
    for i in range(table.shape[0]):
        for j in range(table.shape[1]):
            v = table.iat[i, j]
            if np.isfinite(v):
                ax.text(j, i, f"{v:.3g}", ha="center", va="center", fontsize=7, color="w")
    ax.set_xlabel(label(a))
    ax.set_ylabel(label(b))
    mean = "\n(mean over the other parameters)" if len(ok) > table.size else ""
    fig.colorbar(im, ax=ax).set_label(label(metric) + mean, fontsize=8)
    ax.set_title(f"{label(metric).split(' [')[0]} by {NAMES.get(a.rsplit('.', 1)[-1], a)} and "
                 f"{NAMES.get(b.rsplit('.', 1)[-1], b)}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90, bbox_inches="tight")
    plt.close(fig)


def write_report(out, spec, tasks, df, outcome=None, plots=True, heatmap=None, metric=None, results_dir=None,
                 figure=None) -> str:
    """summary.md, pareto.png and heatmap.png into out; for `[report] kind = "sensitivity"` also
    sensitivity.md / .json (into results_dir, default out) and the study's figure (figure, default
    results_dir/sensitivity.png). Returns the summary's text."""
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
        written = write_sensitivity(out, spec, tasks, df, results_dir=results_dir, figure=figure, plots=plots)
        figures += [os.path.relpath(f, out) for f in written["figures"]]
    if figures:
        text += "\nFigures: " + ", ".join(figures) + "\n"
    with open(os.path.join(out, "summary.md"), "w") as fh:
        fh.write(text)
    return text


# --- `pcw-allocator sweep-report DIR`: the report again from the stored rows ----------------------------------
def configure(parser) -> None:
    parser.add_argument("out", help="a sweep's result directory (pcw-allocator sweep SPEC --out DIR)")
    parser.add_argument("--spec", default=None,
                        help="the sweep file for the report's settings (default: the one recorded in DIR/tasks.json "
                             "as it is now, else the text recorded there)")
    parser.add_argument("--to", default=None, metavar="RESULTS_DIR",
                        help="where sensitivity.md and sensitivity.json go (default: DIR)")
    parser.add_argument("--figure", default=None,
                        help="the sensitivity figure's path (default: RESULTS_DIR/sensitivity.png)")
    parser.add_argument("--heatmap", default=None, metavar="A,B", help="the heat map's two parameters")
    parser.add_argument("--metric", default=None, help="the heat map's metric (default energy_total_J)")
    parser.add_argument("--no-plots", action="store_true", help="skip the figures")
    parser.add_argument("--update-docs", action="store_true",
                        help="the sensitivity sweep's record into the source checkout's docs: "
                             "docs/results/sensitivity.{md,json} and docs/figures/reproduction_sensitivity.png "
                             "(as --to and --figure)")


def load_sweep(out: str, spec_path: str | None = None):
    """(spec, tasks, rows) of a sweep directory, from its tasks.json and Parquet parts (nothing is run). The
    tasks carry their ids, columns and (part, point) labels; their resolved parameters stay in the rows'
    params_json. The spec (for its name and [report]) is spec_path, else the sweep file recorded in
    tasks.json if it still exists, else the text recorded there."""
    from studies.sweep_spec import Task, load_spec, parse_spec
    from studies.sweep_store import Store

    store = Store(out)
    if not os.path.exists(os.path.join(out, "tasks.json")):
        raise FileNotFoundError(f"{out}: no tasks.json (not a sweep directory)")
    doc = store.tasks()
    recorded = doc.get("spec_path")
    if spec_path is None and recorded and os.path.exists(recorded):
        spec_path = recorded  # the file as it is now: its [report] may have changed since the sweep ran
    spec = load_spec(spec_path) if spec_path else parse_spec(doc["spec"], recorded)
    tasks = [Task(t["task_id"], {}, t["columns"], [(lab["part"], lab["point"]) for lab in t["labels"]])
             for t in doc["tasks"]]
    return spec, tasks, store.read()


def run(args) -> int:
    from studies.sweep_store import Store

    spec, tasks, df = load_sweep(args.out, args.spec)
    if not len(df):
        raise ValueError(f"{args.out}: no rows yet")
    missing = len({t.task_id for t in tasks} - set(df["task_id"]))
    if args.update_docs:
        from studies import outputs

        outputs.refuse_partial(args, f"{missing} tasks without a row" if missing else None)
        args.to, args.figure = (str(outputs.docs_path("results")),
                                str(outputs.docs_path("figures", "reproduction_sensitivity.png")))
    Store(args.out).write_results(df)
    text = write_report(args.out, spec, tasks, df, plots=not args.no_plots,
                        heatmap=args.heatmap.split(",") if args.heatmap else None, metric=args.metric,
                        results_dir=args.to, figure=args.figure)
    print(text)
    if missing:
        print(f"note: {missing} of {len(tasks)} tasks have no row yet (re-run the sweep with the same --out)")
    return 0


# --- the sensitivity study from sweep rows -----------------------------------------------------------
DEFAULT_NAMES = {"paper": "paper_gpm", "energy": "energy_optimum"}
EXTRA_SECTIONS = ("calibration_target_J", "calibrations", "predictions", "table3")
# a difference "beyond rounding" (the record compared against has the same definitions)
ENERGY_RTOL = 1e-6
PERCENT_ATOL = 1e-3


def _spec_relative(spec, path):
    if path is None or os.path.isabs(path) or not spec.path:
        return path
    return os.path.join(os.path.dirname(os.path.abspath(spec.path)), path)


def write_sensitivity(out, spec, tasks, df, results_dir=None, figure=None, plots=True) -> dict:
    """The sensitivity study's sensitivity.json, sensitivity.md and figure from the sweep's rows.

    `[report]` of the sweep file may name (relative to it) `extras`: a sensitivity.json whose sections that
    are not sweeps (the calibration, the predictions, Table 3: bisections and per-start runs, from
    `pcw-allocator reproduce --sensitivity-only`) are carried over; `compare`: a previous record, compared
    point by point (differences beyond rounding listed in the markdown); `notes`: a markdown file appended."""
    from studies import sensitivity

    results_dir = results_dir or out
    os.makedirs(results_dir, exist_ok=True)
    rep = spec.report
    study = sensitivity_study(tasks, df, rep.get("names"))
    extras_path = _spec_relative(spec, rep.get("extras"))
    extras = {}
    if extras_path:
        with open(extras_path) as fh:
            extras = {k: v for k, v in json.load(fh).items() if k in EXTRA_SECTIONS}
    errors = int(df["error"].notna().sum()) if "error" in df else 0
    res = {"sweeps": study,
           "ranges": {p: {"values": sensitivity.SWEEPS[p][0], "unit": sensitivity.SWEEPS[p][1],
                          "why": sensitivity.SWEEPS[p][2]} for p in study if p in sensitivity.SWEEPS},
           "source": {"sweep": spec.name, "spec": spec.path, "tasks": len(tasks), "rows": int(len(df)),
                      "failed": errors, "extras_from": extras_path and os.path.relpath(extras_path),
                      "extras_sections": sorted(extras)},
           "table3": extras.get("table3", []), "calibration_target_J": extras.get("calibration_target_J"),
           "calibrations": extras.get("calibrations", []), "predictions": extras.get("predictions", []),
           "paper": sensitivity.PAPER, "duration": spec.base.get("duration")}
    compare_path = _spec_relative(spec, rep.get("compare"))
    comparison = None
    if compare_path:
        with open(compare_path) as fh:
            comparison = compare_studies(study, json.load(fh)["sweeps"])
        res["comparison"] = {"against": os.path.relpath(compare_path), **comparison}
    figures = []
    if plots:
        fig = figure or os.path.join(results_dir, "sensitivity.png")
        sensitivity.figure(study, fig)
        figures.append(fig)
    with open(os.path.join(results_dir, "sensitivity.json"), "w") as fh:
        json.dump(res, fh, indent=1)
    text = sensitivity_markdown(spec, res, comparison)
    notes = _spec_relative(spec, rep.get("notes"))
    if notes:
        with open(notes) as fh:
            text += "\n" + fh.read()
    with open(os.path.join(results_dir, "sensitivity.md"), "w") as fh:
        fh.write(text)
    return {"json": res, "markdown": text, "figures": figures}


def sensitivity_markdown(spec, res, comparison=None) -> str:
    from studies import sensitivity

    src = res["source"]
    lines = [f"Generated from the rows of `pcw-allocator sweep {src['spec']} --out DIR` ({src['tasks']} tasks, "
             f"{src['rows']} rows, {src['failed']} failed) by `pcw-allocator sweep-report DIR` "
             "(docs/reproduction.md, \"The study as a sweep\").", ""]
    if src["extras_sections"]:
        lines += [f"The calibration, the predictions and Table 3 are not sweeps; they are carried over from "
                  f"`{src['extras_from']}` (`pcw-allocator reproduce --sensitivity-only`).", ""]
    text = "\n".join(lines) + "\n" + sensitivity.markdown(res["sweeps"], res["calibrations"], res["predictions"],
                                                          res["table3"])
    if comparison is not None:
        text += "\n" + comparison_markdown(res["comparison"]["against"], comparison)
    return text


# (key in a point, label, kind) of what the comparison looks at; kind: energy (relative), percent (absolute
# points), count (exact)
COMPARED = (("scheme1_total_J", "Scheme 1 total [J]", "energy"), ("scheme1_loss_J", "Scheme 1 loss [J]", "energy"),
            ("scheme2_total_J", "Scheme 2 total [J]", "energy"),
            ("scheme_steps_over_limit", "schemes' steps over limit", "count"))
COMPARED_OPT = (("total_J", "total [J]", "energy"), ("saving_vs_scheme2_percent", "saving vs S2 [%]", "percent"),
                ("peak_positive_reduction_percent", "peak+ red. [%]", "percent"),
                ("peak_negative_reduction_percent", "peak- red. [%]", "percent"),
                ("steps_over_limit", "steps over limit", "count"))


def compare_studies(new: dict, old: dict) -> dict:
    """Point by point: the largest differences of each kind and every difference beyond rounding
    (energies > ENERGY_RTOL relative, percentages > PERCENT_ATOL points, counts unequal)."""
    worst = {"energy": 0.0, "percent": 0.0, "count": 0}
    beyond, points, missing = [], 0, []
    for part, pts in old.items():
        have = {pt["value"]: pt for pt in new.get(part, [])}
        for o in pts:
            n = have.get(o["value"])
            if n is None:
                missing.append([part, o["value"]])
                continue
            points += 1
            pairs = [(k, lab, kind, n.get(k), o.get(k)) for k, lab, kind in COMPARED]
            for opt in ("paper_gpm", "energy_optimum"):
                pairs += [(f"{opt}.{k}", f"{opt} {lab}", kind, (n.get(opt) or {}).get(k), (o.get(opt) or {}).get(k))
                          for k, lab, kind in COMPARED_OPT]
            for key, lab, kind, a, b in pairs:
                if a is None or b is None:
                    continue
                if kind == "energy":
                    d = abs(a - b) / max(abs(b), 1e-300)
                    off = d > ENERGY_RTOL
                elif kind == "percent":
                    d = abs(a - b)
                    off = d > PERCENT_ATOL
                else:
                    d = abs(int(a) - int(b))
                    off = d != 0
                worst[kind] = max(worst[kind], d)
                if off:
                    beyond.append({"part": part, "value": o["value"], "quantity": key, "label": lab,
                                   "before": b, "now": a,
                                   "difference": (a - b) / b if kind == "energy" else a - b, "kind": kind})
    return {"points": points, "missing": missing, "max_energy_rel": worst["energy"],
            "max_percent_abs": worst["percent"], "max_count_abs": worst["count"], "beyond_rounding": beyond}


def comparison_markdown(against, c) -> str:
    lines = [f"Against the previous record (`{against}`), point by point: {c['points']} points; largest "
             f"differences: energies {c['max_energy_rel']:.1e} relative, percentages {c['max_percent_abs']:.1e} "
             f"points, step counts {c['max_count_abs']}."]
    if c["missing"]:
        lines[0] += f" Not in the sweep: {', '.join(f'{p} = {v:g}' for p, v in c['missing'])}."
    if c["beyond_rounding"]:
        lines += ["", f"Differences beyond rounding (energies > {ENERGY_RTOL:g} relative, percentages > "
                      f"{PERCENT_ATOL:g} points, counts unequal):", "",
                  "| parameter | value | quantity | before | now | difference |", "|---|---|---|---|---|---|"]
        for d in c["beyond_rounding"]:
            diff = f"{100 * d['difference']:+.3f} %" if d["kind"] == "energy" else f"{d['difference']:+.4g}"
            lines.append(f"| {d['part']} | {d['value']:g} | {d['label']} | {d['before']:.6g} | {d['now']:.6g} | "
                         f"{diff} |")
    else:
        lines += ["", "No difference beyond rounding."]
    return "\n".join(lines) + "\n"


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
                                                              r["scheme2_steps_over_limit"])),
                           "scheme1_peak_abs_torque": max(r["scheme1_peak_positive_torque"],
                                                          -r["scheme1_peak_negative_torque"])})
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
                pt.setdefault("saturated_steps", {})[name] = int(r["steps_saturated"])
                if r.get("steps_unconverged") is not None and r["steps_unconverged"] == r["steps_unconverged"]:
                    pt[name]["steps_unconverged"] = int(r["steps_unconverged"])  # stopped at the iteration cap
    return {p: [pts[v] for v in sorted(pts, key=lambda x: (x is None, x))] for p, pts in study.items()}
