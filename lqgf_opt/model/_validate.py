"""Input validation shared by the system, the forecast and the file loader.

Every check raises a :mod:`lqgf_opt.exceptions` error whose message starts with
the field name and, for per-step data, the time index, e.g.
``"system.A[3]: Incompatible dimensions of A matrix; expected (4, 4) but found (4, 3)"``.
"""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np

from ..exceptions import DimensionError, ValidationError

# Relative tolerances for user data; they accept round-off in hand-written
# matrices but reject anything that is asymmetric or indefinite on purpose.
SYM_RTOL = 1e-8
PSD_RTOL = 1e-8
PD_RTOL = 1e-12


def _to_array(value: Any, name: str) -> np.ndarray:
    if isinstance(value, bool):
        raise ValidationError(f"{name}: expected a number or a matrix, found a boolean")
    if isinstance(value, numbers.Real):
        return np.array([[float(value)]])
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValidationError(
            f"{name}: expected a matrix of numbers (a list of equal-length rows); {exc}"
        ) from None
    return arr


def _check_finite(arr: np.ndarray, name: str, per_step: bool) -> None:
    if np.all(np.isfinite(arr)):
        return
    bad = np.argwhere(~np.isfinite(arr))[0]
    if per_step:
        where = f"{name}[{bad[0]}]"
        entry = tuple(int(i) for i in bad[1:])
    else:
        where = name
        entry = tuple(int(i) for i in bad)
    raise ValidationError(f"{where}: entry {entry} is not finite ({arr[tuple(bad)]})")


def as_matrix(value: Any, name: str, shape: tuple[int | None, int | None] | None = None) -> np.ndarray:
    """Return ``value`` as a finite 2-D float array, checking ``shape``.

    ``None`` in ``shape`` leaves that dimension free.  A plain number is
    accepted as a 1 x 1 matrix.
    """
    arr = _to_array(value, name)
    if arr.ndim != 2:
        raise DimensionError(
            f"{name}: expected a matrix (2-D), found an array with {arr.ndim} dimension(s) "
            f"of shape {arr.shape}"
        )
    _check_shape(arr.shape, shape, name)
    _check_finite(arr, name, per_step=False)
    return arr


def _check_shape(found: tuple[int, ...], expected: tuple[int | None, int | None] | None, name: str) -> None:
    if expected is None:
        if 0 in found:
            raise DimensionError(f"{name}: matrix is empty, shape {found}")
        return
    if len(found) != 2 or any(e is not None and e != f for e, f in zip(expected, found)):
        exp = tuple("any" if e is None else e for e in expected)
        label = name.rsplit(".", 1)[-1].split("[")[0]
        raise DimensionError(
            f"{name}: Incompatible dimensions of {label} matrix; expected "
            f"({exp[0]}, {exp[1]}) but found {found}"
        )
    if 0 in found:
        raise DimensionError(f"{name}: matrix is empty, shape {found}")


def as_sequence(
    value: Any,
    name: str,
    length: int,
    shape: tuple[int | None, int | None] | None = None,
) -> np.ndarray:
    """Return a constant or per-step matrix as an array of shape ``(length, r, c)``.

    ``value`` is either one matrix (used at every step) or a list of exactly
    ``length`` matrices, one per time step.
    """
    if isinstance(value, (list, tuple)) and len(value) > 0 and _is_matrix_list(value):
        if len(value) != length:
            raise DimensionError(
                f"{name}: a time-varying list must have {length} matrices, found {len(value)}"
            )
        mats = [as_matrix(v, f"{name}[{i}]", shape) for i, v in enumerate(value)]
        first = mats[0].shape
        for i, m in enumerate(mats):
            if m.shape != first:
                raise DimensionError(
                    f"{name}[{i}]: shape {m.shape} differs from {name}[0] shape {first}"
                )
        return np.stack(mats)
    arr = _to_array(value, name)
    if arr.ndim == 3:
        if arr.shape[0] != length:
            raise DimensionError(
                f"{name}: a time-varying array must have {length} matrices on its leading "
                f"axis, found {arr.shape[0]}"
            )
        for i in range(arr.shape[0]):
            _check_shape(arr[i].shape, shape, f"{name}[{i}]")
        _check_finite(arr, name, per_step=True)
        return np.array(arr, dtype=float)
    mat = as_matrix(arr, name, shape)
    return np.broadcast_to(mat, (length,) + mat.shape).copy()


