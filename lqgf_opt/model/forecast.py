"""Disturbance forecast models.

The disturbance is split into independent zero-mean Gaussian parts::

    w_t = sum_{tau <= t} hat-w_t^(tau) + tilde-w_t,
    hat-w_t^(tau) ~ N(0, hat-W_t^(tau))   revealed to the controller at time tau,
    tilde-w_t     ~ N(0, tilde-W_t)       never revealed.

Portions are stored sparsely: three aligned arrays ``t`` (K,), ``tau`` (K,)
and ``cov`` (K, n, n), sorted by (t, tau); never a dense T x T x n x n array.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Iterable, Mapping

import numpy as np

from ._validate import as_matrix, as_sequence, check_covariance, check_int, check_real, describe
from ..exceptions import DimensionError, ForecastError
from .stationary import StationaryForecast, is_infinite

__all__ = ["Forecast", "WINDOW_CONVENTIONS", "ForecastModel", "FORECAST_MODELS"]

#: Window conventions of the Sec. IV-B family (the paper is ambiguous, see docs/theory.md).
#: ``"lookahead"``: tau in {max(0, t-H+1), ..., t}  (H portions; nothing known at t-H).
#: ``"ratio"``: tau in {max(0, t-H), ..., t}  (H+1 portions; the literal range of the
#: ratio formula hat-W_t^(tau-1) = alpha hat-W_t^(tau), max(0, t-H+1) <= tau <= t-1).
WINDOW_CONVENTIONS = ("lookahead", "ratio")


def _frozen(arr: np.ndarray, dtype: Any = float) -> np.ndarray:
    arr = np.ascontiguousarray(arr, dtype=dtype)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Forecast:
    """A forecast model: the unforecastable covariances and the revealed portions.

    Build one with :meth:`explicit`, :meth:`window`, :meth:`preview` or
    :meth:`none`.

    Attributes
    ----------
    T, n : int
        Horizon and state dimension.
    unforecast : ndarray, shape (T, n, n)
        tilde-W_t, covariance of the part of w_t that is never revealed.
    t, tau : ndarray of int, shape (K,)
        Portion k belongs to w_{t[k]} and is revealed at time tau[k] <= t[k].
        Sorted by (t, tau); each pair appears at most once.
    cov : ndarray, shape (K, n, n)
        hat-W_{t[k]}^{(tau[k])}.
    model : str
        ``"explicit"``, ``"window"``, ``"preview"`` or ``"none"``.
    params : dict
        The model's parameters as given (for file output and reports).
    """

    T: int
    n: int
    unforecast: np.ndarray
    t: np.ndarray
    tau: np.ndarray
    cov: np.ndarray
    model: str = "explicit"
    params: Mapping[str, Any] = field(default_factory=dict)

    # ------------------------------------------------------------------ builders
    @classmethod
    def _build(cls, T, n, unforecast, t, tau, cov, model, params, *, merge=False):
        t = np.asarray(t, dtype=np.int64).reshape(-1)
        tau = np.asarray(tau, dtype=np.int64).reshape(-1)
        cov = np.asarray(cov, dtype=float).reshape(-1, n, n)
        order = np.lexsort((tau, t))
        t, tau, cov = t[order], tau[order], cov[order]
        if t.size:
            dup = np.nonzero((t[1:] == t[:-1]) & (tau[1:] == tau[:-1]))[0]
            if dup.size and merge:
                keys = t * (T + 1) + tau
                uniq, inverse = np.unique(keys, return_inverse=True)
                merged = np.zeros((uniq.size, n, n))
                np.add.at(merged, inverse, cov)
                t, tau, cov = uniq // (T + 1), uniq % (T + 1), merged
            elif dup.size:
                j = dup[0]
                raise ForecastError(
                    f"forecast.portions: portion (t={t[j]}, tau={tau[j]}) is declared twice; "
                    "merge the two by adding their covariances"
                )
        return cls(
            T=T, n=n, unforecast=_frozen(unforecast), t=_frozen(t, np.int64),
            tau=_frozen(tau, np.int64), cov=_frozen(cov), model=model, params=dict(params),
        )

    @classmethod
    def explicit(
        cls,
        unforecast: Any,
        portions: Iterable[Any],
        *,
        horizon: int,
        n: int | None = None,
    ) -> "Forecast":
        """Any set of portions plus the unforecastable covariances.

        Parameters
        ----------
        unforecast : array_like
            tilde-W_t: one (n, n) matrix or ``horizon`` of them.
        portions : iterable
            Each item is a mapping ``{"t": t, "tau": tau, "cov": cov}`` or a
            tuple ``(t, tau, cov)`` with ``0 <= tau <= t < horizon``.
        horizon : int
            T.
        n : int, optional
            State dimension, checked against the matrices.

        Raises
        ------
        ForecastError
            A portion with tau > t, t >= T, a negative index, or a duplicate.
        DimensionError, ValidationError
            Shapes, NaN/inf, asymmetric or indefinite covariances.

        Examples
        --------
        >>> f = Forecast.explicit([[0.5]], [(3, 1, [[0.5]])], horizon=5)
        >>> f.t.tolist(), f.tau.tolist()
        ([3], [1])
        """
        if is_infinite(horizon):
            return StationaryForecast.explicit(unforecast, portions, n=n)
        T = check_int(horizon, "horizon", 1)
        Wt = as_sequence(unforecast, "forecast.unforecast", T, None if n is None else (n, n))
        n_ = Wt.shape[1]
        if Wt.shape[2] != n_:
            raise DimensionError(f"forecast.unforecast: must be square, found shape {Wt.shape[1:]}")
        Wt = check_covariance(Wt, "forecast.unforecast")
        ts, taus, covs = [], [], []
        for j, p in enumerate(portions):
            name = f"forecast.portions[{j}]"
            if isinstance(p, Mapping):
                extra = set(p) - {"t", "tau", "cov"}
                if extra:
                    raise ForecastError(f"{name}: unknown key(s) {sorted(extra)}; expected t, tau, cov")
                missing = {"t", "tau", "cov"} - set(p)
                if missing:
                    raise ForecastError(f"{name}: missing key(s) {sorted(missing)}")
                tj, tauj, cj = p["t"], p["tau"], p["cov"]
            elif isinstance(p, (str, bytes)) or not isinstance(p, (list, tuple)):
                raise ForecastError(f"{name}: expected a {{t, tau, cov}} table or a (t, tau, cov) tuple, "
                                    f"found {describe(p)}")
            else:
                try:
                    tj, tauj, cj = p
                except (TypeError, ValueError):
                    raise ForecastError(f"{name}: expected (t, tau, cov) or a mapping with those keys") from None
            tj = check_int(tj, f"{name}.t", 0)
            tauj = check_int(tauj, f"{name}.tau", 0)
            if tj >= T:
                raise ForecastError(f"{name}.t: t={tj} is outside the horizon 0..{T - 1}")
            if tauj > tj:
                raise ForecastError(
                    f"{name}.tau: tau={tauj} > t={tj}; a portion of w_t must be revealed at or before t"
                )
            cj = as_matrix(cj, f"{name}.cov", (n_, n_))
            ts.append(tj)
            taus.append(tauj)
            covs.append(check_covariance(cj, f"{name}.cov", per_step=False))
        cov = np.stack(covs) if covs else np.zeros((0, n_, n_))
        return cls._build(T, n_, Wt, ts, taus, cov, "explicit", {})

    @classmethod
    def window(
        cls,
        W: Any,
        *,
        horizon: int,
        H: int,
        gamma: float,
        alpha: float,
        convention: str = "lookahead",
    ) -> "Forecast":
        """The paper's Sec. IV-B family.

        hat-W_t = gamma W_t is spread over the window of reveal times with
        hat-W_t^(tau-1) = alpha hat-W_t^(tau), renormalised over the taus that
        exist (the first steps have fewer), and tilde-W_t = (1 - gamma) W_t.

        Parameters
        ----------
        W : array_like
            Total covariance W_t, one matrix or ``horizon`` of them.
        horizon : int
        H : int
            Lookahead, H >= 1.
        gamma : float
            Forecastable share, 0 <= gamma <= 1.
        alpha : float
            Ratio between consecutive reveal times, alpha > 0 (alpha > 1 puts
            more weight on earlier reveals).
        convention : {"lookahead", "ratio"}
            ``"lookahead"`` (default): tau in {max(0, t-H+1), ..., t}.
            ``"ratio"``: tau in {max(0, t-H), ..., t}. See ``docs/theory.md``.
        ``horizon="infinite"`` returns the stationary model
        (:class:`~lqgf_opt.model.stationary.StationaryForecast`).

        Examples
        --------
        >>> f = Forecast.window([[1.0]], horizon=4, H=2, gamma=0.5, alpha=1.0)
        >>> [(int(a), int(b)) for a, b in zip(f.t, f.tau)]
        [(0, 0), (1, 0), (1, 1), (2, 1), (2, 2), (3, 2), (3, 3)]
        """
        if is_infinite(horizon):
            return StationaryForecast.window(W, H=H, gamma=gamma, alpha=alpha, convention=convention)
        T = check_int(horizon, "horizon", 1)
        H = check_int(H, "forecast.H", 1)
        gamma = check_real(gamma, "forecast.gamma")
        if not 0.0 <= gamma <= 1.0:
            raise ForecastError(f"forecast.gamma: must lie in [0, 1], found {gamma}")
        alpha = check_real(alpha, "forecast.alpha")
        if alpha <= 0.0:
            raise ForecastError(f"forecast.alpha: must be > 0, found {alpha}")
        if convention not in WINDOW_CONVENTIONS:
            raise ForecastError(
                f"forecast.convention: must be one of {list(WINDOW_CONVENTIONS)}, found {convention!r}"
            )
        Wfull = cls._total(W, T)
        n = Wfull.shape[1]
        depth = H if convention == "lookahead" else H + 1
        ts, taus, weights = [], [], []
        log_a = np.log(alpha)
        for t in range(T):
            lags = np.arange(min(depth, t + 1))  # lag = t - tau
            # alpha**lag normalised in log space so huge/small alpha cannot overflow
            logw = lags * log_a
            w = np.exp(logw - logw.max())
            ts.append(np.full(lags.size, t))
            taus.append(t - lags)
            weights.append(w / w.sum())
        t_arr = np.concatenate(ts)
        tau_arr = np.concatenate(taus)
        wts = np.concatenate(weights)
        cov = gamma * wts[:, None, None] * Wfull[t_arr]
        params = {"W": _encode(Wfull), "H": H, "gamma": gamma, "alpha": alpha, "convention": convention}
        return cls._build(T, n, (1.0 - gamma) * Wfull, t_arr, tau_arr, cov, "window", params)

    @classmethod
    def preview(cls, W: Any, *, horizon: int, H: int) -> "Forecast":
        """Perfect H-step preview: w_t is revealed whole at tau = max(0, t-H+1).

        H = 1 means w_t is known at time t; there is no unforecastable part.
        ``horizon="infinite"`` gives the stationary model.
        """
        if is_infinite(horizon):
            return StationaryForecast.preview(W, H=H)
        T = check_int(horizon, "horizon", 1)
        H = check_int(H, "forecast.H", 1)
        Wfull = cls._total(W, T)
        t_arr = np.arange(T)
        tau_arr = np.maximum(0, t_arr - H + 1)
        return cls._build(
            T, Wfull.shape[1], np.zeros_like(Wfull), t_arr, tau_arr, Wfull.copy(), "preview",
            {"W": _encode(Wfull), "H": H},
        )

    @classmethod
    def none(cls, W: Any, *, horizon: int) -> "Forecast":
        """No forecast: the classical LQG problem, tilde-W_t = W_t (``horizon="infinite"``: stationary)."""
        if is_infinite(horizon):
            return StationaryForecast.none(W)
        T = check_int(horizon, "horizon", 1)
        Wfull = cls._total(W, T)
        n = Wfull.shape[1]
        return cls._build(T, n, Wfull, [], [], np.zeros((0, n, n)), "none", {"W": _encode(Wfull)})

    @staticmethod
    def _total(W: Any, T: int) -> np.ndarray:
        Wfull = as_sequence(W, "forecast.W", T)
        if Wfull.shape[1] != Wfull.shape[2]:
            raise DimensionError(f"forecast.W: must be square, found shape {Wfull.shape[1:]}")
        return check_covariance(Wfull, "forecast.W")

    # ------------------------------------------------------------------ queries
    @property
    def K(self) -> int:
        """Number of declared portions."""
        return int(self.t.size)

    @cached_property
    def forecastable(self) -> np.ndarray:
        """hat-W_t = sum_tau hat-W_t^(tau), shape (T, n, n) (read-only)."""
        out = np.zeros((self.T, self.n, self.n))
        if self.K:
            starts = np.flatnonzero(np.concatenate(([True], self.t[1:] != self.t[:-1])))
            out[self.t[starts]] = np.add.reduceat(self.cov, starts, axis=0)
        return _frozen(out)

    @cached_property
    def total(self) -> np.ndarray:
        """W_t = tilde-W_t + hat-W_t, shape (T, n, n) (read-only)."""
        return _frozen(self.unforecast + self.forecastable)

    def index(self, t: int, tau: int) -> int:
        """Position of portion (t, tau) in the arrays, or raise ForecastError."""
        hit = np.nonzero((self.t == t) & (self.tau == tau))[0]
        if hit.size == 0:
            raise ForecastError(f"no portion (t={t}, tau={tau}) is declared")
        return int(hit[0])

    def revealed_at(self, tau: int) -> np.ndarray:
        """Indices of the portions revealed at time ``tau``."""
        return np.nonzero(self.tau == tau)[0]

    def earliest(self) -> "Forecast":
        """The same portions, all revealed at tau = 0 (portions of one w_t merged)."""
        return Forecast._build(
            self.T, self.n, np.array(self.unforecast), self.t, np.zeros_like(self.tau),
            np.array(self.cov), "explicit", {"derived_from": self.model, "reveal": "earliest"},
            merge=True,
        )

    def truncated(self, h: int) -> "Forecast":
        """Drop the reveal of every portion earlier than t - h + 1 (delay it to t - h + 1).

        This is what a controller that only looks h steps ahead can use.
        """
        h = check_int(h, "h", 1)
        tau = np.maximum(self.tau, self.t - h + 1)
        return Forecast._build(
            self.T, self.n, np.array(self.unforecast), self.t, tau, np.array(self.cov),
            "explicit", {"derived_from": self.model, "truncated": h}, merge=True,
        )

    def ignored(self) -> "Forecast":
        """The classical problem: every portion folded into tilde-W."""
        return Forecast._build(
            self.T, self.n, self.total, [], [], np.zeros((0, self.n, self.n)), "none",
            {"W": _encode(self.total)},
        )

    def to_dict(self) -> dict[str, Any]:
        """Problem-file representation of this forecast (keys from :data:`FORECAST_MODELS`)."""
        spec = FORECAST_MODELS.get(self.model)
        if spec is not None and spec.name != "explicit":
            return {"model": self.model, **{k: self.params[k] for k in spec.keys if k in self.params}}
        return {
            "model": "explicit",
            "unforecast": _encode(self.unforecast),
            "portions": [
                {"t": int(a), "tau": int(b), "cov": c.tolist()}
                for a, b, c in zip(self.t, self.tau, self.cov)
            ],
        }

    def __repr__(self) -> str:
        shown = ", ".join(f"{k}={v!r}" for k, v in self.params.items() if k != "W")
        return (f"Forecast(model={self.model!r}, T={self.T}, n={self.n}, K={self.K} portions"
                f"{', ' + shown if shown else ''})")

    def check_against(self, T: int, n: int) -> None:
        """Raise unless this forecast fits a system of horizon T and state dimension n."""
        if self.T != T:
            raise DimensionError(f"forecast: horizon {self.T} differs from the system horizon {T}")
        if self.n != n:
            raise DimensionError(
                f"forecast: Incompatible dimensions of W matrix; expected ({n}, {n}) "
                f"but found ({self.n}, {self.n})"
            )


@dataclass(frozen=True)
class ForecastModel:
    """One forecast model of the problem files: its keys and its builder.

    Attributes
    ----------
    name : str
        The ``model`` value.
    required, optional : tuple of str
        The keys of the ``forecast`` table besides ``model``.
    build : callable
        ``build(table, horizon, n) -> Forecast or StationaryForecast``, with
        ``horizon`` an int or ``"infinite"`` and ``n`` the state dimension.
    summary : str
        One line for the docs.
    """

    name: str
    required: tuple[str, ...]
    optional: tuple[str, ...]
    build: Any
    summary: str

    @property
    def keys(self) -> tuple[str, ...]:
        """Required then optional keys, in file order."""
        return self.required + self.optional


def _explicit_from_table(fd: Mapping[str, Any], horizon: Any, n: int) -> Any:
    from ..exceptions import ProblemFileError

    if not isinstance(fd["portions"], list):
        if is_infinite(horizon):
            raise ProblemFileError("forecast.portions: expected a list of {lag, cov} tables "
                                   "(a stationary portion is revealed lag steps ahead)")
        raise ProblemFileError("forecast.portions: expected a list of {t, tau, cov} tables")
    return Forecast.explicit(fd["unforecast"], fd["portions"], horizon=horizon, n=n)


#: The forecast models of the problem files, in the order the docs list them: the
#: parser, :meth:`Forecast.to_dict` and the README's model table all read this.
FORECAST_MODELS: dict[str, ForecastModel] = {m.name: m for m in (
    ForecastModel("window", ("W", "H", "gamma", "alpha"), ("convention",),
                  lambda fd, horizon, n: Forecast.window(
                      fd["W"], horizon=horizon, H=fd["H"], gamma=fd["gamma"], alpha=fd["alpha"],
                      convention=fd.get("convention", "lookahead")),
                  "the paper's Sec. IV-B family"),
    ForecastModel("preview", ("W", "H"), (),
                  lambda fd, horizon, n: Forecast.preview(fd["W"], horizon=horizon, H=fd["H"]),
                  "a perfect H-step preview"),
    ForecastModel("none", ("W",), (),
                  lambda fd, horizon, n: Forecast.none(fd["W"], horizon=horizon),
                  "no forecast: the classical problem"),
    ForecastModel("explicit", ("unforecast", "portions"), (), _explicit_from_table,
                  "any set of portions ({t, tau, cov}; stationary: {lag, cov})"),
)}


def _encode(arr: np.ndarray) -> Any:
    if arr.ndim == 3 and np.all(arr == arr[0]):
        return arr[0].tolist()
    return arr.tolist()

