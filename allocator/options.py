"""The options of an allocation (docs/spec.md section 7: keyword arguments in Python, `options` in a request): each
option's check, defined once, and `make_options`, which turns keyword arguments into a checked `Options`.
Errors name the option (`options.delta`)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import fields
from typing import Any

import numpy as np

from .errors import AllocationInputError
from .problem import PRECONDITIONERS, SATURATION_MODES, STARTS, Options
from .validation import MAX_ITERATION_CAP, MAX_MAGNITUDE, MAX_SMOOTHING, MIN_SMOOTHING, bounded_vector, number

OPTION_NAMES = tuple(f.name for f in fields(Options))
DEFAULT_OPTIONS = Options()  # immutable (frozen; numbers, strings, tuples): shared by calls without options
START_NAMES = tuple(STARTS)


def _positive(v: object, key: str) -> float:
    return number(v, f"options.{key}", low=0.0, high=MAX_MAGNITUDE, low_open=True)


def _delta(v: object, key: str) -> float:
    d = number(v, "options.delta", low=0.0, high=MAX_SMOOTHING)
    if 0 < d < MIN_SMOOTHING:
        raise AllocationInputError("options.delta", f"must be 0 (exact) or at least {MIN_SMOOTHING:g} N m, got {d:g}")
    return d


def _max_iterations(v: object, key: str) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 1 <= v <= MAX_ITERATION_CAP:
        raise AllocationInputError("options.max_iterations", f"must be an integer from 1 to {MAX_ITERATION_CAP}, "
                                   f"got {v!r}")
    return int(v)


def _start(v: object, key: str) -> str:
    if v not in STARTS:
        raise AllocationInputError("options.start", f"unknown start {v!r}; starts: {list(STARTS)}")
    return str(v)


def _preconditioner(v: object, key: str) -> str:
    if v not in PRECONDITIONERS:
        raise AllocationInputError("options.preconditioner",
                                   f"unknown preconditioner {v!r}; preconditioners: {list(PRECONDITIONERS)}")
    return str(v)


def _weights(v: object, key: str) -> tuple:
    if isinstance(v, (str, bytes, Mapping)) or not isinstance(v, (Sequence, np.ndarray)):
        raise AllocationInputError("options.weights", f"must be a list of numbers (one per joint), got {v!r}")
    w = bounded_vector(v, len(v), "options.weights")
    if np.any(w <= 0):
        raise AllocationInputError("options.weights", "weights must be > 0")
    return tuple(float(x) for x in w)


def _saturation(v: object, key: str) -> str:
    if v not in SATURATION_MODES:
        raise AllocationInputError("options.saturation", f"unknown mode {v!r}; modes: {list(SATURATION_MODES)}")
    return str(v)


def _wrench_weights(v: object, key: str) -> tuple:
    if isinstance(v, (str, bytes, Mapping)) or not isinstance(v, (Sequence, np.ndarray)):
        raise AllocationInputError("options.wrench_weights", f"must be 3 numbers (w_x, w_y, w_z), got {v!r}")
    w = bounded_vector(v, 3, "options.wrench_weights")
    if np.any(w <= 0):
        raise AllocationInputError("options.wrench_weights", "weights must be > 0")
    return tuple(float(x) for x in w)


MAX_POLYGON_SIDES = 1024


def _polygon_sides(v: object, key: str) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 3 <= v <= MAX_POLYGON_SIDES:
        raise AllocationInputError("options.polygon_sides", f"must be an integer from 3 to {MAX_POLYGON_SIDES}, "
                                   f"got {v!r}")
    return int(v)


def _solver(v: object, key: str) -> str:
    if not isinstance(v, str) or not v.strip():
        raise AllocationInputError("options.solver", f"must be a solver name, got {v!r}")
    return v


# each option's check, defined once (the service's schema states the same bounds)
OPTION_CHECKS = {"delta": _delta, "tolerance": _positive, "max_iterations": _max_iterations,
                 "time_limit": _positive, "weights": _weights, "zone_weight": _positive, "start": _start,
                 "preconditioner": _preconditioner, "solver": _solver, "saturation": _saturation,
                 "wrench_weights": _wrench_weights, "polygon_sides": _polygon_sides}


def make_options(**options: object) -> Options:
    """Options from keyword arguments; unknown names and bad values raise errors naming them."""
    if not options:
        return DEFAULT_OPTIONS
    unknown = set(options) - set(OPTION_NAMES)
    if unknown:
        raise AllocationInputError(f"options.{sorted(unknown)[0]}", f"unknown option; options: {list(OPTION_NAMES)}")
    checked: dict[str, Any] = {k: OPTION_CHECKS[k](v, k) for k, v in options.items() if v is not None}
    return Options(**checked)