def _is_matrix_list(value: Any) -> bool:
    """True when ``value`` looks like a list of matrices (3 levels of nesting)."""
    first = value[0]
    if isinstance(first, np.ndarray):
        return first.ndim == 2
    if isinstance(first, (list, tuple)) and len(first) > 0:
        return isinstance(first[0], (list, tuple, np.ndarray))
    return False


def check_covariance(
    mats: np.ndarray,
    name: str,
    *,
    definite: bool = False,
    per_step: bool = True,
    index: np.ndarray | None = None,
) -> np.ndarray:
    """Check symmetry and semi-definiteness of a stack of square matrices.

    Returns the symmetrised stack, with eigenvalues that round-off pushed
    slightly below zero clipped to zero.  ``definite=True`` asks for positive
    definiteness (used for R).  ``index`` relabels the leading axis in
    messages (for sparse portions).
    """
    stack = mats if mats.ndim == 3 else mats[None]
    n1, n2 = stack.shape[1:]
    if n1 != n2:
        raise DimensionError(f"{name}: must be square, found shape {(n1, n2)}")

    def where(i: int) -> str:
        if not per_step and mats.ndim == 2:
            return name
        return f"{name}[{int(index[i]) if index is not None else i}]"

    scale = np.maximum(np.max(np.abs(stack), axis=(1, 2)), np.finfo(float).tiny)
    asym = np.max(np.abs(stack - np.swapaxes(stack, 1, 2)), axis=(1, 2))
    bad = np.nonzero(asym > SYM_RTOL * scale)[0]
    if bad.size:
        i = bad[0]
        raise ValidationError(
            f"{where(i)}: covariance/weight matrix is not symmetric "
            f"(max |M - M^T| = {asym[i]:.3g}, relative tolerance {SYM_RTOL:g})"
        )
    sym = 0.5 * (stack + np.swapaxes(stack, 1, 2))
    eig = np.linalg.eigvalsh(sym)
    top = np.max(np.abs(eig), axis=1)
    if definite:
        bad = np.nonzero(eig[:, 0] <= PD_RTOL * np.maximum(top, np.finfo(float).tiny))[0]
        if bad.size:
            i = bad[0]
            raise ValidationError(
                f"{where(i)}: must be positive definite, smallest eigenvalue is {eig[i, 0]:.3g}"
            )
    else:
        bad = np.nonzero(eig[:, 0] < -PSD_RTOL * top)[0]
        if bad.size:
            i = bad[0]
            raise ValidationError(
                f"{where(i)}: must be positive semidefinite, smallest eigenvalue is "
                f"{eig[i, 0]:.3g} (relative tolerance {PSD_RTOL:g})"
            )
        # Round-off can leave eigenvalues slightly below zero: project those
        # matrices onto the PSD cone so every route sees a valid covariance.
        neg = np.nonzero(eig[:, 0] < 0)[0]
        if neg.size:
            lam, U = np.linalg.eigh(sym[neg])
            fixed = (U * np.clip(lam, 0.0, None)[:, None, :]) @ np.swapaxes(U, 1, 2)
            sym = sym.copy()
            sym[neg] = 0.5 * (fixed + np.swapaxes(fixed, 1, 2))
    return sym if mats.ndim == 3 else sym[0]


def check_int(value: Any, name: str, minimum: int) -> int:
    """Return ``value`` as an int >= ``minimum`` (bools and non-integral floats rejected)."""
    if isinstance(value, bool) or not isinstance(value, (numbers.Integral, float)):
        raise ValidationError(f"{name}: expected an integer, found {value!r}")
    if isinstance(value, float) and not value.is_integer():
        raise ValidationError(f"{name}: expected an integer, found {value!r}")
    ivalue = int(value)
    if ivalue < minimum:
        raise ValidationError(f"{name}: must be at least {minimum}, found {ivalue}")
    return ivalue


def check_real(value: Any, name: str) -> float:
    """Return ``value`` as a finite float."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValidationError(f"{name}: expected a number, found {value!r}")
    fvalue = float(value)
    if not np.isfinite(fvalue):
        raise ValidationError(f"{name}: must be finite, found {fvalue}")
    return fvalue
