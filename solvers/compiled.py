"""The compiler of the kernels, defined once in allocator/compiled.py (the model's pure functions are compiled
by it too, and the model layer imports no solver); re-exported for the solvers' kernels."""

from allocator.compiled import COMPILED, DISABLE_VARIABLE, FALLBACK_MESSAGE, inline_kernel, kernel, kernel_arrays

__all__ = ["COMPILED", "DISABLE_VARIABLE", "FALLBACK_MESSAGE", "inline_kernel", "kernel", "kernel_arrays"]
