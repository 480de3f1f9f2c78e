"""The online controller: the optimal law pi*_t (Eq. 21) run step by step.

At step t the controller is handed y_t and the forecast portions revealed at
t; it updates x-hat_t (Eqs. 15-16), returns u_t and predicts x-hat_{t+1|t}::

    x-hat_t   = x-hat_{t|t-1} + L_t (y_t - C_t x-hat_{t|t-1})
    u_t       = K_t x-hat_t + k_t - sum_{i >= t} G_{t,i} hat-w_{i|t}
    x-hat_{t+1|t} = A_t x-hat_t + B_t u_t + hat-w_t + w_mean_t,   x-hat_{0|-1} = x0_mean

(``k_t``, ``x0_mean`` and ``w_mean`` are zero without known means.)

Every array may carry a leading batch axis, so one controller runs many
independent loops at once (used by the Monte Carlo engine).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Mapping, Protocol, runtime_checkable

import numpy as np

from ..exceptions import DimensionError, ForecastError, ValidationError

if TYPE_CHECKING:
    from .solution import Solution

__all__ = ["Policy", "BatchedPolicy", "LinearLoop", "OnlineController"]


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
        if batch is not None and (isinstance(batch, bool) or not isinstance(batch, (int, np.integer))
                                  or batch < 1):
            raise ValidationError(f"batch: must be a positive integer or None, found {batch!r}")
        self._batch = None if batch is None else int(batch)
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

    def _reset_state(self, batch: int | None, x0_mean: np.ndarray | None = None) -> None:
        lead = self._start(batch)
        self._xpred = np.zeros(lead + (self._n,))
        if x0_mean is not None:
            self._xpred = self._xpred + x0_mean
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

    def _advance(self, t, y, C, L, K, ff_idx, ff_gains, A, B, predict: bool,
                 offset: np.ndarray | None = None, wbar: np.ndarray | None = None) -> np.ndarray:
        """x-hat_t, u_t = K x-hat_t + offset - sum G d_i, then x-hat_{t+1|t}.

        The prediction adds hat-w_t if ``predict`` and the known mean ``wbar``
        of w_t if given.
        """
        xhat = self._xpred + (y - self._xpred @ C.T) @ L.T
        u = xhat @ K.T
        if offset is not None:
            u = u + offset
        for i, G in zip(ff_idx.tolist(), ff_gains):
            d = self._known.get(i)
            if d is not None:
                u = u - d @ G.T
        dt = self._known.pop(t, None)
        xnext = xhat @ A.T + u @ B.T
        if predict and dt is not None:
            xnext = xnext + dt
        if wbar is not None:
            xnext = xnext + wbar
        self._xhat, self._xpred = xhat, xnext
        self._t = t + 1
        return u


class OnlineController(LinearLoop):
    """Run a closed-form :class:`~lqgf_opt.Solution` online.

    Parameters
    ----------
    solution : Solution

    Examples
    --------
    >>> from lqgf_opt import LQGSystem, Forecast, solve
    >>> sys = LQGSystem.create(1, 1, 1, 1, 1, 1, 1, horizon=3)
    >>> ctrl = solve(sys, Forecast.preview(1, horizon=3, H=1)).controller()
    >>> ctrl.reset()
    >>> u0 = ctrl.step([0.5], {0: [0.1]})
    >>> u0.shape
    (1,)
    """

    def __init__(self, solution: "Solution") -> None:
        self.solution = solution
        sysm = solution.system
        self._n, self._m, self._k, self._T = sysm.n, sysm.m, sysm.k, sysm.T
        fc = solution.forecast
        # declared portions by reveal time, for checking what is handed in
        self._declared: list[dict[int, bool]] = [dict() for _ in range(self._T)]
        zero = ~np.any(fc.cov != 0, axis=(1, 2)) if fc.K else np.zeros(0, dtype=bool)
        for i, tau, z in zip(fc.t.tolist(), fc.tau.tolist(), zero.tolist()):
            self._declared[tau][i] = bool(z)
        self.reset()

    def reset(self, batch: int | None = None) -> None:
        """Start a new run at t = 0 with x-hat_{0|-1} = x0_mean and no revealed forecast."""
        s = self.solution.system
        self._reset_state(batch, s.x0_mean if s.has_means else None)

    # ------------------------------------------------------------------ step
    def step(self, y, revealed: Mapping[int, np.ndarray] | None = None) -> np.ndarray:
        """Consume y_t and the portions revealed at t; return u_t.

        Parameters
        ----------
        y : array_like, shape (k,) or (batch, k)
        revealed : mapping int -> array_like, shape (n,) or (batch, n), optional
            For each i, the sum of the declared portions hat-w_i^(t).  Every
            declared portion revealed at t must be given, except portions of
            zero covariance (which are zero almost surely).

        Returns
        -------
        ndarray, shape (m,) or (batch, m)

        Raises
        ------
        ForecastError
            A value for an undeclared portion, or a declared one missing.
        DimensionError
            Wrong shapes; or the horizon is already reached.
        """
        t = self._check_step()
        sol = self.solution
        y = self._vector(y, self._k, f"y[{t}]")
        declared = self._declared[t]
        revealed = {} if revealed is None else revealed
        self._take(t, revealed, declared, f"declared with tau={t}")
        for i, is_zero in declared.items():
            if i not in revealed and not is_zero:
                raise ForecastError(
                    f"revealed: portion (t={i}, tau={t}) is declared but was not handed in at step {t}"
                )
        s = sol.system
        idx, gains = sol.feedforward(t)
        means = s.has_means
        return self._advance(t, y, s.C[t], sol.L[t], sol.K[t], idx, gains, s.A[t], s.B[t], predict=True,
                             offset=sol.offset[t] if means else None,
                             wbar=s.w_mean[t] if means else None)
