"""pyinstrument profiles for `pcw-allocator bench --profile`: what runs behind a target it missed.

Each in-process target maps to the loop behind it (PROFILED); several targets can share one loop (the
osqp step is behind both `step_vs_bare_osqp` and `step_p99_osqp_ms`), which is profiled once. The HTTP
targets profile the uvicorn process itself (studies.bench_http.profile_server); a registered section's
target profiles that section's `measure(quick=True)`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from allocator import Allocator, allocate

PROFILE_INTERVAL = 0.0002  # s


MIN_PROFILE_S = 0.2  # a step loop runs at least this long (a compiled step of 20 us gives few samples otherwise)


def step_loop(paper, backend: str, steps: int) -> Callable[[], None]:
    """Allocator.step (energy) along the first `steps` states (again from the start until MIN_PROFILE_S has
    passed), one Allocator warmed up before."""
    alloc = Allocator(paper.robot, "energy", backend)
    alloc.step(**paper.state(0))

    def loop():
        start = time.perf_counter()
        while True:
            for k in range(1, min(steps, len(paper))):
                alloc.step(**paper.state(k))
            if time.perf_counter() - start >= MIN_PROFILE_S:
                return
    return loop


def allocate_loop(paper, backend: str, steps: int) -> Callable[[], None]:
    """One-shot allocate() (energy) along the first `steps` states."""
    def loop():
        for k in range(1, min(steps, len(paper))):
            allocate(paper.robot, criterion="energy", backend=backend, **paper.state(k))
    return loop


def profile(fn: Callable[[], object], label: str, profile_dir: str | None, top: int = 12) -> dict:
    """fn() under pyinstrument: the project functions with the largest cumulative share, the functions with
    the most self time, and (with profile_dir) the full text report in DIR/label.txt."""
    from pyinstrument import Profiler
    profiler = Profiler(interval=PROFILE_INTERVAL, use_timing_thread=True)  # the timer is slow on these VMs
    profiler.start()
    try:
        fn()
    finally:
        profiler.stop()
    root = profiler.last_session.root_frame()
    total = root.time if root is not None else 0.0
    own: dict[str, float] = {}
    cumulative: dict[str, float] = {}

    def walk(frame, stack):
        if frame.is_synthetic:
            return
        key = f"{frame.function} ({frame.file_path_short}:{frame.line_no})"
        own[key] = own.get(key, 0.0) + frame.time - sum(c.time for c in frame.children if not c.is_synthetic)
        if frame.is_application_code and key not in stack and "studies/bench" not in frame.file_path_short:
            cumulative[key] = cumulative.get(key, 0.0) + frame.time
        for child in frame.children:
            walk(child, stack | {key})

    if root is not None:
        walk(root, frozenset())
    if profile_dir:
        Path(profile_dir).mkdir(parents=True, exist_ok=True)
        (Path(profile_dir) / f"{label}.txt").write_text(profiler.output_text(unicode=False, color=False))

    def ranked(d):
        return [{"function": k, "seconds": v, "share": v / total if total else 0.0}
                for k, v in sorted(d.items(), key=lambda kv: -kv[1])[:top]]
    return {"label": label, "total_s": total, "cumulative": ranked(cumulative), "self_time": ranked(own)}
