"""Result objects of the stationary (infinite-horizon) solver."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ..exceptions import ForecastError
from ..model.stationary import INFINITE, StationaryForecast, StationarySystem

if TYPE_CHECKING:
    from .stationary_controller import StationaryController

__all__ = ["StationaryCost", "StationarySolution"]


@dataclass(frozen=True)
class StationaryCost:
    """Per-step average cost of the stationary problem and its decomposition.

    Every field is an average per step, lim (1/T) E[J_T]; the fields mirror
    :class:`lqgf_opt.Cost` (``docs/theory.md``, §12).

    Attributes
    ----------
    total : float
        The optimal per-step cost, lqr + est (also :attr:`per_step`).
    lqr : float
        Tr(P tilde-W) + sum_l Tr(N0(l) hat-W^(l)).
    est : float
        Tr((Q - P) Sigma) + Tr(P A Sigma A').
    forecast : float
        sum_l Tr(N0(l) hat-W^(l)), the portions' share of ``lqr``.
    classical : float
        The per-step cost of stationary LQG with the forecast ignored.
    classical_est : float
    value : float
        classical - total.
    value_control : float
        sum_l Tr((P - N0(l)) hat-W^(l)).
    value_filter : float
        classical_est - est.
    mean : float
        Always 0: a stationary problem has no known means (the key matches
        :class:`lqgf_opt.Cost`).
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
    mean: float = 0.0

    @property
    def per_step(self) -> float:
        """The optimal average cost per step (= ``total``)."""
        return self.total

    def as_dict(self) -> dict[str, float]:
        out = {k: float(v) for k, v in self.__dict__.items()}
        out["per_step"] = float(self.total)
        return out


@dataclass(frozen=True, eq=False)
class StationarySolution:
    """Closed-form solution of the stationary LQG problem with forecast.

    No array has a time axis.

    Attributes
    ----------
    system : StationarySystem
    forecast : StationaryForecast
    cost : StationaryCost
    P : (n, n)                 stabilising solution of the control DARE
    K : (m, n)                 feedback gain, u = K x-hat + feedforward (paper's sign)
    S : (m, m)                 R + B'PB
    F : (m, n)                 S^{-1} B'
    Acl : (n, n)               A + BK
    Lam : (n, n)               B S^{-1} B'
    Sigma_pred, Sigma : (n, n) forecast-aware filter: Sigma_{t|t-1}, Sigma_t
    L : (n, k)                 its gain (x-hat_t = x-hat_{t|t-1} + L (y - C x-hat_{t|t-1}))
    Sigma_pred_classical, Sigma_classical, L_classical
                               the filter that ignores the forecast
    N0 : (K, n, n)             N_0 of the portion of each lag, aligned with ``forecast.lags``
    savings : (K,)             Tr((P - N0) hat-W^(l))
    M : (D, n, n)              M_j = P Acl^j, j = 0..max lag
    ff_gain : (D, m, n)        G_j = F M_j', acting on hat-w_{t+j|t}
    control_radius, filter_radius : float
                               spectral radii of A + BK and A(I - LC)
    """

    system: StationarySystem
    forecast: StationaryForecast
    cost: StationaryCost
    P: np.ndarray
    K: np.ndarray
    S: np.ndarray
    F: np.ndarray
    Acl: np.ndarray
    Lam: np.ndarray
    Sigma_pred: np.ndarray
    Sigma: np.ndarray
    L: np.ndarray
    Sigma_pred_classical: np.ndarray
    Sigma_classical: np.ndarray
    L_classical: np.ndarray
    N0: np.ndarray
    savings: np.ndarray
    M: np.ndarray
    ff_gain: np.ndarray
    control_radius: float
    filter_radius: float

    stationary = True

    def __repr__(self) -> str:
        s, fc = self.system, self.forecast
        return (f"StationarySolution(J* per step={self.cost.total:.8g}, n={s.n}, m={s.m}, k={s.k}, "
                f"forecast {fc.model!r} with lags {fc.lags.tolist()})")

    def N0_at(self, lag: int) -> np.ndarray:
        """N_0 of the portion of lag ``lag``, shape (n, n)."""
        hit = np.nonzero(self.forecast.lags == lag)[0]
        if hit.size == 0:
            raise ForecastError(f"no portion of lag {lag} is declared (lags: {self.forecast.lags.tolist()})")
        return self.N0[hit[0]].copy()

    def feedforward(self) -> np.ndarray:
        """G_j for j = 0..max lag, shape (D, m, n): u_t = K x-hat_t - sum_j G_j hat-w_{t+j|t}."""
        return self.ff_gain.copy()

    def controller(self) -> "StationaryController":
        """A fresh :class:`~lqgf_opt.closed_form.stationary_controller.StationaryController`."""
        from .stationary_controller import StationaryController

        return StationaryController(self)

    def to_statespace(self, dt: Any = True):
        """The controller as a discrete-time python-control ``StateSpace`` (``control`` extra).

        See :func:`lqgf_opt.interop.control.controller_statespace`.
        """
        from ..interop.control import controller_statespace

        return controller_statespace(self, dt=dt)

    JSON_FIELDS = ("horizon", "dimensions", "cost", "P", "K", "Sigma", "L", "N0")

    def to_json(self, fields: Any = None) -> dict[str, Any]:
        """The JSON object printed by ``lqgf solve --json`` (no time axis; costs per step).

        Parameters
        ----------
        fields : iterable of str, optional
            Keys to include (a subset of :attr:`JSON_FIELDS`); default all.

        Raises
        ------
        ValidationError
            An unknown field name.
        """
        from ..exceptions import ValidationError

        s = self.system
        build = {
            "horizon": lambda: INFINITE,
            "dimensions": lambda: {"n": s.n, "m": s.m, "k": s.k},
            "cost": self.cost.as_dict,
            "P": self.P.tolist,
            "K": self.K.tolist,
            "Sigma": self.Sigma.tolist,
            "L": self.L.tolist,
            "N0": lambda: [{"lag": int(a), "matrix": c.tolist(), "saving": float(v)}
                           for a, c, v in zip(self.forecast.lags, self.N0, self.savings)],
        }
        chosen = self.JSON_FIELDS if fields is None else tuple(fields)
        unknown = [f for f in chosen if f not in build]
        if unknown:
            raise ValidationError(f"fields: unknown field(s) {unknown}; choose from {', '.join(self.JSON_FIELDS)}")
        return {f: build[f]() for f in self.JSON_FIELDS if f in chosen}
