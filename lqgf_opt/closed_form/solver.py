"""The closed-form solver: Theorem 3.1 and Eq. 25 of Cheng & Tang, time-varying."""

from __future__ import annotations

import numpy as np

from .coupling import coupling
from ..model.forecast import Forecast
from .kalman import FilterResult, covariance_recursions, filter_member
from ..model.problem import Problem, as_problem
from .riccati import dual_member, riccati_gains
from .solution import Cost, Solution
from ..model.system import LQGSystem
from ..exceptions import DimensionError
from ..model.stationary import StationaryForecast, StationarySystem
from .stationary import solve_stationary

__all__ = ["solve"]


def _tr(a: np.ndarray, b: np.ndarray) -> float:
    """sum_t Tr(a_t b_t) for stacks of square matrices."""
    return float(np.einsum("tij,tji->", a, b))


def _est_cost(system: LQGSystem, P: np.ndarray, Sigma: np.ndarray) -> float:
    A = system.A
    first = _tr(system.Q - P, Sigma)
    second = _tr(P[1:], A @ Sigma[:-1] @ np.swapaxes(A, 1, 2))
    return first + second


def solve(system: LQGSystem | StationarySystem | Problem,
          forecast: Forecast | StationaryForecast | None = None) -> Solution:
    """Solve the finite-horizon LQG problem with disturbance forecast in closed form.

    Parameters
    ----------
    system : LQGSystem or Problem
        The system (or a whole problem, in which case ``forecast`` is omitted).
    forecast : Forecast
        The forecast model; ``Forecast.none(W, horizon=T)`` gives classical LQG.

    Returns
    -------
    Solution or StationarySolution
        Riccati and filter arrays, N_0 of every portion, the optimal law's
        gains (see :meth:`Solution.controller`) and the cost decomposition.
        A stationary (``horizon="infinite"``) problem gives a
        :class:`~lqgf_opt.closed_form.stationary_solution.StationarySolution`
        (no time axis, costs per step; see ``docs/theory.md`` §12).

    Raises
    ------
    DimensionError
        The forecast's horizon or state dimension differs from the system's.
    StationaryError
        A stationary problem without a stabilising solution (not stabilisable,
        not detectable, or a mode on the unit circle; the message says which).

    Examples
    --------
    >>> from lqgf_opt import LQGSystem, Forecast, solve
    >>> sys = LQGSystem.create(1, 1, 1, 1, 1, 1, 1, horizon=20)
    >>> sol = solve(sys, Forecast.window(1, horizon=20, H=20, gamma=1.0, alpha=1.0))
    >>> round(float(sol.P[0, 0, 0]), 3)
    1.618
    """
    if isinstance(system, Problem) or forecast is None:
        problem = as_problem(system, forecast, caller="solve")
        system, forecast = problem.system, problem.forecast
    if isinstance(system, StationarySystem) or isinstance(forecast, StationaryForecast):
        if not (isinstance(system, StationarySystem) and isinstance(forecast, StationaryForecast)):
            raise DimensionError("solve: a stationary (horizon='infinite') system needs a stationary "
                                 "forecast and vice versa")
        return solve_stationary(system, forecast)
    forecast.check_against(system.T, system.n)

    # The control recursion and both filters run in one batched loop.
    Wtot = forecast.total
    s = system
    Sp, Sg, Lg = covariance_recursions(
        [dual_member(s), filter_member(s.A, s.C, s.V, s.X, forecast.unforecast),
         filter_member(s.A, s.C, s.V, s.X, Wtot)],
        definite=[True, False, False],
        names=["control Riccati recursion (run backwards: step j is t = T-1-j)",
               "forecast-aware Kalman filter", "classical Kalman filter"],
    )
    ric = riccati_gains(s, Sp[0][::-1].copy())
    filt = FilterResult(Sigma_pred=Sp[1], Sigma=Sg[1], L=Lg[1][:, :, : s.k])
    filt_cl = FilterResult(Sigma_pred=Sp[2], Sigma=Sg[2], L=Lg[2][:, :, : s.k])
    cpl = coupling(ric.P, ric.Acl, ric.Lam, ric.F, forecast.t, forecast.tau)

    P = ric.P
    base = float(np.trace(P[0] @ system.X))
    fc_part = _tr(cpl.N0, forecast.cov)
    lqr = base + fc_part + _tr(P[1:], forecast.unforecast)
    est = _est_cost(system, P, filt.Sigma)
    cl_est = _est_cost(system, P, filt_cl.Sigma)
    classical = base + _tr(P[1:], Wtot) + cl_est
    savings = np.einsum("kij,kji->k", P[forecast.t + 1] - cpl.N0, forecast.cov)
    total = lqr + est
    cost = Cost(
        total=total, lqr=lqr, est=est, forecast=fc_part, classical=classical,
        classical_est=cl_est, value=classical - total,
        value_control=float(savings.sum()), value_filter=cl_est - est,
    )
    return Solution(
        system=system, forecast=forecast, cost=cost,
        P=P, K=ric.K, S=ric.S, F=ric.F, Acl=ric.Acl,
        Sigma_pred=filt.Sigma_pred, Sigma=filt.Sigma, L=filt.L,
        Sigma_classical=filt_cl.Sigma, L_classical=filt_cl.L,
        N0=cpl.N0, savings=savings,
        M_i=cpl.M_i, M_j=cpl.M_j, M_stored=cpl.M,
        ff_t=cpl.ff_t, ff_i=cpl.ff_i, ff_gain=cpl.ff_gain, ff_start=cpl.ff_start,
    )
