"""The policy protocol: what any controller implements to run in lqgf-opt's closed loops.

:class:`Policy` is the protocol itself (``reset`` and ``step``).
:class:`BatchedPolicy` and :class:`LinearLoop` are the shared machinery of
the runnable policies (shape and horizon checks; the filter + feedback +
feedforward step).  This module imports neither route, so the closed form
(:class:`~lqgf_opt.OnlineController`), the baseline policies of
:mod:`lqgf_opt.simulation` and the stacked program can all offer runnable
policies built on it.
"""

from __future__ import annotations

from typing import Mapping, Protocol, runtime_checkable

import numpy as np

from .exceptions import DimensionError, ForecastError, ValidationError
from .model._validate import check_int

__all__ = ["Policy", "BatchedPolicy", "LinearLoop"]


@runtime_checkable
class Policy(Protocol):
    """What any controller implements to be run in lqgf-opt's closed loops.

    ``reset(batch)`` starts a new run of ``batch`` loops (``None``: a single
    loop without batch axis); ``step(y, revealed)`` is called once per step
    t = 0..T-1 with y_t, shape (k,) or (batch, k), and ``revealed``, a mapping
    from a disturbance index i >= t to the sum of the portions of w_i revealed
    at t, shape (n,) or (batch, n).  It returns u_t, shape (m,) or (batch, m).

    Optional members that the simulator honours: ``reveal_schedule(forecast)``,
    an int array with the step at which each portion is to be handed in
    (default ``forecast.tau``; the ``earliest`` bound asks for 0), and
    ``x_hat``, the current estimate (recorded in Monte Carlo trajectories).
    """

    def reset(self, batch: int | None = None) -> None: ...

    def step(self, y: np.ndarray, revealed: Mapping[int, np.ndarray] | None = None) -> np.ndarray: ...


class BatchedPolicy:
    """Shape and horizon checks shared by the runnable policies of lqgf-opt.

    Subclasses set ``_T`` and call :meth:`_start` from ``reset``,
    :meth:`_check_step` at the top of ``step`` and :meth:`_vector` on every
    array they are handed.
    """

    _batch: int | None = None
    _t: int = 0
    _T: int = 0

    @property
    def t(self) -> int:
        """The next step to be taken (0 after ``reset``)."""
        return self._t

    def _start(self, batch: int | None) -> tuple[int, ...]:
        self._batch = None if batch is None else check_int(batch, "batch", 1)
        self._t = 0
        return () if batch is None else (int(batch),)

    def _vector(self, value, size: int, name: str) -> np.ndarray:
        arr = np.asarray(value, dtype=float)
        want = (size,) if self._batch is None else (self._batch, size)
        if arr.shape != want:
            raise DimensionError(f"{name}: expected shape {want}, found {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValidationError(f"{name}: contains NaN or inf")
        return arr

    def _check_step(self) -> int:
        if self._t >= self._T:
            raise DimensionError(f"step: the horizon T={self._T} is reached; call reset()")
        return self._t


class LinearLoop(BatchedPolicy):
    """State and step shared by the filter + feedback + feedforward controllers.

    Keeps x-hat_{t|t-1}, x-hat_t and the known forecast sums d_{i|t};
    :meth:`_take` accumulates handed-in portions and :meth:`_advance` runs
    the measurement update, the law and the prediction of one step.
    """

    _n: int

    def _reset_state(self, batch: int | None) -> None:
        lead = self._start(batch)
        self._xpred = np.zeros(lead + (self._n,))
        self._xhat = np.zeros(lead + (self._n,))
        self._known: dict[int, np.ndarray] = {}

    @property
    def x_hat(self) -> np.ndarray:
        """x-hat_t after the last step's measurement update (a copy)."""
        return self._xhat.copy()

    @property
    def x_pred(self) -> np.ndarray:
        """x-hat_{t|t-1}, the prediction for the next step (a copy)."""
        return self._xpred.copy()

    def known_forecast(self, i: int) -> np.ndarray:
        """hat-w_{i|t}: the sum of the portions of w_i handed in so far (zeros if none)."""
        val = self._known.get(int(i))
        return np.zeros_like(self._xpred) if val is None else val.copy()

    def _take(self, t: int, revealed: Mapping, allowed, what: str) -> None:
        """Validate and accumulate the portions handed in at step t (keys must be in ``allowed``)."""
        for i, val in revealed.items():
            if isinstance(i, bool) or not isinstance(i, (int, np.integer)):
                raise ForecastError(f"revealed: key {i!r} at step {t} is not an integer index")
            i = int(i)
            if i not in allowed:
                raise ForecastError(f"revealed[{i}] at step {t}: no portion of w_{i} is {what}")
            v = self._vector(val, self._n, f"revealed[{i}] at step {t}")
            self._known[i] = self._known[i] + v if i in self._known else v.copy()

    def _advance(self, t, y, C, L, K, ff_idx, ff_gains, A, B, predict: bool) -> np.ndarray:
        """x-hat_t, u_t = K x-hat_t - sum G d_i, then x-hat_{t+1|t} (adding hat-w_t if ``predict``)."""
        xhat = self._xpred + (y - self._xpred @ C.T) @ L.T
        u = xhat @ K.T
        for i, G in zip(ff_idx.tolist(), ff_gains):
            d = self._known.get(i)
            if d is not None:
                u = u - d @ G.T
        dt = self._known.pop(t, None)
        xnext = xhat @ A.T + u @ B.T
        if predict and dt is not None:
            xnext = xnext + dt
        self._xhat, self._xpred = xhat, xnext
        self._t = t + 1
        return u
