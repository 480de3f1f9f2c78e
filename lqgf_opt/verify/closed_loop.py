"""Response matrices of the closed-form optimal controller, by propagating the closed loop.

For the closed-form :class:`~lqgf_opt.Solution` (gains K_t, forecast-aware
Kalman gains L_t, feedforward gains G_{t,i}) this propagates, exactly and
column by column, the linear responses of

* the state x_t,
* the prediction x-hat_{t|t-1},
* the known forecast sums d_{i|t} (portions of w_i revealed by t),

to the same standard-normal columns as the stacked program
(:class:`lqgf_opt.stacked.StackedStructure`), through the optimal law::

    x-hat_t   = x-hat_{t|t-1} + L_t (y_t - C_t x-hat_{t|t-1})
    u_t       = K_t x-hat_t - sum_q G_q d_{i_q|t}
    x_{t+1}   = A_t x_t + B_t u_t + w_t
    x-hat_{t+1|t} = A_t x-hat_t + B_t u_t + d_{t|t}

Probe columns are propagated too: an ``probe_n0`` column is one more portion
(its own known forecast), a ``probe_p`` column is a state impulse that the
controller knows when it enters (it is added to x and to x-hat alike).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lqgf_opt.closed_form.solution import Solution
from lqgf_opt.stacked.structure import (
    INIT,
    NOISE,
    PORTION,
    PROBE_N0,
    PROBE_P,
    StackedStructure,
)

__all__ = ["ClosedLoopResponses", "closed_loop_responses"]


@dataclass(frozen=True, eq=False)
class ClosedLoopResponses:
    """Responses of the closed-form controller's closed loop.

    Attributes
    ----------
    Phi_x : ndarray, shape (T+1, n, Z)
        Response of x_t to every column of the structure (probes included).
    Phi_u : ndarray, shape (T, m, Z)
    n_primitive : int
        Columns ``:n_primitive`` are the primitives.
    cost : float
        Expected cost of the primitive columns: sum_t ||Q^{1/2} Phi_x||^2 +
        ||R^{1/2} Phi_u||^2; equals J* (Eq. 25) when the closed form is right.
    N0_zeta : tuple of ndarray
        ``G_j' N_0 G_j`` of each portion, from its columns' cost.
    N0 : ndarray, shape (K, n, n) or None
        From the ``probe_n0`` columns (None without probes).
    P : ndarray, shape (T+1, n, n) or None
        From the ``probe_p`` columns.
    """

    Phi_x: np.ndarray
    Phi_u: np.ndarray
    n_primitive: int
    cost: float
    N0_zeta: tuple
    N0: np.ndarray | None
    P: np.ndarray | None

    @property
    def Phi_u_primitive(self) -> np.ndarray:
        """u-responses to the primitive columns only, shape (T, m, n_primitive)."""
        return self.Phi_u[:, :, : self.n_primitive]


def closed_loop_responses(solution: Solution, structure: StackedStructure) -> ClosedLoopResponses:
    """Propagate the closed loop of ``solution`` over the columns of ``structure``.

    Parameters
    ----------
    solution : lqgf_opt.Solution
        A closed-form solution (or a deliberately altered copy of one).
    structure : lqgf_opt.stacked.StackedStructure
        Defines the columns (square roots of every primitive, and probes).

    Returns
    -------
    ClosedLoopResponses

    Raises
    ------
    DimensionError
        The solution and the structure belong to different problems.

    Examples
    --------
    >>> from lqgf_opt import LQGSystem, Forecast, solve
    >>> from lqgf_opt.stacked import build_structure
    >>> sysm = LQGSystem.create(1, 1, 1, 1, 1, 1, 1, horizon=4)
    >>> fc = Forecast.preview(1, horizon=4, H=2)
    >>> cl = closed_loop_responses(solve(sysm, fc), build_structure(sysm, fc))
    >>> bool(abs(cl.cost - solve(sysm, fc).cost.total) < 1e-9)
    True
    """
    from lqgf_opt.exceptions import DimensionError

    st = structure
    sysm = solution.system
    if (sysm.T, sysm.n, sysm.m, sysm.k) != (st.T, st.n, st.m, st.k):
        raise DimensionError(
            "closed_loop_responses: the solution (T, n, m, k) = "
            f"{(sysm.T, sysm.n, sysm.m, sysm.k)} does not match the structure "
            f"{(st.T, st.n, st.m, st.k)}"
        )
    T, n, m, Z = st.T, st.n, st.m, st.n_columns
    A, B, C = sysm.A, sysm.B, sysm.C
    kind = st.group_kind[st.col_group]
    ref = st.group_ref[st.col_group]
    Gx, Gv = np.asarray(st.Gx), np.asarray(st.Gv)
    forecastish = np.isin(kind, (PORTION, PROBE_N0))
    known_impulse = kind == PROBE_P

    Phi_x = np.zeros((T + 1, n, Z))
    Phi_u = np.zeros((T, m, Z))
    D = np.zeros((T, n, Z))                       # responses of d_{i|t}
    X = Gx * ((st.col_entry == 0) & np.isin(kind, (INIT, PROBE_P)))[None, :]
    Xp = Gx * ((st.col_entry == 0) & known_impulse)[None, :]
    for t in range(T):
        Phi_x[t] = X
        rev = np.nonzero(forecastish & (st.col_ustart == t))[0]
        D[st.col_entry[rev] - 1, :, rev] += Gx[:, rev].T
        Yr = C[t] @ X + Gv * ((kind == NOISE) & (ref == t))[None, :]
        xhat = Xp + solution.L[t] @ (Yr - C[t] @ Xp)
        U = solution.K[t] @ xhat
        idx, gains = solution.feedforward(t)
        for i, G in zip(idx.tolist(), gains):
            U = U - G @ D[i]
        Phi_u[t] = U
        entering = Gx * (st.col_entry == t + 1)[None, :]
        X = A[t] @ X + B[t] @ U + entering
        Xp = A[t] @ xhat + B[t] @ U + D[t] + entering * known_impulse[None, :]
    Phi_x[T] = X

    Q, R = sysm.Q, sysm.R
    npr = st.n_primitive
    cost = float(
        np.einsum("tai,tab,tbi->", Phi_x[:, :, :npr], Q, Phi_x[:, :, :npr], optimize=True)
        + np.einsum("tai,tab,tbi->", Phi_u[:, :, :npr], R, Phi_u[:, :, :npr], optimize=True)
    )
    g = st.groups_of("portion")
    g = g[np.argsort(st.group_ref[g])]
    N0_zeta = tuple(st.group_gram(Phi_x, Phi_u, g))
    N0 = P = None
    if st.probes:
        g = st.groups_of("probe_n0")
        g = g[np.argsort(st.group_ref[g])]
        N0 = np.array(st.group_gram(Phi_x, Phi_u, g)).reshape(-1, n, n)
        g = st.groups_of("probe_p")
        g = g[np.argsort(st.group_ref[g])]
        P = np.array(st.group_gram(Phi_x, Phi_u, g)).reshape(-1, n, n)
    return ClosedLoopResponses(Phi_x=Phi_x, Phi_u=Phi_u, n_primitive=npr, cost=cost,
                               N0_zeta=N0_zeta, N0=N0, P=P)
