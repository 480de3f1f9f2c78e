"""Build an :class:`~lqgf_opt.LQGSystem` from a python-control ``StateSpace``.

The object is read through its attributes (``A``, ``B``, ``C``, ``D``, ``dt``),
so this module does not import python-control; :mod:`lqgf_opt.interop.control`
holds the parts that need it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..exceptions import DimensionError, ValidationError

__all__ = ["from_statespace"]


def _timebase(sys: Any) -> Any:
    dt = getattr(sys, "dt", None)
    if dt is None:
        raise ValidationError(
            "sys: the StateSpace has an unspecified timebase (dt=None); lqgf-opt needs a "
            "discrete-time system: build it with dt=True or a sampling period, e.g. "
            "control.ss(A, B, C, D, dt=0.1)")
    if isinstance(dt, bool):
        if not dt:
            raise ValidationError("sys: continuous-time system (dt=False); discretise it first, "
                                  "e.g. control.sample_system(sys, Ts)")
        return True
    try:
        dtf = float(dt)
    except (TypeError, ValueError):
        raise ValidationError(f"sys: unreadable timebase dt={dt!r}") from None
    if dtf == 0.0:
        raise ValidationError(
            "sys: continuous-time system (dt=0); lqgf-opt solves discrete-time problems: "
            "discretise it first, e.g. control.sample_system(sys, Ts) or control.c2d(sys, Ts)")
    if not np.isfinite(dtf) or dtf < 0:
        raise ValidationError(f"sys: invalid sampling period dt={dt!r}")
    return dtf


def from_statespace(sys: Any, Q: Any, R: Any, X: Any, V: Any, *, horizon: Any, QT: Any = None):
    """An LQG system from a discrete-time state-space model.

    ``sys`` gives x_{t+1} = A x_t + B u_t and y_t = C x_t; every input of
    ``sys`` is a control input.  The disturbance w_t enters the state
    directly (its covariance goes in the forecast model).

    Parameters
    ----------
    sys : control.StateSpace
        Discrete time (``dt=True`` or a sampling period), D = 0.
    Q, R, X, V : array_like
        State weight, input weight, covariance of x_0 and of v_t.  X may be
        None for a stationary system.
    horizon : int or "infinite"
    QT : array_like, optional
        Terminal weight (finite horizon only).

    Returns
    -------
    LQGSystem or StationarySystem

    Raises
    ------
    ValidationError
        Not a state-space object, continuous time or unspecified timebase, a
        non-zero D, or invalid matrices.

    Examples
    --------
    >>> import control                                           # doctest: +SKIP
    >>> plant = control.ss([[1.0]], [[1.0]], [[1.0]], [[0.0]], dt=True)   # doctest: +SKIP
    >>> from_statespace(plant, 1, 1, None, 1, horizon="infinite").A        # doctest: +SKIP
    array([[1.]])
    """
    from .system import LQGSystem

    if not all(hasattr(sys, a) for a in ("A", "B", "C", "D")):
        raise ValidationError(
            f"sys: expected a python-control StateSpace, found {type(sys).__name__}; convert a "
            "transfer function with control.ss(sys)")
    _timebase(sys)
    A, B, C, D = (np.asarray(getattr(sys, a), dtype=float) for a in ("A", "B", "C", "D"))
    if A.ndim != 2 or A.shape[0] == 0:
        raise DimensionError(f"sys.A: the StateSpace has no states (shape {A.shape})")
    if D.size and np.any(D != 0):
        raise ValidationError(
            "sys.D: must be zero: lqgf-opt's measurement is y_t = C x_t + v_t, with no direct "
            f"feedthrough of u_t (found max |D| = {np.abs(D).max():.3g})")
    return LQGSystem.create(A, B, C, Q, R, X, V, horizon=horizon, QT=QT)
