"""Argument checks shared by the model and the allocation interface: errors name the offending field."""

from __future__ import annotations

import numpy as np


class AllocationInputError(ValueError):
    """Bad input to allocate() or a per-step model call; `field` names the offending argument."""

    def __init__(self, field: str, message: str):
        super().__init__(f"{field}: {message}")
        self.field = field


def finite_vector(values, length: int, field: str) -> np.ndarray:
    """values as a float array of shape (length,), all finite, or AllocationInputError naming field."""
    if values is None:
        raise AllocationInputError(field, "is required")
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise AllocationInputError(field, f"must be a list of {length} numbers") from None
    if arr.shape != (length,):
        raise AllocationInputError(field, f"must have {length} values, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise AllocationInputError(field, "values must be finite (no NaN or inf)")
    return arr
