"""Input validation shared by the system, the forecast and the file loader.

Every check raises a :mod:`lqgf_opt.exceptions` error whose message starts with
the field name and, for per-step data, the time index, e.g.
``"system.A[3]: Incompatible dimensions of A matrix; expected (4, 4) but found (4, 3)"``
or ``"system.Q: entry (0, 1) is the string '0.1'; expected a number"``.

Conversion is strict: only real numbers are accepted as entries.  Strings,
booleans, null, complex numbers and tables are errors (numpy would silently
turn ``"0.1"`` and ``True`` into floats and drop imaginary parts).  The
helpers :func:`as_number_array`, :func:`as_matrix` and :func:`as_sequence`
are meant for every numeric field of the package, including new ones.
"""

from __future__ import annotations

import numbers
from collections.abc import Mapping
from typing import Any

import numpy as np

from ..exceptions import DimensionError, ValidationError

# Relative tolerances for user data; they accept round-off in hand-written
# matrices but reject anything that is asymmetric or indefinite on purpose.
SYM_RTOL = 1e-8
PSD_RTOL = 1e-8
PD_RTOL = 1e-12

#: Largest accepted magnitude of an entry.  The recursions multiply entries
#: together (A' P A, P B S^-1 B' P), so anything near sqrt(float max) ~ 1.3e154
#: would overflow there; 1e150 leaves headroom.  Rescale the units instead.
MAX_ENTRY = 1e150


def describe(value: Any) -> str:
    """A short description of a non-numeric value for error messages."""
    if value is None:
        return "null"
    if isinstance(value, (bool, np.bool_)):
        return f"a boolean ({str(bool(value)).lower()})"
    if isinstance(value, (str, bytes)):
        text = value if isinstance(value, str) else value.decode("utf-8", "replace")
        short = text if len(text) <= 30 else text[:27] + "..."
        return f"the string {short!r}"
    if isinstance(value, numbers.Complex) and not isinstance(value, numbers.Real):
        return f"a complex number ({complex(value)}); only real numbers are supported"
    if isinstance(value, Mapping):
        return "a table/object"
    if isinstance(value, (list, tuple)):
        return f"a list of {len(value)} item(s)"
    if type(value).__module__ == "datetime":  # TOML dates and times
        return f"a date/time ({value})"
    if isinstance(value, np.ndarray):
        return f"an array of shape {value.shape}"
    if isinstance(value, numbers.Real):
        return f"the number {value!r}"
    return f"a value of type {type(value).__name__}"


def _number(value: Any, where: str) -> float:
    """One entry as a float, or raise naming ``where`` (e.g. ``system.A: entry (0, 1)``)."""
    if type(value) is float or type(value) is int:  # the common case from JSON/TOML
        pass
    elif isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise ValidationError(f"{where} is {describe(value)}; expected a number")
    try:
        return float(value)
    except OverflowError:
        raise ValidationError(
            f"{where} is too large to be a floating-point number; "
            f"entries must satisfy |x| <= {MAX_ENTRY:g}"
        ) from None


def _check_magnitude(arr: np.ndarray, name: str, per_step: bool) -> None:
    """Reject NaN, inf and entries beyond :data:`MAX_ENTRY`, naming the first one."""
    with np.errstate(invalid="ignore"):
        bad_mask = ~(np.abs(arr) <= MAX_ENTRY)  # NaN compares False: caught here too
    if not bad_mask.any():
        return
    bad = np.argwhere(bad_mask)[0]
    if per_step:
        where, entry = f"{name}[{bad[0]}]", tuple(int(i) for i in bad[1:])
    else:
        where, entry = name, tuple(int(i) for i in bad)
    val = arr[tuple(bad)]
    if not np.isfinite(val):
        raise ValidationError(f"{where}: entry {entry} is not finite ({val})")
    raise ValidationError(
        f"{where}: entry {entry} = {val:.3g} is too large; entries must satisfy |x| <= {MAX_ENTRY:g} "
        "(products in the recursions would overflow), rescale the units"
    )


def _from_ndarray(arr: np.ndarray, name: str) -> np.ndarray:
    """A numpy array of real numbers as float; other dtypes raise naming the first bad entry."""
    kind = arr.dtype.kind
    if kind in "fiu":
        return np.asarray(arr, dtype=float)
    if kind == "O":
        return np.asarray(_nested(arr.tolist(), name), dtype=float)
    if kind == "c":
        bad = np.argwhere(arr.imag != 0)
        if bad.size:
            idx = tuple(int(i) for i in bad[0])
            raise ValidationError(
                f"{name}: entry {idx} is a complex number ({arr[idx]}); only real matrices are supported"
            )
        raise ValidationError(
            f"{name}: has a complex dtype; only real matrices are supported "
            "(the imaginary parts are all zero: pass the real part, e.g. numpy.real(A))"
        )
    what = {"b": "a boolean", "U": "a string", "S": "a string"}.get(kind, f"of dtype {arr.dtype}")
    idx = (0,) * arr.ndim
    raise ValidationError(f"{name}: entry {idx} is {what}; expected an array of real numbers")


