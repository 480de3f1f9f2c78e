"""The stationary (infinite-horizon) closed form: the finite-horizon solution at its fixed point.

With P, Sigma the stabilising DARE solutions (:mod:`lqgf_opt.closed_form.dare`),
Acl = A + BK, Lam = B S^{-1} B' and F = S^{-1} B' (``docs/theory.md``, §12)::

    M_j   = P Acl^j                                  (M_{i,t+1} with i - t = j)
    G_j   = F M_j'                                   u_t = K x-hat_t - sum_j G_j hat-w_{t+j|t}
    N0(l) = P - sum_{j=0}^{l} M_j Lam M_j'           portion of lag l
    per step:  lqr = Tr(P tilde-W) + sum_l Tr(N0(l) hat-W^(l))
               est = Tr((Q - P) Sigma) + Tr(P A Sigma A')
"""

from __future__ import annotations

import numpy as np

from ..model.stationary import StationaryForecast, StationarySystem
from .dare import control_dare, filter_dare
from .stationary_solution import StationaryCost, StationarySolution

__all__ = ["solve_stationary"]


def _tr(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.einsum("ij,ji->", a, b))


def solve_stationary(system: StationarySystem, forecast: StationaryForecast) -> StationarySolution:
    """Solve the stationary problem.

    Parameters
    ----------
    system : StationarySystem
    forecast : StationaryForecast

    Returns
    -------
    StationarySolution

    Raises
    ------
    NotStabilizableError, NotDetectableError, UnitCircleModeError
        No stabilising stationary solution exists; the message names the mode.
    SolverError
        A Riccati solve failed although the conditions hold.
    DimensionError
        The forecast's state dimension differs from the system's.

    Examples
    --------
    >>> from lqgf_opt import LQGSystem, Forecast, solve
    >>> sys = LQGSystem.create(1, 1, 1, 1, 1, 0, 1, horizon="infinite")
    >>> sol = solve(sys, Forecast.preview(1, horizon="infinite", H=1))
    >>> round(float(sol.P[0, 0]), 6), round(sol.cost.per_step, 6)
    (1.618034, 1.0)
    """
    forecast.check_against(None, system.n)
    A, B, C, Q, R, V = system.A, system.B, system.C, system.Q, system.R, system.V
    n = system.n
    P = control_dare(A, B, Q, R)
    S = R + B.T @ P @ B
    S = 0.5 * (S + S.T)
    F = np.linalg.solve(S, B.T)
    K = -F @ P @ A
    Acl = A + B @ K
    Lam = B @ F
    Lam = 0.5 * (Lam + Lam.T)
    Wt, Wtot = forecast.unforecast, forecast.total
    filt = filter_dare(A, C, Wt, V, name="forecast-aware Kalman filter",
                       noise="tilde-W (the part of w_t never forecast)")
    filt_cl = filter_dare(A, C, Wtot, V, name="classical Kalman filter", noise="W")

    depth = forecast.max_lag + 1
    M = np.empty((depth, n, n))
    cum = np.empty((depth, n, n))
    cur, acc = P.copy(), np.zeros((n, n))
    for j in range(depth):
        M[j] = cur
        acc = acc + cur @ Lam @ cur.T
        cum[j] = acc
        cur = cur @ Acl
    N0 = P[None] - cum[forecast.lags] if forecast.K else np.zeros((0, n, n))
    N0 = 0.5 * (N0 + np.swapaxes(N0, 1, 2))
    ff_gain = F[None] @ np.swapaxes(M, 1, 2) if depth else np.zeros((0, system.m, n))

    fc_part = float(np.einsum("kij,kji->", N0, forecast.cov)) if forecast.K else 0.0
    lqr = fc_part + _tr(P, Wt)
    est = _tr(Q - P, filt.Sigma) + _tr(P, A @ filt.Sigma @ A.T)
    cl_est = _tr(Q - P, filt_cl.Sigma) + _tr(P, A @ filt_cl.Sigma @ A.T)
    classical = _tr(P, Wtot) + cl_est
    savings = (np.einsum("kij,kji->k", P[None] - N0, forecast.cov) if forecast.K else np.zeros(0))
    total = lqr + est
    cost = StationaryCost(
        total=total, lqr=lqr, est=est, forecast=fc_part, classical=classical, classical_est=cl_est,
        value=classical - total, value_control=float(savings.sum()), value_filter=cl_est - est)
    return StationarySolution(
        system=system, forecast=forecast, cost=cost, P=P, K=K, S=S, F=F, Acl=Acl, Lam=Lam,
        Sigma_pred=filt.Sigma_pred, Sigma=filt.Sigma, L=filt.L,
        Sigma_pred_classical=filt_cl.Sigma_pred, Sigma_classical=filt_cl.Sigma, L_classical=filt_cl.L,
        N0=N0, savings=savings, M=M, ff_gain=ff_gain,
        control_radius=float(np.max(np.abs(np.linalg.eigvals(Acl)))), filter_radius=filt.radius)
