"""Known means of the initial state and of the disturbance.

``system.x0_mean`` is an n-vector (default 0); ``system.w_mean`` is one
n-vector used at every step or a list of ``T`` of them (default 0).  They are
the deterministic parts of ``x_0`` and ``w_t``, known from t = 0; everything
else in the model keeps mean zero.  See ``docs/theory.md`` (known means).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..exceptions import DimensionError, ValidationError
from ._validate import as_number_array

__all__ = ["as_vector", "mean_sequence"]


def _array(value: Any, name: str) -> np.ndarray:
    if isinstance(value, bool):
        raise ValidationError(f"{name}: expected a number or a vector, found a boolean")
    # the same strict conversion as every matrix field: strings, booleans,
    # null and complex entries are errors naming the entry
    return np.atleast_1d(as_number_array(value, name, max_ndim=2))


def _finite(arr: np.ndarray, name: str) -> None:
    if not np.all(np.isfinite(arr)):
        bad = tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])
        where = f"{name}[{bad[0]}]" if len(bad) == 2 else name
        raise ValidationError(f"{where}: entry {bad[-1]} is not finite ({arr[bad]})")


def as_vector(value: Any, name: str, size: int) -> np.ndarray:
    """``value`` as a finite float vector of length ``size``.

    A bare number is accepted when ``size == 1``.  A column or row matrix
    (``[[1], [2]]``) is accepted and flattened.

    Raises
    ------
    DimensionError
        Wrong length or not vector-shaped.
    ValidationError
        Non-numeric or non-finite entries.
    """
    arr = _array(value, name)
    if arr.ndim == 2 and 1 in arr.shape:
        arr = arr.ravel()
    if arr.ndim != 1:
        raise DimensionError(f"{name}: expected a vector of length {size}, found shape {arr.shape}")
    if arr.size != size:
        raise DimensionError(f"{name}: expected a vector of length {size}, found length {arr.size}")
    _finite(arr, name)
    return arr.astype(float)


def mean_sequence(value: Any, name: str, length: int, size: int) -> np.ndarray:
    """One n-vector used at every step, or ``length`` of them, as shape (length, size).

    Raises
    ------
    DimensionError
        Neither one vector of length ``size`` nor ``length`` of them.
    ValidationError
        Non-numeric or non-finite entries.
    """
    arr = _array(value, name)
    if arr.ndim == 2 and arr.shape != (1, size) and arr.shape != (size, 1):
        if arr.shape[0] != length:
            raise DimensionError(
                f"{name}: a per-step list must have {length} vectors, found {arr.shape[0]}"
            )
        if arr.shape[1] != size:
            raise DimensionError(
                f"{name}[0]: expected a vector of length {size}, found length {arr.shape[1]}"
            )
        _finite(arr, name)
        return arr.astype(float)
    if arr.ndim == 1 and size == 1 and arr.size == length and length > 1:
        _finite(arr[:, None], name)
        return arr.astype(float)[:, None]  # a scalar state: one number per step
    if arr.ndim > 2:
        raise DimensionError(f"{name}: expected a vector or a list of {length} vectors, "
                             f"found shape {arr.shape}")
    vec = as_vector(arr, name, size)
    return np.broadcast_to(vec, (length, size)).copy()
