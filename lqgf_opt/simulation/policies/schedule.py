"""Reveal schedules: the step at which each declared portion is handed to a policy."""

from __future__ import annotations

from typing import Any

import numpy as np

from ...exceptions import DimensionError, ValidationError
from ...model.forecast import Forecast

__all__ = ["check_schedule", "reveal_schedule_of", "max_lookahead"]


def check_schedule(schedule: Any, forecast: Forecast, name: str) -> np.ndarray:
    """Validate a reveal schedule against ``forecast``.

    Parameters
    ----------
    schedule : array_like of int, shape (K,), or None
        Step at which each portion is handed in; None gives ``forecast.tau``.
    forecast : Forecast
    name : str
        Field name used in error messages.

    Returns
    -------
    ndarray of int64, shape (K,)

    Raises
    ------
    DimensionError
        Wrong length.
    ValidationError
        Non-integers, or an entry outside 0..t_k.

    Examples
    --------
    >>> fc = Forecast.preview([[1.0]], horizon=3, H=2)
    >>> check_schedule(None, fc, "s").tolist()
    [0, 0, 1]
    """
    if schedule is None:
        return np.array(forecast.tau, dtype=np.int64)
    try:
        arr = np.asarray(schedule)
    except Exception as exc:  # noqa: BLE001 - any conversion failure is bad input
        raise ValidationError(f"{name}: not an array of integers ({exc})") from None
    if arr.shape != (forecast.K,):
        raise DimensionError(f"{name}: expected shape ({forecast.K},) (one step per portion), found {arr.shape}")
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        if not (np.issubdtype(arr.dtype, np.floating) and np.all(np.isfinite(arr)) and np.all(arr == np.round(arr))):
            raise ValidationError(f"{name}: entries must be integers, found dtype {arr.dtype}")
    arr = arr.astype(np.int64)
    bad = np.nonzero((arr < 0) | (arr > forecast.t))[0]
    if bad.size:
        j = bad[0]
        raise ValidationError(
            f"{name}[{j}]: portion (t={forecast.t[j]}, tau={forecast.tau[j]}) handed in at step {arr[j]}; "
            f"needs 0 <= step <= t={forecast.t[j]}"
        )
    return arr


def reveal_schedule_of(policy: Any, forecast: Forecast, name: str = "policy") -> np.ndarray:
    """The validated reveal schedule of any policy object.

    Parameters
    ----------
    policy : object
        Its optional ``reveal_schedule(forecast)`` is called; without one the
        schedule is ``forecast.tau``.
    forecast : Forecast
    name : str
        Used in error messages.

    Returns
    -------
    ndarray of int64, shape (K,)

    Raises
    ------
    DimensionError, ValidationError
        See :func:`check_schedule`.

    Examples
    --------
    >>> fc = Forecast.preview([[1.0]], horizon=3, H=2)
    >>> reveal_schedule_of(object(), fc).tolist()
    [0, 0, 1]
    """
    fn = getattr(policy, "reveal_schedule", None)
    if fn is None:
        return np.array(forecast.tau, dtype=np.int64)
    return check_schedule(fn(forecast), forecast, f"{name}.reveal_schedule")


def max_lookahead(forecast: Forecast) -> int:
    """Smallest h with ``forecast.truncated(h)`` equal to ``forecast`` (0 without portions).

    Parameters
    ----------
    forecast : Forecast

    Returns
    -------
    int
        1 + the largest reveal lag t - tau over the declared portions.

    Examples
    --------
    >>> max_lookahead(Forecast.window([[1.0]], horizon=6, H=3, gamma=0.5, alpha=1.0))
    3
    """
    if forecast.K == 0:
        return 0
    return int(np.max(forecast.t - forecast.tau)) + 1