def _depth(value: Any) -> int:
    """Nesting depth of lists along first items (an ndarray counts its dimensions; a number is 0)."""
    depth = 0
    while isinstance(value, (list, tuple)):
        depth += 1
        if not value:
            return depth
        value = value[0]
    return depth + (value.ndim if isinstance(value, np.ndarray) else 0)


def _nested(value: Any, name: str) -> Any:
    """Check a number, a list of numbers or a list of rows entry by entry; return floats.

    Raggedness is reported with the row numbers; every entry is checked with
    its index, so ``[[1, "0.1"]]`` is an error and not a silent conversion.
    """
    if isinstance(value, np.ndarray):
        return _from_ndarray(value, name).tolist()
    if not isinstance(value, (list, tuple)):
        return _number(value, name)
    if not value:
        return []
    first = value[0]
    if not isinstance(first, (list, tuple, np.ndarray)):
        out = []
        for j, x in enumerate(value):
            if isinstance(x, (list, tuple, np.ndarray)):
                raise ValidationError(
                    f"{name}: item {j} is a list but item 0 is a number; "
                    "a matrix is a list of rows, each a list of numbers"
                )
            out.append(_number(x, f"{name}: entry ({j},)"))
        return out
    rows = []
    ncol = None
    for i, row in enumerate(value):
        if isinstance(row, np.ndarray):
            if row.ndim != 1:
                raise ValidationError(f"{name}: row {i} is an array of shape {row.shape}, expected a row of numbers")
            row = _from_ndarray(row, f"{name}: row {i}").tolist()
        if not isinstance(row, (list, tuple)):
            raise ValidationError(
                f"{name}: row {i} is {describe(row) if not isinstance(row, numbers.Real) else 'a number'}, "
                f"but row 0 is a list; every row must be a list of numbers"
            )
        if ncol is None:
            ncol = len(row)
        elif len(row) != ncol:
            raise DimensionError(
                f"{name}: row {i} has {len(row)} entries but row 0 has {ncol}; "
                "every row of a matrix must have the same length"
            )
        out = []
        for j, x in enumerate(row):
            if isinstance(x, (list, tuple, np.ndarray)):
                raise DimensionError(
                    f"{name}: entry ({i}, {j}) is a list; a matrix has two levels of brackets, "
                    "e.g. [[1, 0], [0, 1]]"
                )
            out.append(_number(x, f"{name}: entry ({i}, {j})"))
        rows.append(out)
    return rows


def as_number_array(value: Any, name: str, max_ndim: int = 2) -> np.ndarray:
    """Strictly convert a number, a nested list or an array to a float ndarray.

    Parameters
    ----------
    value : number, list, tuple or ndarray
        Entries must be real numbers: strings, booleans, null, complex numbers
        and tables are rejected, with the index of the first bad entry.
    name : str
        Field name used in messages, e.g. ``"system.A"``.
    max_ndim : int
        Deepest nesting accepted for lists (numpy arrays: dimensions).

    Returns
    -------
    ndarray of float
        Not yet checked for NaN/inf or magnitude (see :func:`as_matrix`).

    Raises
    ------
    ValidationError
        A non-numeric entry; DimensionError for ragged rows or deeper nesting.
    """
    if isinstance(value, np.ndarray):
        arr = _from_ndarray(value, name)
        if arr.ndim > max_ndim:
            raise DimensionError(f"{name}: expected at most {max_ndim} dimension(s), found shape {arr.shape}")
        return arr
    if isinstance(value, (list, tuple)):
        depth = _depth(value)
        if depth > max_ndim:
            raise DimensionError(
                f"{name}: expected {'a matrix (a list of rows of numbers)' if max_ndim == 2 else 'numbers'}, "
                f"found {depth} levels of nested lists"
            )
        return np.asarray(_nested(value, name), dtype=float)
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise ValidationError(f"{name}: expected a number or a matrix, found {describe(value)}")
    return np.asarray(_number(value, name), dtype=float)


