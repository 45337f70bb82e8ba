"""The compiler of the control step's kernels: numba's njit with its on-disk cache, or, when numba is missing,
the same Python functions run as they are (with one warning that says so and how to install numba).

One implementation either way: a kernel is written once, in the subset of Python numba compiles, and this
module decides only whether it runs compiled."""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np

_F = TypeVar("_F", bound=Callable)

DISABLE_VARIABLE = "PCW_NO_COMPILE"  # set (to anything but "" or "0") to run the kernels as plain Python
FALLBACK_MESSAGE = ("numba is not installed: the compiled control step (the dual backend's step and the model's "
                    "kernels) runs as plain Python, about 100x slower per step (install it with "
                    "`pip install -c constraints.txt numba`, a dependency of pcw-allocator)")

numba: Any
try:  # pragma: no branch - which one depends on the environment
    import numba
except ImportError:  # the fallback: the kernels as written
    numba = None

COMPILED = numba is not None and os.environ.get(DISABLE_VARIABLE, "") in ("", "0")
if numba is None:
    warnings.warn(FALLBACK_MESSAGE, RuntimeWarning, stacklevel=2)


def kernel(function: _F) -> _F:
    """`function` compiled by numba (nopython, cached to disk beside the module, no Python objects), or
    `function` itself when numba is missing or PCW_NO_COMPILE is set. The compiled function keeps the Python
    one as `.py_func` (numba's own attribute; the fallback sets it too, so tests can compare the two)."""
    return _compiled(function, False)


def inline_kernel(function: _F) -> _F:
    """A kernel that LLVM always inlines into the kernels that call it (numba's `forceinline`): for the small
    kernels with array arguments that run in the control step's per-iteration loops. A compiled call that is
    not inlined adds 1 to every array argument's reference count on entry and subtracts it on exit, two atomic
    operations per array and call (a third of the batch's time before, docs/benchmarks.md); inlined, numba's
    reference-count pruning removes them. Otherwise exactly `kernel`."""
    return _compiled(function, True)


def _compiled(function: _F, inline: bool) -> _F:
    if not COMPILED:
        function.py_func = function  # type: ignore[attr-defined]
        return function
    compiled: _F = numba.njit(cache=True, nogil=True, forceinline=inline)(function)
    return compiled


def kernel_arrays(*arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    """The arrays as writable, contiguous float64 (as they are when they already are): the one type the kernels
    are compiled for (a read-only or strided array would cost a second compilation)."""
    return tuple(a if a.dtype == np.float64 and a.flags.c_contiguous and a.flags.writeable else np.array(a, dtype=float)
                 for a in arrays)
