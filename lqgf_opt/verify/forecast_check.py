"""Invariants of a forecast model, checked against the model's own definition.

Both routes of ``lqgf verify`` receive the same :class:`~lqgf_opt.Forecast`,
so a bug in a forecast model is invisible to their comparison.  These checks
rebuild what the model's definition (``docs/theory.md`` section 5) says from
its parameters, independently of :mod:`lqgf_opt.model.forecast`:

* every model: ``sum_tau hat-W_t^(tau) + tilde-W_t = W_t`` per step, with W_t
  from the model's parameters (explicit models: the declared total);
* ``window``: reveal times tau in {max(0, t-H+1) .. t} (``lookahead``) or
  {max(0, t-H) .. t} (``ratio``), as many portions as that range has,
  ``hat-W_t^(tau-1) = alpha hat-W_t^(tau)`` and ``sum_tau hat-W_t^(tau) =
  gamma W_t``, ``tilde-W_t = (1 - gamma) W_t``;
* ``preview``: one portion per step, at tau = max(0, t-H+1), equal to W_t,
  and tilde-W_t = 0;
* ``none``: no portions, tilde-W_t = W_t.
"""

from __future__ import annotations

import numpy as np

from lqgf_opt.model.forecast import Forecast

from .checks import Check, ratio

__all__ = ["forecast_checks", "model_total"]


def model_total(fc: Forecast) -> np.ndarray:
    """W_t as the model's parameters define it, shape (T, n, n).

    For ``explicit`` (and derived) forecasts there is no separate W: the sum
    of the declared parts is the definition, built here with ``np.add.at``.
    """
    if fc.model in ("window", "preview", "none") and "W" in fc.params:
        W = np.asarray(fc.params["W"], dtype=float)
        return np.broadcast_to(W, (fc.T, fc.n, fc.n)) if W.ndim == 2 else W
    out = np.array(fc.unforecast, dtype=float)
    np.add.at(out, np.asarray(fc.t), np.asarray(fc.cov))
    return out


def _scale(W: np.ndarray) -> np.ndarray:
    return np.linalg.norm(W, axis=(1, 2))


def _worst(errs: np.ndarray, scales: np.ndarray) -> tuple[float, int]:
    vals = np.array([ratio(e, s) for e, s in zip(errs, scales)]) if len(errs) else np.zeros(0)
    if vals.size == 0:
        return 0.0, -1
    j = int(np.argmax(vals))
    return float(vals[j]), j


def forecast_checks(fc: Forecast, tol: float) -> list[Check]:
    """The invariant checks of one forecast (see the module docstring).

    Parameters
    ----------
    fc : Forecast
    tol : float
        Relative tolerance, against ``||W_t||_F``.

    Returns
    -------
    list of Check
        ``forecast: hat-W + tilde-W = W`` always; for the window model also
        ``forecast: window range``, ``forecast: window count``, ``forecast:
        window ratio`` and ``forecast: window share gamma``; for preview
        ``forecast: preview range``.

    Examples
    --------
    >>> fc = Forecast.window([[1.0]], horizon=4, H=2, gamma=0.5, alpha=2.0)
    >>> all(c.passed for c in forecast_checks(fc, 1e-12))
    True
    """
    T = fc.T
    W = model_total(fc)
    sc = _scale(W)
    t, tau, cov = np.asarray(fc.t), np.asarray(fc.tau), np.asarray(fc.cov)
    parts = np.array(fc.unforecast, dtype=float)
    np.add.at(parts, t, cov)
    val, j = _worst(np.linalg.norm(parts - W, axis=(1, 2)), sc)
    out = [Check.upper("forecast: hat-W + tilde-W = W", val, tol, "" if j < 0 else f"t={j}")]
    if fc.model == "window":
        out += _window_checks(fc, W, sc, tol)
    elif fc.model == "preview":
        H = int(fc.params["H"])
        want = np.maximum(0, np.arange(T) - H + 1)
        bad = (fc.K != T) or not (np.array_equal(t, np.arange(T)) and np.array_equal(tau, want))
        err = float(np.max(np.linalg.norm(cov - W, axis=(1, 2)) / np.where(sc > 0, sc, 1.0))) if fc.K == T else 0.0
        err = max(err, float(np.max(np.linalg.norm(fc.unforecast, axis=(1, 2)) / np.where(sc > 0, sc, 1.0))))
        out.append(Check.upper("forecast: preview range", float("inf") if bad else err, tol,
                               f"{fc.K} portions for T={T}, H={H}"))
    elif fc.model == "none":
        out.append(Check.upper("forecast: none has no portions", float(fc.K), 0.0, f"{fc.K} portions"))
    return out


def _window_checks(fc: Forecast, W: np.ndarray, sc: np.ndarray, tol: float) -> list[Check]:
    p = fc.params
    H, gamma, alpha = int(p["H"]), float(p["gamma"]), float(p["alpha"])
    depth = H if p.get("convention", "lookahead") == "lookahead" else H + 1
    T = fc.T
    t, tau, cov = np.asarray(fc.t), np.asarray(fc.tau), np.asarray(fc.cov)
    # range: every tau within the window of its t
    lo = np.maximum(0, t - depth + 1)
    outside = np.nonzero((tau < lo) | (tau > t))[0]
    rng_detail = (f"portion (t={int(t[outside[0]])}, tau={int(tau[outside[0]])}) outside "
                  f"{int(lo[outside[0]])}..{int(t[outside[0]])}") if outside.size else f"depth {depth}"
    out = [Check.upper("forecast: window range", float(outside.size), 0.0, rng_detail)]
    # count: one portion per tau of the window
    want = np.minimum(depth, np.arange(T) + 1)
    have = np.bincount(t, minlength=T)[:T]
    wrong = np.nonzero(have != want)[0]
    detail = (f"t={int(wrong[0])}: {int(have[wrong[0]])} portions, the window has {int(want[wrong[0]])}"
              if wrong.size else f"{fc.K} portions")
    out.append(Check.upper("forecast: window count", float(wrong.size), 0.0, detail))
    # ratio: hat-W_t^(tau-1) = alpha hat-W_t^(tau), for consecutive taus of one t
    same = np.nonzero((t[1:] == t[:-1]) & (tau[1:] == tau[:-1] + 1))[0]
    errs = np.linalg.norm(cov[same] - alpha * cov[same + 1], axis=(1, 2))
    scales = np.maximum(np.linalg.norm(cov[same], axis=(1, 2)), np.linalg.norm(alpha * cov[same + 1], axis=(1, 2)))
    val, j = _worst(errs, scales)
    out.append(Check.upper("forecast: window ratio", val, tol,
                           "" if j < 0 else f"t={int(t[same[j]])}, tau={int(tau[same[j]])} vs {int(tau[same[j] + 1])}"))
    # share: sum_tau hat-W_t^(tau) = gamma W_t (and so tilde-W_t = (1 - gamma) W_t)
    hat = np.zeros_like(W)
    np.add.at(hat, t, cov)
    val, j = _worst(np.linalg.norm(hat - gamma * W, axis=(1, 2)), sc)
    out.append(Check.upper("forecast: window share gamma", val, tol, "" if j < 0 else f"t={j}"))
    return out
