"""The allocation behind the endpoints: JSON to `Allocator` calls and back, nothing more.

Allocators are built once per (robot, criterion, backend, options) and kept in a bounded pool
(`AllocatorPool`); a request borrows one, resets it (so that nothing of an earlier client's request is
carried over: the spec's "the service keeps no per-client state"), steps it, and gives it back. Every check is
the library's: its `AllocationInputError` names the field, and is mapped by class to a 422 naming the field
of the request; `BackendFailure` to 502; `TimeLimitReached` to 503.
"""

from __future__ import annotations

import json
import math
import threading
from collections import OrderedDict
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from pydantic_core import to_json

from allocator import (
    PRESETS,
    AllocationInputError,
    AllocationResult,
    Allocator,
    BackendFailure,
    BatchResult,
    Robot,
    TimeLimitReached,
    installed_backends,
    load_robot,
)
from allocator.interface import step_limits

from .errors import BackendError, InputError, ServiceError, TimeLimitError
from .models import AllocateRequest, BatchRequest, State, StreamConfig
from .settings import Settings

__all__ = ["AllocatorPool", "RobotCache", "allocate_one", "allocate_batch", "build_allocator", "dumps",
           "installed_backends", "step_one", "to_response"]

# the library's names of per-step arguments -> the request's
STATE_FIELDS = {"steering": "state.steering", "joint_velocity": "state.joint_velocity", "twist": "state.twist",
                "acceleration": "state.acceleration"}


class RobotCache:
    """The presets, built once per process (a Robot is immutable and shared)."""

    def __init__(self) -> None:
        self.robots: dict[str, Robot] = {name: load_robot(name) for name in PRESETS}

    def get(self, name: str) -> Robot:
        robot = self.robots.get(name)
        if robot is None:
            raise InputError("robot", f"unknown preset {name!r}; presets: {sorted(self.robots)}")
        return robot


class AllocatorPool:
    """Allocators kept between requests, keyed by (robot, criterion, backend, options), at most `capacity`
    in all (the least recently used idle ones go first). An Allocator serves one request at a time: a
    request takes one out and puts it back when done; concurrent requests with the same key get one each."""

    def __init__(self, capacity: int = 64) -> None:
        self.capacity = capacity
        self._idle: OrderedDict[tuple, list[Allocator]] = OrderedDict()
        self._count = 0  # idle Allocators held
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return self._count

    @contextmanager
    def lend(self, key: tuple, build: Callable[[], Allocator]) -> Iterator[Allocator]:
        with self._lock:
            idle = self._idle.get(key)
            alloc = idle.pop() if idle else None
            if alloc is not None:
                self._count -= 1
                if not idle:  # no empty list stays behind: the eviction below takes the oldest key's first
                    del self._idle[key]
        if alloc is None:
            alloc = build()
        ok = False
        try:
            alloc.reset()
            yield alloc
            ok = True
        finally:
            if ok:  # an Allocator whose step raised something unexpected is not reused
                self._give_back(key, alloc)

    def _give_back(self, key: tuple, alloc: Allocator) -> None:
        with self._lock:
            self._idle.setdefault(key, []).append(alloc)
            self._idle.move_to_end(key)
            self._count += 1
            while self._count > self.capacity:
                oldest, stack = next(iter(self._idle.items()))
                stack.pop(0)
                self._count -= 1
                if not stack:
                    del self._idle[oldest]


# --- errors: the library's by class ------------------------------------------------------------------------
def _request_field(field: str, prefix: str = "") -> str:
    head, dot, rest = field.partition(".")
    if head.startswith("items["):  # Allocator.step_many: items[k].<field>
        k_field = _request_field(rest)
        return f"{head}.{k_field}"
    mapped = STATE_FIELDS.get(head)
    if mapped is not None:
        return prefix + mapped + (dot + rest if dot else "")
    base = field.split("[", 1)[0]
    if base in STATE_FIELDS:  # e.g. steering[2]
        return prefix + STATE_FIELDS[base] + field[len(base):]
    return field


