"""The constrained program's optimal causal affine policy, runnable online.

From the solution of the stacked program::

    zhat_0 = x0_mean,  zhat_{t+1} = A_t zhat_t + B_t u_t + hat-w_t + w_mean_t
    eta_t  = y_t - C_t zhat_t                              (purified output)
    u_t    = ubar_t + sum_{s<=t} Y_{t,s} eta_s + sum_{j: tau_j <= t} F_{t,j} zeta_j

where ``hat-w_t`` is the sum of every portion of w_t (all revealed by t),
``zeta_j = G_j^+ p_j`` recovers the standard-normal coordinates of portion
``p_j`` from its value (``G_j`` has full column rank), and ``F_{t,j}`` is the
optimal u-response to those coordinates.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from ..closed_form.controller import BatchedPolicy
from ..exceptions import ForecastError

__all__ = ["AffinePolicy"]


class AffinePolicy(BatchedPolicy):
    """Run the optimal affine policy of a constrained solution (the :class:`~lqgf_opt.Policy` protocol).

    Parameters
    ----------
    system, forecast
        The problem's.
    ubar : ndarray, shape (T, m)
    Y : list of ndarray
        ``Y[t]``: (m, k (t+1)), the gains ``[Y_{t,0} ... Y_{t,t}]``.
    F : dict
        ``F[(t, j)]``: (m, r_j), the u-response of step t to portion j's coordinates.
    G : list of ndarray
        ``G[j]``: (n, r_j), portion j's covariance square root.

    Examples
    --------
    >>> from lqgf_opt import load_problem, solve
    >>> pol = solve(load_problem("examples/robot_constrained.json")).policy()  # doctest: +SKIP
    >>> pol.reset(); u0 = pol.step([0.0, 0.0], {...})  # doctest: +SKIP
    """

    def __init__(self, system, forecast, ubar, Y, F, G, name: str = "constrained") -> None:
        self.system, self.forecast, self.name = system, forecast, name
        self._T, self._n, self._m, self._k = system.T, system.n, system.m, system.k
        self._ubar = np.asarray(ubar, dtype=float)
        self._Y = [np.asarray(y, dtype=float) for y in Y]
        self._F = {key: np.asarray(val, dtype=float) for key, val in F.items()}
        self._Gpinv = [np.linalg.pinv(g) if g.shape[1] else np.zeros((0, self._n)) for g in G]
        self._by_tau: list[dict[int, int]] = [dict() for _ in range(self._T)]
        self._zero = []
        for j, (i, tau) in enumerate(zip(forecast.t.tolist(), forecast.tau.tolist())):
            self._by_tau[tau][i] = j
            self._zero.append(G[j].shape[1] == 0)
        self._by_step: list[list[int]] = [[] for _ in range(self._T)]
        for (t, j) in sorted(self._F):
            self._by_step[t].append(j)
        self.reset()

    def reset(self, batch: int | None = None) -> None:
        """Start a new run: zhat_0 = x0_mean, no outputs, no portions."""
        lead = self._start(batch)
        self._zhat = np.zeros(lead + (self._n,)) + self.system.x0_mean
        self._eta: list[np.ndarray] = []
        self._zeta: dict[int, np.ndarray] = {}
        self._what: dict[int, np.ndarray] = {}

    def step(self, y: Any, revealed: Mapping[int, Any] | None = None) -> np.ndarray:
        """Consume y_t and the portions revealed at t; return u_t.

        Raises
        ------
        ForecastError
            An undeclared portion, or a declared one (of non-zero covariance) missing.
        DimensionError
            Wrong shapes, or the horizon is reached.
        """
        t = self._check_step()
        s = self.system
        y = self._vector(y, self._k, f"y[{t}]")
        revealed = {} if revealed is None else revealed
        declared = self._by_tau[t]
        for i, val in revealed.items():
            if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or int(i) not in declared:
                raise ForecastError(f"revealed[{i!r}] at step {t}: no portion of w_{i} is declared "
                                    f"with tau={t}")
            j = declared[int(i)]
            p = self._vector(val, self._n, f"revealed[{i}] at step {t}")
            self._zeta[j] = p @ self._Gpinv[j].T
            self._what[int(i)] = self._what[int(i)] + p if int(i) in self._what else p.copy()
        for i, j in declared.items():
            if i not in revealed and not self._zero[j]:
                raise ForecastError(f"revealed: portion (t={i}, tau={t}) is declared but was not "
                                    f"handed in at step {t}")
        self._eta.append(y - self._zhat @ s.C[t].T)
        eta = np.concatenate(self._eta, axis=-1)
        u = eta @ self._Y[t].T + self._ubar[t]
        for j in self._by_step[t]:
            zj = self._zeta.get(j)
            if zj is not None:
                u = u + zj @ self._F[(t, j)].T
        nxt = self._zhat @ s.A[t].T + u @ s.B[t].T + s.w_mean[t]
        wt = self._what.pop(t, None)
        if wt is not None:
            nxt = nxt + wt
        self._zhat = nxt
        self._t = t + 1
        return u
