"""The sweep's result store: one Parquet part file per completed batch plus a manifest, merged on read.

A part is written to a temporary name and renamed (atomic on POSIX), then listed in manifest.jsonl, so a
sweep interrupted at any point leaves only complete parts. Reading concatenates every part (listed or not)
in the order written and keeps the last row per task_id, so a task that was written twice (a retried failure,
or a batch recomputed after its first result was already stored) is counted once.
"""

from __future__ import annotations

import json
import os
import time

PARTS = "parts"
MANIFEST = "manifest.jsonl"
TASKS = "tasks.json"
RESULTS = "results.parquet"


class Store:
    def __init__(self, out: str):
        self.out = out
        self.parts_dir = os.path.join(out, PARTS)
        os.makedirs(self.parts_dir, exist_ok=True)
        self._seq = 0

    # --- writing ------------------------------------------------------------------------------------
    def write_tasks(self, spec, tasks) -> None:
        doc = {"name": spec.name, "spec_path": spec.path, "spec": spec.raw, "swept": spec.swept_keys,
               "tasks": [{"task_id": t.task_id, "columns": t.columns,
                          "labels": [{"part": p, "point": pt} for p, pt in t.labels]} for t in tasks]}
        tmp = os.path.join(self.out, TASKS + ".tmp")
        with open(tmp, "w") as fh:
            json.dump(doc, fh, indent=1, default=str)
        os.replace(tmp, os.path.join(self.out, TASKS))

    def write_part(self, rows: list) -> str:
        """Write one batch's rows as a part file and list it in the manifest; returns the part's name."""
        import pandas as pd

        self._seq += 1
        name = f"part-{time.time_ns():020d}-{os.getpid()}-{self._seq:05d}.parquet"
        df = pd.DataFrame(rows)
        for c in df.columns:  # parameter columns may mix numbers and JSON text across rows: keep them as text
            if df[c].dtype == object and df[c].map(type).nunique() > 1 and c not in ("error", "traceback"):
                df[c] = df[c].map(lambda v: None if v is None else (v if isinstance(v, str) else json.dumps(v)))
        tmp = os.path.join(self.parts_dir, "." + name + ".tmp")
        df.to_parquet(tmp, index=False)
        os.replace(tmp, os.path.join(self.parts_dir, name))
        with open(os.path.join(self.out, MANIFEST), "a") as fh:
            fh.write(json.dumps({"part": name, "rows": len(rows), "task_ids": [r["task_id"] for r in rows],
                                 "failed": sum(r.get("error") is not None for r in rows)}) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        return name

    # --- reading ------------------------------------------------------------------------------------
    def part_files(self) -> list:
        return sorted(f for f in os.listdir(self.parts_dir) if f.startswith("part-") and f.endswith(".parquet"))

    def read(self, raw: bool = False):
        """Every stored row, one per task_id (the last written wins); raw=True keeps duplicates."""
        import pandas as pd

        files = self.part_files()
        if not files:
            return pd.DataFrame(columns=["task_id", "error"])
        frames = [pd.read_parquet(os.path.join(self.parts_dir, f)) for f in files]
        frames = [f for f in frames if len(f)]
        df = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(columns=["task_id", "error"])
        if not raw:
            df = df.drop_duplicates("task_id", keep="last").reset_index(drop=True)
        return df

    def done_ids(self, include_failed: bool = True) -> set:
        df = self.read()
        if not len(df):
            return set()
        if not include_failed:
            df = df[df["error"].isna()]
        return set(df["task_id"])

    def tasks(self) -> dict:
        with open(os.path.join(self.out, TASKS)) as fh:
            return json.load(fh)

    def write_results(self, df) -> str:
        """The merged table (results.parquet) for convenience; the parts stay the source of truth."""
        path = os.path.join(self.out, RESULTS)
        tmp = path + ".tmp"
        df = df.copy()
        for c in df.columns:
            if df[c].dtype == object and df[c].dropna().map(type).nunique() > 1:
                df[c] = df[c].map(lambda v: None if v is None or v != v else str(v))
        df.to_parquet(tmp, index=False)
        os.replace(tmp, path)
        return path


def read_results(out: str):
    """The merged rows of a sweep directory (pandas DataFrame, one row per task)."""
    return Store(out).read()