def service_error(exc: Exception, *, backend: str | None = None, item: int | None = None,
                  prefix: str = "") -> ServiceError:
    """The service's error for one of the library's (by class, never by parsing the message)."""
    if isinstance(exc, AllocationInputError):
        field = _request_field(exc.field, prefix)
        if item is None and field.startswith("items["):
            item = int(field[6:field.index("]")])
        return InputError(field, exc.message, item=item)
    if isinstance(exc, TimeLimitReached):
        return TimeLimitError(f"backend {exc.backend!r}: {exc.message}", backend=exc.backend, item=item)
    if isinstance(exc, BackendFailure):
        return BackendError(exc.backend, exc.message, item=item)
    raise TypeError(f"not an allocator error: {exc!r}")


# --- requests -> Allocators ---------------------------------------------------------------------------------
def resolve_robot(cache: RobotCache, ref: object) -> tuple[Robot, str]:
    """The robot of a request and its key in the pool (the preset name, or the inline description)."""
    if isinstance(ref, str):
        return cache.get(ref), ref
    desc = ref.model_dump(exclude_none=True)  # type: ignore[attr-defined]
    try:
        robot = load_robot(desc)
    except AllocationInputError as e:
        raise InputError("robot" if e.field == "robot" else f"robot.{e.field}", e.message) from None
    return robot, json.dumps(desc, sort_keys=True)


def _options(req: AllocateRequest | BatchRequest, settings: Settings) -> dict:
    """The request's options (the server's cap is not one of them: it is each step's time budget, which
    starts when the request arrives, api/admission.py)."""
    return {} if req.options is None else req.options.model_dump(exclude_none=True)


def backend_of(req: AllocateRequest | BatchRequest, settings: Settings) -> str:
    """The request's backend; absent (null) means the server's default, an empty name is an error."""
    return settings.default_backend if req.backend is None else req.backend


def allocator_args(req: AllocateRequest | BatchRequest | StreamConfig, cache: RobotCache,
                   settings: Settings) -> tuple[Robot, tuple, str, str, dict, list[int] | None]:
    """What an Allocator is built from (robot, criterion, backend, options, the server's defaults and
    caps applied; failed joints) and its key in the pool."""
    robot, robot_key = resolve_robot(cache, req.robot)
    criterion = settings.default_criterion if req.criterion is None else req.criterion
    backend = backend_of(req, settings)
    opts = _options(req, settings)
    failed = req.failed_joints
    key = (robot_key, criterion, backend, json.dumps(opts, sort_keys=True) if opts else "", tuple(failed or ()))
    return robot, key, criterion, backend, opts, failed


def build_allocator(req: StreamConfig, cache: RobotCache, settings: Settings) -> Allocator:
    """A new Allocator of its own (a stream connection's: not from the pool, warm start carried between
    its steps). Its time limit is each step's budget (`step_one`: the whole solve-time cap), or the
    configuration's own when shorter: the options every step would be solved with, set once, so that a step
    does not copy them (Allocator.step replaces the time limit only when it is given a shorter one)."""
    robot, _, criterion, backend, opts, failed = allocator_args(req, cache, settings)
    budget = backend_budget(settings.solve_time_limit)
    opts["time_limit"] = min(opts.get("time_limit", budget), budget)
    try:
        alloc = Allocator(robot, criterion, backend, failed_joints=failed, **opts)
        if req.limits is not None:  # every step would use them: checked now (lengths, lower <= upper), once
            step_limits(alloc.robot, _limits(req), None)
    except (AllocationInputError, BackendFailure) as e:
        raise service_error(e, backend=backend) from None
    return alloc


@contextmanager
def borrowed(req: AllocateRequest | BatchRequest, cache: RobotCache, pool: AllocatorPool,
             settings: Settings) -> Iterator[Allocator]:
    """The request's Allocator, borrowed from the pool (built, and so validated, on first use)."""
    robot, key, criterion, backend, opts, failed = allocator_args(req, cache, settings)
    try:
        with pool.lend(key, lambda: Allocator(robot, criterion, backend, failed_joints=failed, **opts)) as alloc:
            yield alloc
    except (AllocationInputError, BackendFailure) as e:
        raise service_error(e, backend=backend) from None


def _limits(req: AllocateRequest | BatchRequest | StreamConfig) -> tuple | None:
    return None if req.limits is None else (req.limits.lower, req.limits.upper)


