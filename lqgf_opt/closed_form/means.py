"""The mean trajectory: certainty equivalence with known means.

With ``E x_0 = x0_mean`` and ``E w_t = w_mean[t]`` (everything else zero-mean),
the optimal law is the zero-mean law plus an offset ``k_t``, and the expected
cost splits into the deterministic LQ cost of the mean trajectory plus the
zero-mean J* (``docs/theory.md``, known means)::

    s_T = 0
    g_t = P_{t+1} w_mean_t + s_{t+1}
    k_t = -S_t^{-1} B_t' g_t
    s_t = Acl_t' g_t

    xbar_0 = x0_mean,  ubar_t = K_t xbar_t + k_t,
    xbar_{t+1} = A_t xbar_t + B_t ubar_t + w_mean_t
    cost.mean = sum_t (xbar_t' Q_t xbar_t + ubar_t' R_t ubar_t) + xbar_T' Q_T xbar_T
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..exceptions import SolverError
from ..model.system import LQGSystem
from .riccati import RiccatiResult

__all__ = ["MeanPart", "mean_part"]


@dataclass(frozen=True)
class MeanPart:
    """The deterministic part of the optimal closed loop.

    Attributes
    ----------
    k : ndarray, shape (T, m)
        Offset of the law: ``u_t = K_t x-hat_t + k_t - sum G d``.
    s : ndarray, shape (T+1, n)
        Linear term of the cost-to-go, ``V_t = x'P_t x + 2 s_t' x + ...``.
    x : ndarray, shape (T+1, n)
        Mean state trajectory under the optimal law.
    u : ndarray, shape (T, m)
        Mean input trajectory.
    cost : float
        Deterministic LQ cost of the mean trajectory.
    """

    k: np.ndarray
    s: np.ndarray
    x: np.ndarray
    u: np.ndarray
    cost: float


def mean_part(system: LQGSystem, ric: RiccatiResult) -> MeanPart:
    """Backward affine recursion and forward mean trajectory (see the module docstring).

    Parameters
    ----------
    system : LQGSystem
    ric : RiccatiResult
        The control recursion of the same system.

    Returns
    -------
    MeanPart
        All zeros (and cost 0) when the system has no means.

    Raises
    ------
    SolverError
        The mean trajectory left the floating-point range.
    """
    T, n, m = system.T, system.n, system.m
    k = np.zeros((T, m))
    s = np.zeros((T + 1, n))
    x = np.zeros((T + 1, n))
    u = np.zeros((T, m))
    if not system.has_means:
        return MeanPart(k=k, s=s, x=x, u=u, cost=0.0)
    wbar = system.w_mean
    with np.errstate(over="ignore", invalid="ignore"):
        for t in range(T - 1, -1, -1):
            g = ric.P[t + 1] @ wbar[t] + s[t + 1]
            k[t] = -ric.F[t] @ g
            s[t] = ric.Acl[t].T @ g
        x[0] = system.x0_mean
        for t in range(T):
            u[t] = ric.K[t] @ x[t] + k[t]
            x[t + 1] = system.A[t] @ x[t] + system.B[t] @ u[t] + wbar[t]
        Q, R = system.Q, system.R
        cost = float(np.einsum("ti,tij,tj->", x, Q, x) + np.einsum("ti,tij,tj->", u, R, u))
    for name, arr in (("offset k_t", k), ("mean trajectory", x), ("mean input", u)):
        if not np.all(np.isfinite(arr)):
            bad = int(np.argwhere(~np.all(np.isfinite(arr), axis=1))[0, 0])
            raise SolverError(f"known means: the {name} left the floating-point range at step {bad}")
    return MeanPart(k=k, s=s, x=x, u=u, cost=cost)
