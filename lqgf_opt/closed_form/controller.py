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

from typing import TYPE_CHECKING, Mapping

import numpy as np

from ..exceptions import ForecastError
from ..policy import BatchedPolicy, LinearLoop, Policy

if TYPE_CHECKING:
    from .solution import Solution

__all__ = ["Policy", "BatchedPolicy", "LinearLoop", "OnlineController"]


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
        if s.has_means:
            return self._advance(t, y, s.C[t], sol.L[t], sol.K[t], idx, gains, s.A[t], s.B[t],
                                 predict=True, offset=sol.offset[t], wbar=s.w_mean[t])
        return self._advance(t, y, s.C[t], sol.L[t], sol.K[t], idx, gains, s.A[t], s.B[t], predict=True)