def _finite(x: float | None) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def to_response(result: AllocationResult, lower: list[float], upper: list[float]) -> dict:
    """One result as the /v1/allocate response, a dict of plain JSON values (the one serialisation of
    /v1/allocate, the batch and the stream: `dumps` writes it). It holds the fields of
    `api.models.AllocateResponse` that apply to the result, in the model's order, as the model would hold
    them (tests/api/test_api_serialise.py checks it against the model), without building the model: the
    result is ours, so the model's validation of it would only cost time."""
    objective = _finite(result.objective)
    d: dict = {"torques": result.torques.tolist()}
    if result.joint_torques is not None:
        d["joint_torques"] = result.joint_torques.tolist()
    d["status"] = result.status
    if result.status == "saturated" and result.unallocated_wrench is not None:
        d["unallocated_wrench"] = [float(v) for v in result.unallocated_wrench]
    d["objective"] = objective
    d["criterion"] = result.criterion
    d["backend"] = result.backend
    d["iterations"] = None if result.iterations is None else int(result.iterations)
    d["solve_time_ms"] = float(result.solve_time_ms)
    d["wrench_residual"] = float(result.wrench_residual)
    if result.power is not None:
        pw = result.power
        d["power"] = {"output": float(pw.output), "loss": float(pw.loss), "total": float(pw.total)}
    d["optimality"] = _finite(result.optimality)
    d["converged"] = bool(result.converged)
    d["certified"] = bool(result.certified)
    d["optimality_gap"] = _finite(result.optimality_gap)
    d["limits"] = {"lower": lower, "upper": upper}
    if result.fixed_joints:
        d["fixed_joints"] = [int(j) for j in result.fixed_joints]
    if result.lost_directions is not None and len(result.lost_directions):
        d["lost_directions"] = [[float(v) for v in row] for row in result.lost_directions]
    d["joint_saturation"] = result.joint_saturation.tolist()
    if result.normal_forces is not None:
        d["traction_model"] = result.traction_model
        d["traction_exact"] = bool(result.traction_exact)
        d["polygon_sides"] = None if result.polygon_sides is None else int(result.polygon_sides)
        d["normal_forces"] = [float(v) for v in result.normal_forces]
        d["lifted_wheels"] = [int(i) for i in result.lifted_wheels]
        if result.contact_utilisation is not None:
            d["contact_utilisation"] = [float(v) for v in result.contact_utilisation]
    if result.joint_names:
        d["joint_names"] = list(result.joint_names)
    if result.warnings:
        d["warnings"] = list(result.warnings)
    notes = [result.message] if result.message else []
    if objective is None:
        notes.append(f"objective is {result.objective} (not finite): the torques touch a limit, where the "
                     f"{result.criterion} barrier is infinite")
    if notes:
        d["message"] = "; ".join(notes)
    return d


def dumps(obj: object) -> bytes:
    """Compact JSON (UTF-8) of plain values, written by pydantic's serialiser: the text pydantic wrote for
    the response models (a non-finite float as null), in a tenth of the time of `json.dumps`."""
    return to_json(obj, inf_nan_mode="null")


# a backend ends within its time limit + 10 % (docs/solvers.md, the fuzz run): what it is given is what is left
# of the cap divided by 1.1, so that an honouring backend never overruns the cap that _check_time enforces
BACKEND_OVERRUN = 0.1


def backend_budget(seconds_left: float) -> float:
    """The time limit handed to the backend when seconds_left remain of the request's solve-time cap."""
    return seconds_left / (1.0 + BACKEND_OVERRUN)


def _check_time(total_ms: float, settings: Settings, backend: str, k: int, count: int) -> None:
    """The solve-time cap: passed to the backends as options.time_limit (those that honour it stop), and
    checked here on the time actually spent, so that no backend can exceed it unnoticed."""
    cap = settings.solve_time_limit
    if total_ms > cap * 1e3:
        where = "" if count == 1 else f" after {k + 1} of {count} items"
        raise TimeLimitError(f"solving took {total_ms / 1e3:.3g} s{where}, over the solve-time cap of {cap} s "
                             f"(PCW_SOLVE_TIME_LIMIT)", backend=backend, item=None if count == 1 else k)


