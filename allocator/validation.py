"""The one validator of numbers for the model, the interface and (through the same bounds, stated in its
schema) the service: errors are AllocationInputError naming the field."""

from __future__ import annotations

import math

import numpy as np

from .errors import AllocationInputError

MAX_MAGNITUDE = 1e6  # no physical parameter, state, wrench or limit of a PCW robot is this large in SI units
MAX_SQUARED = MAX_MAGNITUDE * MAX_MAGNITUDE  # the per-step checks' sufficient test (bounded_vectors)
MAX_ITERATION_CAP = 1_000_000  # options.max_iterations at most (a safety net: gpm needs up to ~8e3)
MIN_LENGTH = 1e-4  # m: the shortest wheel radius or caster offset (1/r and 1/b enter C)
MIN_SMOOTHING = 1e-6  # N m: a smoothing width below this is numerically a kink (1/delta in the QP lifting)
MAX_SMOOTHING = 1e3  # N m: far beyond any torque limit (the criterion is then a quadratic everywhere)


def finite_vector(values, length: int, field: str) -> np.ndarray:
    """values as a float array of shape (length,), all finite, or AllocationInputError naming field."""
    if values is None:
        raise AllocationInputError(field, "is required")
    if isinstance(values, (str, bytes, dict)):
        raise AllocationInputError(field, f"must be a list of {length} numbers")
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise AllocationInputError(field, f"must be a list of {length} numbers") from None
    if arr.shape != (length,):
        raise AllocationInputError(field, f"must have {length} values, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise AllocationInputError(field, "values must be finite (no NaN or inf)")
    return arr


def _vector_of_length(values, length: int) -> np.ndarray | None:
    """values as a new float array of shape (length,) when it is a list, tuple or array that converts to one, else
    None (the quick conversion of the control-step path; finite_vector says what is wrong). A copy: a result's
    lazily computed fields (its optimality) read the step's joint velocities after the step, when the caller may
    have written its next tick's into the same array."""
    if not isinstance(values, (list, tuple, np.ndarray)):
        return None
    try:
        arr = np.array(values, dtype=float)
    except (TypeError, ValueError, OverflowError):
        return None
    return arr if arr.shape == (length,) else None


def state_row(steering, wrench, joint_velocity, n: int, m: int) -> np.ndarray | None:
    """The state of one control step, steering (n), wrench (3) and joint velocities (m: lists, tuples or arrays)
    end to end as one new float array: the compiled control step's input, whose own check bounds the values; None
    when one of them is not such a vector (the Python path's checks then name the field). One conversion for the
    whole state: three cost 8 of a 33 us step (docs/benchmarks.md)."""
    try:
        if len(steering) != n or len(wrench) != 3 or len(joint_velocity) != m:
            return None
        row = np.concatenate((steering, wrench, joint_velocity), dtype=float)  # a string or mapping: ValueError
    except (TypeError, ValueError, OverflowError):
        return None
    return row if row.shape == (n + 3 + m,) else None


def bounded_vector(values, length: int, field: str) -> np.ndarray:
    """finite_vector, and every value at most MAX_MAGNITUDE in magnitude (one reduction when all is well:
    this runs on every control step)."""
    arr = _vector_of_length(values, length)
    if arr is not None and arr @ arr <= MAX_SQUARED:  # (see bounded_vectors)
        return arr
    arr = finite_vector(values, length, field)
    big = np.flatnonzero(np.abs(arr) > MAX_MAGNITUDE)
    if big.size:
        raise AllocationInputError(f"{field}[{int(big[0])}]", f"must be at most {MAX_MAGNITUDE:g} in magnitude, "
                                   f"got {arr[big[0]]:g}")
    return arr


def bounded_vectors(*items: tuple[object, int]) -> tuple[np.ndarray, ...] | None:
    """Several (values, length) as float arrays when each is a list, tuple or array of its length and every
    value of all of them is at most MAX_MAGNITUDE in magnitude (one reduction for all of them: the state of
    every control step); None when any is not, and the caller then checks each with bounded_vector, whose
    error names the field."""
    arrays = []
    for values, length in items:
        arr = _vector_of_length(values, length)
        if arr is None:
            return None
        arrays.append(arr)
    x = np.concatenate(arrays)
    # sum x_k^2 <= MAX_MAGNITUDE^2 implies every |x_k| <= MAX_MAGNITUDE (one call; NaN and inf fail it): a
    # sufficient test, so that the rare vector it refuses whose values are all within the bound (the sum of
    # squares over the bound) is taken by the exact check one by one, which accepts it
    if not x @ x <= MAX_SQUARED:
        return None
    return tuple(arrays)


def number(value, field: str, *, low: float | None = None, high: float | None = None,
           low_open: bool = False) -> float:
    """A finite real number within [low, high] (low excluded with low_open), or AllocationInputError."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise AllocationInputError(field, f"must be a number, got {value!r}")
    try:
        v = float(value)
    except OverflowError:
        raise AllocationInputError(field, "must be finite") from None
    if not math.isfinite(v):
        raise AllocationInputError(field, f"must be finite, got {v}")
    if low is not None and (v < low or (low_open and v == low)):
        raise AllocationInputError(field, f"must be {'>' if low_open else '>='} {low:g}, got {v:g}")
    if high is not None and v > high:
        raise AllocationInputError(field, f"must be at most {high:g}, got {v:g}")
    return v