def as_matrix(value: Any, name: str, shape: tuple[int | None, int | None] | None = None) -> np.ndarray:
    """Return ``value`` as a finite 2-D float array, checking ``shape``.

    ``None`` in ``shape`` leaves that dimension free.  A plain number is
    accepted as a 1 x 1 matrix.

    Raises
    ------
    ValidationError
        A non-numeric, non-finite or too large (> :data:`MAX_ENTRY`) entry.
    DimensionError
        Not a matrix, ragged rows, empty, or a shape other than ``shape``.
    """
    arr = as_number_array(value, name, max_ndim=2)
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    if arr.size == 0:
        raise DimensionError(f"{name}: matrix is empty, shape {arr.shape}")
    if arr.ndim != 2:
        hint = ""
        if arr.ndim == 1:
            hint = f"; a matrix is a list of rows, e.g. [{arr[:3].tolist()}] for one row"
        raise DimensionError(
            f"{name}: expected a matrix (2-D), found an array with {arr.ndim} dimension(s) "
            f"of shape {arr.shape}{hint}"
        )
    _check_shape(arr.shape, shape, name)
    _check_magnitude(arr, name, per_step=False)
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

    Parameters
    ----------
    value : number, list or ndarray
        One of: one matrix (used at every step; a bare number is 1 x 1); a
        list of exactly ``length`` matrices, one per step (each may be a bare
        number); a flat list of ``length`` numbers, read as per-step 1 x 1
        matrices; or an array with time on the leading axis.
    name : str
        Field name for messages.
    length : int
        Number of steps.
    shape : tuple, optional
        Expected matrix shape, ``None`` entries free.

    Raises
    ------
    DimensionError, ValidationError
        As :func:`as_matrix`, with the step index in the field name, and for a
        list of the wrong length.
    """
    if isinstance(value, np.ndarray):
        arr = _from_ndarray(value, name)
        if arr.ndim == 1:
            return _per_step_scalars(arr, name, length, shape)
        if arr.ndim == 3:
            if arr.shape[0] != length:
                raise DimensionError(
                    f"{name}: a time-varying array must have {length} matrices on its leading "
                    f"axis, found {arr.shape[0]}"
                )
            for i in range(arr.shape[0]):
                _check_shape(arr[i].shape, shape, f"{name}[{i}]")
            _check_magnitude(arr, name, per_step=True)
            return np.array(arr, dtype=float)
        if arr.ndim > 3:
            raise DimensionError(
                f"{name}: expected a matrix or {length} per-step matrices, found an array of shape {arr.shape}"
            )
        value = arr
    elif isinstance(value, (list, tuple)) and len(value) > 0:
        depth = max(_depth(v) for v in value)
        if depth == 0:
            vals = np.array([_step_number(v, f"{name}[{i}]") for i, v in enumerate(value)], dtype=float)
            return _per_step_scalars(vals, name, length, shape)
        if depth >= 2:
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
    mat = as_matrix(value, name, shape)
    return np.broadcast_to(mat, (length,) + mat.shape).copy()


def _step_number(value: Any, where: str) -> float:
    """One item of a flat per-step list (a 1 x 1 matrix written as a bare number)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise ValidationError(f"{where}: expected a number or a matrix, found {describe(value)}")
    return _number(value, f"{where}: the number")


def _per_step_scalars(vals: np.ndarray, name: str, length: int, shape) -> np.ndarray:
    """A flat list of numbers: one 1 x 1 matrix per step."""
    if vals.size != length:
        raise DimensionError(
            f"{name}: a flat list of numbers is read as one 1 x 1 matrix per step, which needs "
            f"{length} of them, found {vals.size}; write one matrix as a list of rows, e.g. [[1, 0]]"
        )
    if shape is not None and any(e is not None and e != 1 for e in shape):
        exp = tuple("any" if e is None else e for e in shape)
        raise DimensionError(
            f"{name}: a flat list of numbers is read as per-step 1 x 1 matrices, but this field "
            f"must be ({exp[0]}, {exp[1]}); write a matrix as a list of rows, e.g. [[1, 0], [0, 1]]"
        )
    arr = vals.reshape(length, 1, 1)
    _check_magnitude(arr, name, per_step=True)
    return arr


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
    sym = 0.5 * stack + 0.5 * np.swapaxes(stack, 1, 2)  # halves first: no overflow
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


def _found(value: Any) -> str:
    if isinstance(value, (bool, np.bool_, str, bytes, Mapping, list, tuple)) or value is None:
        return describe(value)
    return repr(value)


def check_int(value: Any, name: str, minimum: int) -> int:
    """Return ``value`` as an int >= ``minimum`` (bools, strings and non-integral floats rejected)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Integral, float)):
        raise ValidationError(f"{name}: expected an integer, found {_found(value)}")
    if isinstance(value, float) and not value.is_integer():
        raise ValidationError(f"{name}: expected an integer, found {value!r}")
    ivalue = int(value)
    if ivalue < minimum:
        raise ValidationError(f"{name}: must be at least {minimum}, found {ivalue}")
    return ivalue


def check_real(value: Any, name: str) -> float:
    """Return ``value`` as a finite float (bools, strings and null rejected)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise ValidationError(f"{name}: expected a number, found {_found(value)}")
    try:
        fvalue = float(value)
    except OverflowError:
        raise ValidationError(f"{name}: too large to be a floating-point number") from None
    if not np.isfinite(fvalue):
        raise ValidationError(f"{name}: must be finite, found {fvalue}")
    return fvalue