def batch_arrays(req: BatchRequest) -> tuple[list, list, list | None, list | None] | None:
    """(steering, wrench, joint_velocity, twist) of independent items as step_batch takes them, or None when
    the items do not fit its arrays: mixed kinds of velocity (some joint velocities, some twists, some neither),
    an acceleration (circle traction's load transfer), or a limits override (step_batch takes the robot's)."""
    states = [it.state for it in req.items]
    if req.limits is not None or any(st.acceleration is not None for st in states):
        return None
    kinds = {(st.joint_velocity is not None, st.twist is not None) for st in states}
    if len(kinds) != 1:
        return None
    with_qd, with_twist = kinds.pop()
    return ([st.steering for st in states], [it.wrench for it in req.items],
            [st.joint_velocity for st in states] if with_qd else None,
            [st.twist for st in states] if with_twist else None)


def batch_row_response(batch: BatchResult, k: int, labels: dict) -> dict:
    """Row k of a BatchResult as a /v1/allocate response (the fields of `to_response` a batch row has, in the
    model's order; each row certified as a step is, docs/api.md; the KKT measure `optimality` is not computed)."""
    objective = _finite(batch.objective[k])
    d: dict = {"torques": batch.torques[k].tolist()}
    if batch.joint_torques is not None:
        d["joint_torques"] = batch.joint_torques[k].tolist()
    status = str(batch.status[k])
    d["status"] = status
    if status == "saturated":
        d["unallocated_wrench"] = batch.unallocated_wrench[k].tolist()
    d["objective"] = objective
    d["criterion"] = batch.criterion
    d["backend"] = batch.backend
    d["iterations"] = None if batch.iterations[k] < 0 else int(batch.iterations[k])
    d["solve_time_ms"] = batch.solve_time_ms / len(batch)
    d["wrench_residual"] = float(batch.wrench_residual[k])
    if batch.power is not None:
        out, loss, total = (float(v) for v in batch.power[k])
        d["power"] = {"output": out, "loss": loss, "total": total}
    d["converged"] = True
    certified = batch.certified is not None and bool(batch.certified[k])
    d["certified"] = certified
    if certified and batch.optimality_gap is not None:
        d["optimality_gap"] = _finite(batch.optimality_gap[k])
    d["limits"] = {"lower": batch.lower[k].tolist(), "upper": batch.upper[k].tolist()}
    d["joint_saturation"] = batch.joint_saturation[k].tolist()
    d.update(labels)
    if objective is None:
        d["message"] = (f"objective is {batch.objective[k]} (not finite): the torques touch a limit, where the "
                        f"{batch.criterion} barrier is infinite")
    return d


def _check_items(alloc: Allocator, req: BatchRequest, limits: tuple | None) -> None:
    """Each item's problem built (and so validated) in turn: the first bad one raises the 422 naming it
    (`items[3].state.steering`), as Allocator.step_many does."""
    for k, it in enumerate(req.items):
        try:
            alloc.problem(it.state.steering, it.wrench, it.state.joint_velocity, twist=it.state.twist,
                          limits=limits, acceleration=it.state.acceleration)
        except AllocationInputError as e:
            raise service_error(AllocationInputError(f"items[{k}].{e.field}", e.message)) from None


def _allocate_independent(req: BatchRequest, cache: RobotCache, pool: AllocatorPool, settings: Settings,
                          budget_s: float) -> dict:
    """Independent items (`independent: true`): by Allocator.step_batch where the backend has a batch solver,
    the robot has box traction and the items fit its arrays (batch_arrays); otherwise item by item, each from
    a fresh start (the Allocator reset before each), with what is left of the budget. Either way each result is
    the one /v1/allocate gives the item alone."""
    if req.warm_start is not None:
        raise InputError("warm_start", "must be absent with independent items: no item starts from another's "
                         "torques")
    backend = backend_of(req, settings)
    count = len(req.items)
    with borrowed(req, cache, pool, settings) as alloc:
        arrays = batch_arrays(req)
        if arrays is not None and alloc.solves_batches and alloc.robot.traction_model == "box":
            steering, wrench, qd, twist = arrays
            try:
                batch = alloc.step_batch(steering, wrench, qd, twist=twist)
            except AllocationInputError as e:  # the item at fault, named as the chained path names it
                _check_items(alloc, req, None)
                raise service_error(e) from None
            except BackendFailure as e:
                raise service_error(e, backend=backend, item=getattr(e, "item", None)) from None
            _check_time(batch.solve_time_ms, settings, backend, count - 1, count)
            labels = {k: list(v) for k, v in (("joint_names", alloc.robot.joint_names),
                                              ("warnings", alloc.robot.warnings)) if v}
            out = [batch_row_response(batch, k, labels) for k in range(count)]
            return {"results": out, "solve_time_ms": batch.solve_time_ms}
        limits = _limits(req)
        total = 0.0
        out = []
        _check_items(alloc, req, limits)  # every item validated first, as the chained path does
        for k, it in enumerate(req.items):
            alloc.reset()
            left = max(budget_s - total / 1e3, 1e-9)
            try:
                r = alloc.step(it.state.steering, it.wrench, it.state.joint_velocity, twist=it.state.twist,
                               limits=limits, time_limit=left, acceleration=it.state.acceleration)
            except (AllocationInputError, BackendFailure) as e:
                raise service_error(e, backend=backend, item=k) from None
            total += r.solve_time_ms
            _check_time(total, settings, backend, k, count)
            out.append(to_response(r, r.lower.tolist(), r.upper.tolist()))
    return {"results": out, "solve_time_ms": total}


