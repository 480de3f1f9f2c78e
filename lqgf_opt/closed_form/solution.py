"""Result objects of the closed-form solver."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ..exceptions import ForecastError
from ..model.forecast import Forecast
from ..model.system import LQGSystem

if TYPE_CHECKING:
    from .controller import OnlineController

__all__ = ["Cost", "Solution"]


@dataclass(frozen=True)
class Cost:
    """Decomposition of the optimal average cost (Eq. 25) and of the forecast's value.

    Attributes
    ----------
    total : float
        J* = lqr + est.
    lqr : float
        Tr(P_0 X) + sum Tr(N_0 hat-W) + sum_t Tr(P_{t+1} tilde-W_t).
    est : float
        sum_{t=0}^{T} Tr((Q_t - P_t) Sigma_t) + sum_{t=1}^{T} Tr(P_t A_{t-1} Sigma_{t-1} A_{t-1}').
    forecast : float
        The forecast portions' share of ``lqr``: sum over portions of Tr(N_0 hat-W).
    classical : float
        Eq. 12: the optimal cost of the same system when the forecast is ignored
        (W_t = tilde-W_t + hat-W_t, no feedforward).
    classical_est : float
        ``est`` of the classical problem.
    value : float
        classical - total, the value of the forecast.
    value_control : float
        sum over portions of Tr((P_{t+1} - N_0) hat-W): the feedforward's share of ``value``.
    value_filter : float
        classical_est - est: the filter's share of ``value``.
    """

    total: float
    lqr: float
    est: float
    forecast: float
    classical: float
    classical_est: float
    value: float
    value_control: float
    value_filter: float

    def to_json(self) -> dict[str, float]:
        """JSON-ready dict.  Results serialise with ``to_json``; problem-file objects with ``to_dict``."""
        return {k: float(v) for k, v in self.__dict__.items()}


@dataclass(frozen=True, eq=False)
class Solution:
    """Closed-form solution of the LQG problem with forecast.

    All arrays have time on the leading axis.

    Attributes
    ----------
    system : LQGSystem
    forecast : Forecast
    cost : Cost
    P : (T+1, n, n)          Riccati matrices, P[T] = Q_T
    K : (T, m, n)            feedback gains
    S : (T, m, m)            R_t + B_t' P_{t+1} B_t
    Sigma_pred : (T+1, n, n) Sigma_{t|t-1}, Sigma_pred[0] = X
    Sigma : (T+1, n, n)      Sigma_t
    L : (T+1, n, k)          forecast-aware Kalman gains
    Sigma_classical : (T+1, n, n)  Sigma_t of the filter that ignores the forecast
    L_classical : (T+1, n, k)
    F : (T, m, n)            S_t^{-1} B_t'
    Acl : (T, n, n)          A_t + B_t K_t
    N0 : (K, n, n)           N_0 of portion k, aligned with ``forecast.t`` / ``forecast.tau``
    savings : (K,)           Tr((P_{t+1} - N_0) hat-W) per portion
    M_i, M_j, M_stored       the coupling matrices M_{i,j} the forecast needs (use :meth:`M`)
    ff_t, ff_i, ff_gain, ff_start
                             feedforward gains G_{t,i}, sorted by (t, i) (use :meth:`feedforward`)
    """

    system: LQGSystem
    forecast: Forecast
    cost: Cost
    P: np.ndarray
    K: np.ndarray
    S: np.ndarray
    F: np.ndarray
    Acl: np.ndarray
    Sigma_pred: np.ndarray
    Sigma: np.ndarray
    L: np.ndarray
    Sigma_classical: np.ndarray
    L_classical: np.ndarray
    N0: np.ndarray
    savings: np.ndarray
    M_i: np.ndarray
    M_j: np.ndarray
    M_stored: np.ndarray
    ff_t: np.ndarray
    ff_i: np.ndarray
    ff_gain: np.ndarray
    ff_start: np.ndarray

    def __repr__(self) -> str:
        s = self.system
        return (f"Solution(J*={self.cost.total:.8g}, T={s.T}, n={s.n}, m={s.m}, k={s.k}, "
                f"forecast {self.forecast.model!r} with {self.forecast.K} portions)")

    def N0_at(self, t: int, tau: int) -> np.ndarray:
        """N_0(hat-w_t^(tau)) of a declared portion, shape (n, n)."""
        return self.N0[self.forecast.index(t, tau)]

    def M(self, i: int, t: int) -> np.ndarray:
        """Coupling matrix M_{i,t} (Eq. 19) for 0 <= t <= i + 1 <= T, shape (n, n).

        M_{i,i+1} = P_{i+1} by convention.  Pairs needed by the forecast are
        stored; any other pair is computed on demand as P_{i+1} Acl_i ... Acl_t.
        """
        T = self.system.T
        if not (0 <= i < T and 0 <= t <= i + 1):
            raise ForecastError(f"M(i={i}, t={t}): need 0 <= i < T={T} and 0 <= t <= i + 1")
        lo = np.searchsorted(self.M_j, t, side="left")
        hi = np.searchsorted(self.M_j, t, side="right")
        hit = lo + np.nonzero(self.M_i[lo:hi] == i)[0]
        if hit.size:
            return self.M_stored[hit[0]].copy()
        out = self.P[i + 1].copy()
        for s in range(i, t - 1, -1):
            out = out @ self.Acl[s]
        return out

    def feedforward(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        """Feedforward of step t: indices i and gains G_{t,i}, shapes (q,) and (q, m, n).

        The optimal input is ``u_t = K_t x-hat_t - sum_q G[q] hat-w_{i[q]|t}``.
        """
        a, b = self.ff_start[t], self.ff_start[t + 1]
        return self.ff_i[a:b], self.ff_gain[a:b]

    def controller(self) -> "OnlineController":
        """A fresh :class:`lqgf_opt.OnlineController` running this solution."""
        from .controller import OnlineController

        return OnlineController(self)

    #: Top-level keys of :meth:`to_json`, in output order.
    JSON_FIELDS = ("horizon", "dimensions", "cost", "P", "K", "Sigma", "L", "N0")

    def to_json(self, fields: Any = None) -> dict[str, Any]:
        """The JSON object printed by ``lqgf solve --json``.

        Parameters
        ----------
        fields : iterable of str, optional
            Keys to include (a subset of :attr:`JSON_FIELDS`); default all.
            Only the selected arrays are converted, which is what makes
            ``--fields cost`` fast on long horizons.

        Raises
        ------
        ValidationError
            An unknown field name.
        """
        from ..exceptions import ValidationError

        build = {
            "horizon": lambda: self.system.T,
            "dimensions": lambda: {"n": self.system.n, "m": self.system.m, "k": self.system.k},
            "cost": self.cost.to_json,
            "P": self.P.tolist,
            "K": self.K.tolist,
            "Sigma": self.Sigma.tolist,
            "L": self.L.tolist,
            "N0": lambda: [
                {"t": int(a), "tau": int(b), "matrix": c.tolist(), "saving": float(s)}
                for a, b, c, s in zip(self.forecast.t, self.forecast.tau, self.N0, self.savings)
            ],
        }
        chosen = self.JSON_FIELDS if fields is None else tuple(fields)
        unknown = [f for f in chosen if f not in build]
        if unknown:
            raise ValidationError(
                f"fields: unknown field(s) {unknown}; choose from {', '.join(self.JSON_FIELDS)}"
            )
        return {f: build[f]() for f in self.JSON_FIELDS if f in chosen}
