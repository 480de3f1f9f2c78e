"""Revised forecasts in, forecast portions out.

Real forecasters publish, at each time ``tau``, their current prediction of
the coming disturbances, and revise it as time goes on.  The controller
(:class:`lqgf_opt.OnlineController`) takes *portions* instead: at step
``tau``, for every ``i``, the part of ``w_i`` revealed at ``tau``.  In the
model (``docs/theory.md``, section 1) the revised prediction of ``w_i`` at
``tau`` is the conditional mean given what is known then::

    E[w_i | info at tau] = d_{i|tau} = sum_{s <= tau} hat-w_i^(s),

so the portion revealed at ``tau`` is the difference of two successive
predictions, ``hat-w_i^(tau) = d_{i|tau} - d_{i|tau-1}``.
:class:`RevisionTracker` computes these differences online; it remembers the
last prediction of each ``w_i`` and what it has handed on.

Only reveals that the forecast model declares are handed on: a revision of
``w_i`` at a ``tau`` for which the model has no portion is *deferred* to the
next declared reveal of ``w_i`` (the default) or is an error
(``undeclared="error"``).  Predictions of past disturbances (``i < tau``)
and beyond the horizon (``i >= T``) are ignored: the law cannot use them.
"""

from __future__ import annotations

from typing import Any, Iterable, Mapping

import numpy as np

from ..exceptions import DimensionError, ForecastError, ValidationError
from ._validate import as_number_array
from .forecast import Forecast
from .stationary import StationaryForecast

__all__ = ["RevisionTracker", "portions_from_revisions"]

_UNDECLARED = ("defer", "error")


