"""The stationary online controller: the optimal law with constant gains, run indefinitely.

At step t it is handed y_t and the portions revealed at t (of w_t, ..., w_{t+D-1},
D = max lag + 1).  The known sums hat-w_{t+j|t}, j = 0..D-1, live in a ring
buffer of D slots (slot i mod D holds hat-w_{i|t}), so memory stays constant::

    x-hat_t       = x-hat_{t|t-1} + L (y_t - C x-hat_{t|t-1})
    u_t           = K x-hat_t - sum_{j<D} G_j hat-w_{t+j|t}
    x-hat_{t+1|t} = A x-hat_t + B u_t + hat-w_{t|t}          (slot t mod D is then cleared)

Every array may carry a leading batch axis (many loops at once).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Mapping

import numpy as np

from ..exceptions import ForecastError, ValidationError
from ..policy import BatchedPolicy

if TYPE_CHECKING:
    from .stationary_solution import StationarySolution

__all__ = ["StationaryController", "policy_gains", "STATIONARY_POLICIES"]

#: Policies a stationary solution runs (``truncated-h`` for any h >= 1).
STATIONARY_POLICIES = ("optimal", "classical", "filter-only", "truncated-h")


def policy_gains(solution: "StationarySolution", policy: str):
    """(name, L, G, predict) of a stationary policy; G has shape (D, m, n), D = max(max lag + 1, 1).

    Raises
    ------
    ValidationError
        Unknown name, or truncated-h with h < 1.
    """
    s, fc = solution.system, solution.forecast
    D = max(fc.max_lag + 1, 1)
    G = np.zeros((D, s.m, s.n))
    G[: solution.ff_gain.shape[0]] = solution.ff_gain
    if not isinstance(policy, str):
        raise ValidationError(f"policy: expected a name, found {type(policy).__name__}")
    name = policy.strip().lower()
    if name == "optimal":
        return name, solution.L, G, True
    if name == "classical":
        return name, solution.L_classical, np.zeros_like(G), False
    if name == "filter-only":
        return name, solution.L, np.zeros_like(G), True
    if name.startswith("truncated-"):
        try:
            h = int(name.split("-", 1)[1])
        except ValueError:
            h = 0
        if h < 1:
            raise ValidationError(f"policy {policy!r}: truncated-h needs an integer h >= 1")
        G[h:] = 0.0
        return f"truncated-{h}", solution.L, G, True
    raise ValidationError(f"policy {policy!r}: a stationary solution runs one of "
                          f"{', '.join(STATIONARY_POLICIES)}")


class StationaryController(BatchedPolicy):
    """Run a :class:`~lqgf_opt.closed_form.stationary_solution.StationarySolution` online.

    Parameters
    ----------
    solution : StationarySolution
    policy : str, default "optimal"
        ``"optimal"`` (the law above); ``"classical"`` (the filter of the full
        W, no hat-w in the predictor, no feedforward: the forecast ignored);
        ``"filter-only"`` (the forecast-aware filter, no feedforward);
        ``"truncated-h"`` (the optimal law with G_j = 0 for j >= h: only
        h steps of the forecast used, h >= 1).

    Raises
    ------
    ValidationError
        An unknown policy name.

    Examples
    --------
    >>> from lqgf_opt import LQGSystem, Forecast, solve
    >>> sys = LQGSystem.create(1, 1, 1, 1, 1, 0, 1, horizon="infinite")
    >>> ctrl = solve(sys, Forecast.preview(1, horizon="infinite", H=2)).controller()
    >>> ctrl.reset()
    >>> u0 = ctrl.step([0.5], {1: [0.2]})      # at t = 0, w_1 is revealed (lag 1)
    >>> u1 = ctrl.step([0.1], {2: [-0.3]})     # at t = 1, w_2; and so on, forever
    >>> ctrl.t
    2
    """

    def __init__(self, solution: "StationarySolution", policy: str = "optimal") -> None:
        self.solution = solution
        s = solution.system
        self._n, self._m, self._k = s.n, s.m, s.k
        fc = solution.forecast
        self._D = max(fc.max_lag + 1, 1)
        self._lags = {int(lag): bool(not np.any(c != 0)) for lag, c in zip(fc.lags, fc.cov)}
        self.name, self.L, self.G, self.predict = policy_gains(solution, policy)
        self._GT_flat = np.ascontiguousarray(np.swapaxes(self.G, 1, 2)).reshape(-1, self._m)  # (D n, m)
        self._AT, self._BT, self._CT = s.A.T.copy(), s.B.T.copy(), s.C.T.copy()
        self._LT, self._KT = self.L.T.copy(), solution.K.T.copy()
        self.reset()

    @property
    def depth(self) -> int:
        """Number of ring-buffer slots, max lag + 1 (at least 1)."""
        return self._D

    def reset(self, batch: int | None = None) -> None:
        """Start at t = 0 with x-hat_{0|-1} = 0 and an empty forecast buffer."""
        lead = self._start(batch)
        self._xpred = np.zeros(lead + (self._n,))
        self._xhat = np.zeros(lead + (self._n,))
        self._buf = np.zeros(lead + (self._D, self._n))

    @property
    def x_hat(self) -> np.ndarray:
        """x-hat_t after the last measurement update (a copy)."""
        return self._xhat.copy()

    @property
    def x_pred(self) -> np.ndarray:
        """x-hat_{t|t-1} for the next step (a copy)."""
        return self._xpred.copy()

    def known_forecast(self, i: int) -> np.ndarray:
        """hat-w_{i|t-1}: what is known of w_i before step t (zeros outside the buffer window)."""
        i = int(i)
        if not self._t <= i < self._t + self._D:
            return np.zeros_like(self._xpred)
        return self._buf[..., i % self._D, :].copy()

    def step(self, y: Any, revealed: Mapping[int, Any] | None = None) -> np.ndarray:
        """Consume y_t and the portions revealed at t; return u_t.

        Parameters
        ----------
        y : array_like, shape (k,) or (batch, k)
        revealed : mapping int -> array_like, shape (n,) or (batch, n), optional
            Key i is the disturbance index (i = t + lag); the value is the
            portion of w_i revealed at t.  Every declared lag of non-zero
            covariance must be handed in.

        Returns
        -------
        ndarray, shape (m,) or (batch, m)

        Raises
        ------
        ForecastError
            A portion of an undeclared lag, or a declared one missing.
        DimensionError
            Wrong shapes.
        """
        t = self._t
        y = self._vector(y, self._k, f"y[{t}]")
        given = set()
        for i, val in ({} if revealed is None else revealed).items():
            if isinstance(i, bool) or not isinstance(i, (int, np.integer)):
                raise ForecastError(f"revealed: key {i!r} at step {t} is not an integer index")
            lag = int(i) - t
            if lag not in self._lags:
                raise ForecastError(f"revealed[{int(i)}] at step {t}: lag {lag} is not a declared lag "
                                    f"(declared: {sorted(self._lags)})")
            v = self._vector(val, self._n, f"revealed[{int(i)}] at step {t}")
            self._buf[..., int(i) % self._D, :] += v
            given.add(lag)
        for lag, is_zero in self._lags.items():
            if lag not in given and not is_zero:
                raise ForecastError(f"revealed: the portion of w_{t + lag} (lag {lag}) was not handed "
                                    f"in at step {t}")
        return self._advance(t, y)

    def step_leads(self, y: Any, r: Any) -> np.ndarray:
        """Like :meth:`step`, with the revealed portions stacked by declared lag.

        ``r`` has shape (K, n) or (batch, K, n): row q is the portion of
        w_{t + lags[q]} revealed at t (the layout of the StateSpace controller's inputs).
        """
        t = self._t
        y = self._vector(y, self._k, f"y[{t}]")
        lags = self.solution.forecast.lags
        r = np.asarray(r, dtype=float)
        want = (lags.size, self._n) if self._batch is None else (self._batch, lags.size, self._n)
        if r.shape != want:
            from ..exceptions import DimensionError
            raise DimensionError(f"r at step {t}: expected shape {want}, found {r.shape}")
        if lags.size:
            self._buf[..., (t + lags) % self._D, :] += r
        return self._advance(t, y)

    def _advance(self, t: int, y: np.ndarray) -> np.ndarray:
        xhat = self._xpred + (y - self._xpred @ self._CT) @ self._LT
        order = (t + np.arange(self._D)) % self._D
        known = self._buf[..., order, :]                           # hat-w_{t+j|t}, j = 0..D-1
        u = xhat @ self._KT - known.reshape(known.shape[:-2] + (-1,)) @ self._GT_flat
        slot = t % self._D
        self._xpred = xhat @ self._AT + u @ self._BT
        if self.predict:
            self._xpred = self._xpred + self._buf[..., slot, :]
        self._buf[..., slot, :] = 0.0
        self._xhat = xhat
        self._t = t + 1
        return u