def _state_args(state: State) -> dict:
    return {"joint_velocity": state.joint_velocity, "twist": state.twist}


def _step(alloc: Allocator, state: State, wrench: list[float], limits: tuple | None,
          warm_start: list[float] | None, time_limit: float) -> AllocationResult:
    try:
        return alloc.step(state.steering, wrench, twist=state.twist, joint_velocity=state.joint_velocity,
                          limits=limits, warm_start=warm_start, time_limit=time_limit,
                          acceleration=state.acceleration)
    except (AllocationInputError, BackendFailure) as e:
        raise service_error(e, backend=alloc.backend) from None


def _respond(result: AllocationResult, settings: Settings, backend: str) -> dict:
    _check_time(result.solve_time_ms, settings, backend, 0, 1)
    return to_response(result, result.lower.tolist(), result.upper.tolist())


def step_one(alloc: Allocator, state: State, wrench: list[float], limits: tuple | None,
             warm_start: list[float] | None, settings: Settings) -> dict:
    """One step of an Allocator as the /v1/allocate response (`to_response`) (a stream's step, with the whole solve-time
    cap as its budget; /v1/allocate's is the same with a pooled Allocator)."""
    return _respond(_step(alloc, state, wrench, limits, warm_start, backend_budget(settings.solve_time_limit)),
                    settings, alloc.backend)


def allocate_one(req: AllocateRequest, cache: RobotCache, pool: AllocatorPool, settings: Settings,
                 time_left: float | None = None) -> dict:
    """One step (the response as `to_response` gives it); time_left: what is left of the request's deadline
    (default: the whole cap)."""
    budget = backend_budget(settings.solve_time_limit if time_left is None else time_left)
    with borrowed(req, cache, pool, settings) as alloc:
        result = _step(alloc, req.state, req.wrench, _limits(req), req.warm_start, budget)
    return _respond(result, settings, alloc.backend)


def allocate_batch(req: BatchRequest, cache: RobotCache, pool: AllocatorPool, settings: Settings,
                   time_left: float | None = None) -> dict:
    """Many steps in order, chained, as the batch response (`api.models.BatchResponse`'s fields, plain);
    time_left: what is left of the request's deadline."""
    budget_s = backend_budget(settings.solve_time_limit if time_left is None else time_left)
    if len(req.items) > settings.max_batch:
        raise InputError("items", f"at most {settings.max_batch} items per batch, got {len(req.items)}")
    if req.independent:
        return _allocate_independent(req, cache, pool, settings, budget_s)
    count = len(req.items)
    total = [0.0]

    def budget(k: int, result: AllocationResult) -> None:  # the items share the cap
        total[0] += result.solve_time_ms
        _check_time(total[0], settings, backend_of(req, settings), k, count)

    with borrowed(req, cache, pool, settings) as alloc:
        try:
            results = alloc.step_many([it.state.steering for it in req.items], [it.wrench for it in req.items],
                                      [it.state.joint_velocity for it in req.items],
                                      twist=[it.state.twist for it in req.items], limits=_limits(req),
                                      warm_start=req.warm_start, after_each=budget, time_limit=budget_s,
                                      acceleration=[it.state.acceleration for it in req.items])
        except (AllocationInputError, BackendFailure) as e:
            raise service_error(e, item=getattr(e, "item", None)) from None
    out = [to_response(r, r.lower.tolist(), r.upper.tolist()) for r in results]
    return {"results": out, "solve_time_ms": total[0]}