class RevisionTracker:
    """Turn a forecaster's revised predictions of ``w_i`` into the portions a controller takes.

    Parameters
    ----------
    forecast : Forecast or StationaryForecast
        The forecast model the controller was solved with.  Its declared
        portions ``(t, tau)`` (for a stationary forecast: its lags, the
        portion of ``w_{tau + lag}`` revealed at ``tau``) decide which
        revisions are handed on when.
    undeclared : {"defer", "error"}
        What to do with a revision of ``w_i`` at a ``tau`` where the model
        declares no portion of ``w_i``: hand it on with the next declared
        reveal of ``w_i`` (``"defer"``, default), or raise ``ForecastError``.

    Examples
    --------
    A one-step preview: ``w_t`` is revealed whole at ``t``.

    >>> from lqgf_opt import Forecast
    >>> f = Forecast.window([[1.0]], horizon=3, H=2, gamma=1.0, alpha=1.0)
    >>> tracker = RevisionTracker(f)
    >>> tracker.portions(0, {0: [0.5], 1: [0.2]})      # first predictions of w_0, w_1
    {0: array([0.5]), 1: array([0.2])}
    >>> tracker.portions(1, {1: [0.3], 2: [-0.1]})     # w_1 revised from 0.2 to 0.3
    {1: array([0.1]), 2: array([-0.1])}

    The result goes straight to ``OnlineController.step(y, tracker.portions(t, predictions))``.
    """

    def __init__(self, forecast: Forecast | StationaryForecast, *, undeclared: str = "defer") -> None:
        if not isinstance(forecast, (Forecast, StationaryForecast)):
            raise ValidationError(
                f"forecast: expected a Forecast or a StationaryForecast, found {type(forecast).__name__}"
            )
        if undeclared not in _UNDECLARED:
            raise ValidationError(f"undeclared: must be one of {list(_UNDECLARED)}, found {undeclared!r}")
        self.forecast = forecast
        self.undeclared = undeclared
        self._n = forecast.n
        if isinstance(forecast, StationaryForecast):
            # infinite horizon: at step tau, w_{tau + lag} for every declared lag
            self._T: int | None = None
            self._lags = [int(lag) for lag in forecast.lags.tolist()]
        else:
            self._T = forecast.T
            # declared reveal times: at step tau, the indices i with a portion (i, tau)
            self._declared: list[list[int]] = [[] for _ in range(self._T)]
            for i, tau in zip(forecast.t.tolist(), forecast.tau.tolist()):
                self._declared[tau].append(i)
        self.reset()

    def _declared_at(self, tau: int) -> list[int]:
        if self._T is None:
            return [tau + lag for lag in self._lags]
        return self._declared[tau]

    def reset(self, batch: int | None = None) -> None:
        """Start a new run at ``tau = 0``: no prediction yet (all zero, the prior mean).

        ``batch`` is the number of loops run at once (``None``: one loop, vectors of shape (n,)).
        """
        if batch is not None and (isinstance(batch, bool) or not isinstance(batch, (int, np.integer))
                                  or batch < 1):
            raise ValidationError(f"batch: must be a positive integer or None, found {batch!r}")
        self._shape = (self._n,) if batch is None else (int(batch), self._n)
        self._tau = 0
        self._predicted: dict[int, np.ndarray] = {}
        self._sent: dict[int, np.ndarray] = {}

    @property
    def tau(self) -> int:
        """The next step to be handled (0 after :meth:`reset`)."""
        return self._tau

    def handed_on(self, i: int) -> np.ndarray:
        """Sum of the portions of ``w_i`` handed on so far: the controller's hat-w_{i|tau}."""
        val = self._sent.get(int(i))
        return np.zeros(self._shape) if val is None else val.copy()

    def prediction(self, i: int) -> np.ndarray:
        """The latest published prediction of ``w_i`` (zeros before the first one)."""
        val = self._predicted.get(int(i))
        return np.zeros(self._shape) if val is None else val.copy()

    def portions(self, tau: int, predictions: Mapping[int, Any] | None = None) -> dict[int, np.ndarray]:
        """Record the predictions published at ``tau``; return the portions revealed at ``tau``.

        Parameters
        ----------
        tau : int
            The current step; steps must come in order 0, 1, ..., T-1 (without
            end for a stationary forecast).
        predictions : mapping int -> array_like, shape (n,) or (batch, n), optional
            The forecaster's current prediction of ``w_i`` for each ``i`` it
            publishes.  A disturbance it does not mention keeps its previous
            prediction (no revision).

        Returns
        -------
        dict int -> ndarray
            For every ``i`` with a declared portion ``(i, tau)``, the increment
            ``prediction - handed on so far`` (zero when nothing changed).
            Pass it to ``OnlineController.step`` as ``revealed``.

        Raises
        ------
        ForecastError
            ``tau`` out of order, a non-integer key, or (with
            ``undeclared="error"``) a revision the model does not declare.
        DimensionError, ValidationError
            A prediction of the wrong shape, non-numeric or not finite.
        """
        if isinstance(tau, bool) or not isinstance(tau, (int, np.integer)) or int(tau) != self._tau:
            raise ForecastError(
                f"tau: expected step {self._tau} (steps come in order from 0; call reset() to restart), "
                f"found {tau!r}"
            )
        if self._T is not None and self._tau >= self._T:
            raise ForecastError(f"tau: the horizon T={self._T} is reached; call reset()")
        tau = int(tau)
        declared = self._declared_at(tau)
        if self._T is None:  # an endless run: forget disturbances that are past
            for store in (self._predicted, self._sent):
                for i in [i for i in store if i < tau]:
                    del store[i]
        for i, value in (predictions or {}).items():
            if isinstance(i, bool) or not isinstance(i, (int, np.integer)):
                raise ForecastError(f"predictions: key {i!r} at step {tau} is not an integer index")
            i = int(i)
            if i < tau or (self._T is not None and i >= self._T):
                continue  # past disturbances are seen through y; beyond T they do not matter
            name = f"predictions[{i}] at step {tau}"
            arr = np.array(as_number_array(value, name), dtype=float)  # a copy: callers may reuse theirs
            if arr.shape != self._shape:
                raise DimensionError(f"{name}: expected shape {self._shape}, found {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise ValidationError(f"{name}: contains NaN or inf")
            self._predicted[i] = arr
            if self.undeclared == "error" and i not in declared and np.any(arr != self.handed_on(i)):
                raise ForecastError(
                    f"{name}: w_{i} is revised at step {tau}, but the forecast model declares no portion "
                    f"(t={i}, tau={tau}); use undeclared='defer' to hand it on at the next declared reveal"
                )
        out: dict[int, np.ndarray] = {}
        for i in declared:
            pred = self._predicted.get(i)
            sent = self._sent.get(i)
            if pred is None:
                inc = np.zeros(self._shape)
            elif sent is None:
                inc = pred - 0.0
            else:
                inc = pred - sent
            # accumulate exactly as the controller does, so handed_on(i) is its hat-w_{i|tau}
            self._sent[i] = inc.copy() if sent is None else sent + inc
            out[i] = inc
        self._tau = tau + 1
        return out


def portions_from_revisions(
    forecast: Forecast,
    revisions: Iterable[Mapping[int, Any] | None],
    *,
    undeclared: str = "defer",
) -> list[dict[int, np.ndarray]]:
    """Offline version of :class:`RevisionTracker`: one dict of portions per step.

    Parameters
    ----------
    forecast : Forecast
    revisions : iterable of mappings
        ``revisions[tau]`` maps ``i`` to the prediction of ``w_i`` published
        at ``tau`` (``None`` or ``{}``: nothing published).  At most ``T`` of them.
    undeclared : {"defer", "error"}
        As for :class:`RevisionTracker`.

    Returns
    -------
    list of dict
        ``out[tau]`` is what to hand to the controller at step ``tau``.

    Examples
    --------
    >>> from lqgf_opt import Forecast
    >>> f = Forecast.preview([[1.0]], horizon=2, H=2)
    >>> portions_from_revisions(f, [{0: [1.0], 1: [2.0]}, {1: [2.5]}])
    [{0: array([1.]), 1: array([2.])}, {}]
    """
    tracker = RevisionTracker(forecast, undeclared=undeclared)
    return [tracker.portions(tau, preds) for tau, preds in enumerate(revisions)]
