"""Stationary (infinite-horizon) problems: a constant system and a stationary forecast.

Conventions are those of the finite problem (``docs/theory.md``), with every
matrix constant and the horizon infinite::

    x_{t+1} = A x_t + B u_t + w_t,   y_t = C x_t + v_t,   t = 0, 1, 2, ...
    per-step cost = lim_{T -> oo} (1/T) E sum_{t<T} (x_t' Q x_t + u_t' R u_t)

A stationary forecast splits every w_t the same way: the portion of lag
``l`` (covariance hat-W^(l)) is revealed at time t - l, and tilde-W is never
revealed.  Build these objects with ``horizon="infinite"`` in
:meth:`lqgf_opt.LQGSystem.create` and the :class:`lqgf_opt.Forecast` builders,
or directly with :meth:`StationarySystem.create` and the
:class:`StationaryForecast` builders.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping

import numpy as np

from ..exceptions import DimensionError, ForecastError, ValidationError
from ._validate import as_matrix, check_covariance, check_int, check_real

__all__ = ["INFINITE", "is_infinite", "StationarySystem", "StationaryForecast"]

#: The value of ``horizon`` that asks for the stationary problem.
INFINITE = "infinite"


def is_infinite(horizon: Any) -> bool:
    """True for ``horizon="infinite"`` (any case) or ``math.inf``."""
    if isinstance(horizon, str):
        return horizon.strip().lower() == INFINITE
    return isinstance(horizon, float) and math.isinf(horizon) and horizon > 0


def _check_horizon(horizon: Any) -> None:
    if not is_infinite(horizon):
        raise ValidationError(f"horizon: a stationary problem needs horizon='infinite', found {horizon!r}")


def _frozen(arr: np.ndarray, dtype: Any = float) -> np.ndarray:
    arr = np.ascontiguousarray(arr, dtype=dtype)
    arr.setflags(write=False)
    return arr


def _constant(value: Any, name: str, shape) -> np.ndarray:
    """One matrix; a per-step list is refused (a stationary system is constant)."""
    arr = value
    if isinstance(value, (list, tuple)) and value and isinstance(value[0], (list, tuple, np.ndarray)):
        first = np.asarray(value[0], dtype=object)
        if first.ndim == 2:
            raise DimensionError(f"{name}: a stationary (infinite-horizon) system takes one constant "
                                 "matrix, not a per-step list")
    if isinstance(value, np.ndarray) and value.ndim == 3:
        raise DimensionError(f"{name}: a stationary (infinite-horizon) system takes one constant "
                             f"matrix, found an array of shape {value.shape}")
    return as_matrix(arr, name, shape)


@dataclass(frozen=True, eq=False)
class StationarySystem:
    """A constant linear-Gaussian system over an infinite horizon.

    Build it with :meth:`create` (or ``LQGSystem.create(..., horizon="infinite")``).

    Attributes
    ----------
    T : None
        No horizon (a stationary system has no time axis).
    n, m, k : int
    A : (n, n)
    B : (n, m)
    C : (k, n)
    Q : (n, n)   state weight, PSD
    R : (m, m)   input weight, positive definite
    X : (n, n)   covariance of x_0; used only to start simulations and the
                 online controller (the per-step cost does not depend on it)
    V : (k, k)   measurement-noise covariance, PSD (may be singular)
    """

    n: int
    m: int
    k: int
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    X: np.ndarray
    V: np.ndarray
    T: None = None

    @classmethod
    def create(cls, A: Any, B: Any, C: Any, Q: Any, R: Any, X: Any = None, V: Any = None, *,
               horizon: Any = INFINITE) -> "StationarySystem":
        """Validate the data and build the system.

        Parameters
        ----------
        A, B, C, Q, R : array_like
            One constant matrix each.
        X : array_like, optional
            Covariance of x_0 (default 0: the loop starts at rest).
        V : array_like
            Measurement-noise covariance.
        horizon : "infinite"

        Returns
        -------
        StationarySystem

        Raises
        ------
        DimensionError
            Wrong shapes, or a per-step list.
        ValidationError
            NaN/inf, asymmetric or indefinite weights or covariances, R not
            positive definite.

        Examples
        --------
        >>> sys = StationarySystem.create(1, 1, 1, 1, 1, V=1)
        >>> sys.A.shape, sys.T
        ((1, 1), None)
        """
        _check_horizon(horizon)
        if V is None:
            raise ValidationError("system.V: required (the measurement-noise covariance)")
        A_ = _constant(A, "system.A", None)
        n = A_.shape[0]
        if A_.shape != (n, n):
            raise DimensionError(f"system.A: Incompatible dimensions of A matrix; expected ({n}, {n}) "
                                 f"but found {A_.shape}")
        B_ = _constant(B, "system.B", (n, None))
        C_ = _constant(C, "system.C", (None, n))
        m, k = B_.shape[1], C_.shape[0]
        Q_ = check_covariance(_constant(Q, "system.Q", (n, n)), "system.Q", per_step=False)
        R_ = check_covariance(_constant(R, "system.R", (m, m)), "system.R", definite=True, per_step=False)
        X_ = (np.zeros((n, n)) if X is None else
              check_covariance(as_matrix(X, "system.X", (n, n)), "system.X", per_step=False))
        V_ = check_covariance(_constant(V, "system.V", (k, k)), "system.V", per_step=False)
        return cls(n=n, m=m, k=k, A=_frozen(A_), B=_frozen(B_), C=_frozen(C_), Q=_frozen(Q_),
                   R=_frozen(R_), X=_frozen(X_), V=_frozen(V_))

    @property
    def is_time_invariant(self) -> bool:
        """Always True (a property, as on :class:`~lqgf_opt.LQGSystem`)."""
        return True

    def __repr__(self) -> str:
        return f"StationarySystem(horizon='infinite', n={self.n}, m={self.m}, k={self.k})"

    def with_horizon(self, horizon: int):
        """The finite-horizon :class:`~lqgf_opt.LQGSystem` with the same data (Q_T = Q)."""
        from .system import LQGSystem

        return LQGSystem.create(self.A, self.B, self.C, self.Q, self.R, self.X, self.V, horizon=horizon)

    def to_dict(self) -> dict[str, Any]:
        """Problem-file representation (matrices as nested lists)."""
        return {"A": self.A.tolist(), "B": self.B.tolist(), "C": self.C.tolist(),
                "Q": self.Q.tolist(), "R": self.R.tolist(), "X": self.X.tolist(),
                "V": self.V.tolist()}


@dataclass(frozen=True, eq=False)
class StationaryForecast:
    """A stationary forecast model: the same split of every w_t.

    Attributes
    ----------
    n : int
    unforecast : (n, n)
        tilde-W, the part of w_t never revealed.
    lags : (K,) int, strictly increasing
        Portion j of w_t is revealed at time t - lags[j].
    cov : (K, n, n)
        hat-W^(lag) of each portion.
    model : str
        ``"window"``, ``"preview"``, ``"none"`` or ``"explicit"``.
    params : dict
        The model's parameters as given.
    T : None
    """

    n: int
    unforecast: np.ndarray
    lags: np.ndarray
    cov: np.ndarray
    model: str = "explicit"
    params: Mapping[str, Any] = field(default_factory=dict)
    T: None = None

    @classmethod
    def _build(cls, unforecast, lags, cov, model, params):
        lags = np.asarray(lags, dtype=np.int64).reshape(-1)
        n = unforecast.shape[0]
        cov = np.asarray(cov, dtype=float).reshape(-1, n, n)
        order = np.argsort(lags, kind="stable")
        return cls(n=n, unforecast=_frozen(unforecast), lags=_frozen(lags[order], np.int64),
                   cov=_frozen(cov[order]), model=model, params=dict(params))

    @staticmethod
    def _total(W: Any) -> np.ndarray:
        Wm = _constant(W, "forecast.W", None)
        if Wm.shape[0] != Wm.shape[1]:
            raise DimensionError(f"forecast.W: must be square, found shape {Wm.shape}")
        return check_covariance(Wm, "forecast.W", per_step=False)

    @classmethod
    def window(cls, W: Any, *, H: int, gamma: float, alpha: float, convention: str = "lookahead",
               horizon: Any = INFINITE) -> "StationaryForecast":
        """The Sec. IV-B family, the same for every t.

        hat-W^(l) = gamma W alpha^l / sum_j alpha^j over the lags l of the
        window, tilde-W = (1 - gamma) W.  Lags: 0..H-1 (``"lookahead"``) or
        0..H (``"ratio"``), see ``docs/theory.md``.

        Examples
        --------
        >>> f = StationaryForecast.window([[1.0]], H=3, gamma=0.5, alpha=1.0)
        >>> f.lags.tolist(), round(float(f.cov[0, 0, 0]), 4)
        ([0, 1, 2], 0.1667)
        """
        from .forecast import WINDOW_CONVENTIONS

        _check_horizon(horizon)
        H = check_int(H, "forecast.H", 1)
        gamma = check_real(gamma, "forecast.gamma")
        if not 0.0 <= gamma <= 1.0:
            raise ForecastError(f"forecast.gamma: must lie in [0, 1], found {gamma}")
        alpha = check_real(alpha, "forecast.alpha")
        if alpha <= 0.0:
            raise ForecastError(f"forecast.alpha: must be > 0, found {alpha}")
        if convention not in WINDOW_CONVENTIONS:
            raise ForecastError(
                f"forecast.convention: must be one of {list(WINDOW_CONVENTIONS)}, found {convention!r}")
        Wm = cls._total(W)
        depth = H if convention == "lookahead" else H + 1
        lags = np.arange(depth)
        logw = lags * np.log(alpha)
        w = np.exp(logw - logw.max())  # normalised in log space: no overflow for extreme alpha
        w = w / w.sum()
        params = {"W": Wm.tolist(), "H": H, "gamma": gamma, "alpha": alpha, "convention": convention}
        return cls._build((1.0 - gamma) * Wm, lags, gamma * w[:, None, None] * Wm, "window", params)

    @classmethod
    def preview(cls, W: Any, *, H: int, horizon: Any = INFINITE) -> "StationaryForecast":
        """Perfect H-step preview: w_t is revealed whole at t - H + 1 (tilde-W = 0)."""
        _check_horizon(horizon)
        H = check_int(H, "forecast.H", 1)
        Wm = cls._total(W)
        return cls._build(np.zeros_like(Wm), [H - 1], Wm[None], "preview", {"W": Wm.tolist(), "H": H})

    @classmethod
    def none(cls, W: Any, *, horizon: Any = INFINITE) -> "StationaryForecast":
        """No forecast: the classical problem, tilde-W = W."""
        _check_horizon(horizon)
        Wm = cls._total(W)
        n = Wm.shape[0]
        return cls._build(Wm, [], np.zeros((0, n, n)), "none", {"W": Wm.tolist()})

    @classmethod
    def explicit(cls, unforecast: Any, portions: Iterable[Any], *, n: int | None = None,
                 horizon: Any = INFINITE) -> "StationaryForecast":
        """Any stationary split: tilde-W plus portions ``{"lag": l, "cov": hat-W^(l)}``.

        Each item is a mapping with keys ``lag`` and ``cov`` or a pair
        ``(lag, cov)``; a lag may appear once.

        Raises
        ------
        ForecastError
            A negative or repeated lag, an unknown key.
        """
        _check_horizon(horizon)
        Wt = cls._total(unforecast) if n is None else check_covariance(
            as_matrix(unforecast, "forecast.unforecast", (n, n)), "forecast.unforecast", per_step=False)
        n_ = Wt.shape[0]
        lags, covs = [], []
        for j, p in enumerate(portions):
            name = f"forecast.portions[{j}]"
            if isinstance(p, Mapping):
                extra = set(p) - {"lag", "cov"}
                if extra:
                    raise ForecastError(f"{name}: unknown key(s) {sorted(extra)}; a stationary portion "
                                        "has keys lag, cov")
                missing = {"lag", "cov"} - set(p)
                if missing:
                    raise ForecastError(f"{name}: missing key(s) {sorted(missing)}")
                lag, c = p["lag"], p["cov"]
            else:
                try:
                    lag, c = p
                except (TypeError, ValueError):
                    raise ForecastError(f"{name}: expected (lag, cov) or a mapping with those keys") from None
            lag = check_int(lag, f"{name}.lag", 0)
            if lag in lags:
                raise ForecastError(f"{name}.lag: lag {lag} is declared twice; add the two covariances")
            lags.append(lag)
            covs.append(check_covariance(as_matrix(c, f"{name}.cov", (n_, n_)), f"{name}.cov",
                                         per_step=False))
        cov = np.stack(covs) if covs else np.zeros((0, n_, n_))
        return cls._build(Wt, lags, cov, "explicit", {})

    def __repr__(self) -> str:
        shown = ", ".join(f"{k}={v!r}" for k, v in self.params.items() if k != "W")
        return (f"StationaryForecast(model={self.model!r}, n={self.n}, lags={self.lags.tolist()}"
                f"{', ' + shown if shown else ''})")

    # ------------------------------------------------------------------ queries
    @property
    def K(self) -> int:
        """Number of portions of each w_t."""
        return int(self.lags.size)

    @property
    def max_lag(self) -> int:
        """Largest lag (-1 without portions)."""
        return int(self.lags[-1]) if self.K else -1

    @property
    def forecastable(self) -> np.ndarray:
        """hat-W = sum_l hat-W^(l)."""
        return self.cov.sum(axis=0) if self.K else np.zeros((self.n, self.n))

    @property
    def total(self) -> np.ndarray:
        """W = tilde-W + hat-W."""
        return self.unforecast + self.forecastable

    def ignored(self) -> "StationaryForecast":
        """The classical problem: every portion folded into tilde-W."""
        return StationaryForecast.none(self.total)

    def finite(self, horizon: int):
        """The finite-horizon :class:`~lqgf_opt.Forecast` of this model.

        Near t = 0 the window has fewer reveal times (as in the finite model);
        for explicit portions, a reveal time before 0 becomes 0.
        """
        from .forecast import Forecast

        T = check_int(horizon, "horizon", 1)
        p = self.params
        if self.model == "window":
            return Forecast.window(np.array(p["W"]), horizon=T, H=p["H"], gamma=p["gamma"],
                                   alpha=p["alpha"], convention=p["convention"])
        if self.model == "preview":
            return Forecast.preview(np.array(p["W"]), horizon=T, H=p["H"])
        if self.model == "none":
            return Forecast.none(self.total, horizon=T)
        t = np.repeat(np.arange(T), self.K)
        lag = np.tile(self.lags, T)
        cov = np.tile(self.cov, (T, 1, 1))
        return Forecast._build(T, self.n, np.broadcast_to(self.unforecast, (T, self.n, self.n)).copy(),
                               t, np.maximum(t - lag, 0), cov, "explicit", {}, merge=True)

    def to_dict(self) -> dict[str, Any]:
        """Problem-file representation."""
        if self.model in ("window", "preview", "none"):
            return {"model": self.model, **self.params}
        return {"model": "explicit", "unforecast": self.unforecast.tolist(),
                "portions": [{"lag": int(a), "cov": c.tolist()} for a, c in zip(self.lags, self.cov)]}

    def check_against(self, T: Any, n: int) -> None:
        """Raise unless this forecast fits a stationary system of state dimension n."""
        if T is not None:
            raise DimensionError(f"forecast: a stationary forecast needs a stationary system, found horizon {T}")
        if self.n != n:
            raise DimensionError(
                f"forecast: Incompatible dimensions of W matrix; expected ({n}, {n}) "
                f"but found ({self.n}, {self.n})")
