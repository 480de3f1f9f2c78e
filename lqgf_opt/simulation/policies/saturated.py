"""The saturated law: the closed-form optimal law with u clipped to a box.

The natural engineering baseline for input constraints: run pi* (Eq. 21)
and clip each input to ``[lower, upper]``.  The controller's predictor is
told the input actually applied, ``x-hat_{t+1|t} = A x-hat_t + B clip(u_t) + ...``,
so the estimate stays the conditional mean of the state given the outputs
and the clipped inputs.  The law is nonlinear: it is evaluated by Monte
Carlo, not by exact covariance propagation.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Mapping

import numpy as np

from ...closed_form.controller import OnlineController
from ...exceptions import DimensionError, ValidationError

if TYPE_CHECKING:
    from ...closed_form.solution import Solution

__all__ = ["SaturatedController"]


def _bounds(value: Any, m: int, name: str, fill: float) -> np.ndarray:
    arr = np.full(m, fill) if value is None else np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(m, float(arr))
    if arr.shape != (m,):
        raise DimensionError(f"{name}: expected {m} entries (the input dimension), found shape {arr.shape}")
    if np.any(np.isnan(arr)):
        i = int(np.flatnonzero(np.isnan(arr))[0])
        raise ValidationError(f"{name}[{i}]: must be a number (use +-inf for no bound)")
    return arr


class SaturatedController(OnlineController):
    """The optimal law of a closed-form solution with its inputs clipped to a box.

    Parameters
    ----------
    solution : Solution
        Closed-form solution of the problem without constraints.
    lower, upper : float or array_like of shape (m,), optional
        The box; ``None`` (or +-inf entries) means unbounded on that side.

    Raises
    ------
    DimensionError
        A bound of the wrong length.
    ValidationError
        A NaN bound, or ``lower[i] > upper[i]``.

    Examples
    --------
    >>> from lqgf_opt import LQGSystem, Forecast, solve
    >>> sys = LQGSystem.create(1, 1, 1, 1, 1, 1, 1, horizon=3)
    >>> ctrl = SaturatedController(solve(sys, Forecast.preview(1, horizon=3, H=1)), -0.1, 0.1)
    >>> ctrl.reset()
    >>> float(abs(ctrl.step([5.0], {0: [0.0]})[0]))
    0.1
    """

    def __init__(self, solution: "Solution", lower: Any = None, upper: Any = None) -> None:
        m = solution.system.m
        self.lower = _bounds(lower, m, "lower", -np.inf)
        self.upper = _bounds(upper, m, "upper", np.inf)
        bad = np.flatnonzero(self.lower > self.upper)
        if bad.size:
            i = int(bad[0])
            raise ValidationError(f"lower[{i}]: must not exceed upper[{i}], found "
                                  f"{self.lower[i]:g} > {self.upper[i]:g}")
        super().__init__(solution)

    def step(self, y, revealed: Mapping[int, np.ndarray] | None = None) -> np.ndarray:
        """Consume y_t and the portions revealed at t; return the clipped u_t."""
        u = super().step(y, revealed)
        t = self._t - 1
        applied = np.clip(u, self.lower, self.upper)
        # the prediction used the unclipped u; correct it to the input the plant receives
        self._xpred = self._xpred + (applied - u) @ self.solution.system.B[t].T
        return applied
