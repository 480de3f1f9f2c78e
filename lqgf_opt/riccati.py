"""Backward Riccati recursion for the control side (Eqs. 5-6, time-varying).

::

    P_T = Q_T
    S_t = R_t + B_t' P_{t+1} B_t                 (positive definite since R_t is)
    K_t = -S_t^{-1} B_t' P_{t+1} A_t
    P_t = Q_t + A_t' P_{t+1} A_t - A_t' P_{t+1} B_t S_t^{-1} B_t' P_{t+1} A_t
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dposv

from ._recursion import CHECK_EVERY, MAX_PERIOD, data_runs, period, same_as_next
from .exceptions import SolverError
from .system import LQGSystem

__all__ = ["RiccatiResult", "riccati"]


@dataclass(frozen=True)
class RiccatiResult:
    """Arrays of the control recursion, time on the leading axis.

    Attributes
    ----------
    P : (T+1, n, n)
    K : (T, m, n)      feedback gain, u = K x-hat + feedforward
    S : (T, m, m)      R_t + B_t' P_{t+1} B_t
    F : (T, m, n)      S_t^{-1} B_t'
    Lam : (T, n, n)    B_t S_t^{-1} B_t'  (symmetric PSD)
    Acl : (T, n, n)    A_t + B_t K_t
    """

    P: np.ndarray
    K: np.ndarray
    S: np.ndarray
    F: np.ndarray
    Lam: np.ndarray
    Acl: np.ndarray


def riccati(system: LQGSystem, *, shortcut: bool = True) -> RiccatiResult:
    """Run the backward recursion.

    The loop is the only sequential part.  With ``shortcut`` (default), once
    P cycles bit for bit over a stretch of identical step data the rest of
    the stretch is copied (see :mod:`lqgf_opt._recursion`); the result is
    bitwise identical to ``shortcut=False``.
    """
    A, B, Q, R = system.A, system.B, system.Q, system.R
    T, n = system.T, system.n
    P = np.empty((T + 1, n, n))
    P[T] = system.QT
    same = same_as_next(A, B, Q[:T], R)  # same[t]: data of step t equals step t+1
    run_lo, run_hi = data_runs(same, T)
    # Z_t = [A_t B_t]' P_{t+1} [A_t B_t] gives A'PA, B'PA and B'PB in two products.
    AB = np.concatenate([A, B], axis=2)
    ABl, ABTl = list(AB), list(np.ascontiguousarray(np.swapaxes(AB, 1, 2)))
    Ql, Rl = list(Q), list(R)  # list indexing is much cheaper than array indexing
    t = T - 1
    while t >= 0:
        Z = (ABTl[t] @ P[t + 1]) @ ABl[t]
        BtPA = Z[n:, :n]
        # S = R + B'PB is positive definite because R_t is; LAPACK posv keeps the
        # per-step overhead low (this loop is the sequential bottleneck).
        _, G, info = dposv(Rl[t] + Z[n:, n:], BtPA)
        if info != 0:
            raise SolverError(f"Riccati step t={t}: R_t + B_t' P_(t+1) B_t is not positive definite")
        Pt = Ql[t] + Z[:n, :n] - BtPA.T @ G
        Pt = 0.5 * (Pt + Pt.T)
        P[t] = Pt
        if shortcut and t % CHECK_EVERY == 0 and run_lo[t] < t:
            lo = run_lo[t]
            # P_t == P_{t+p} with data_t..data_{t+p-1} equal: P_s = P_{s+p} down to the run's start
            p = period(P, t, range(1, min(MAX_PERIOD, run_hi[t] - t + 1) + 1))
            if p:
                dst = np.arange(lo, t)
                P[dst] = P[dst + p * ((t - dst + p - 1) // p)]
                t = lo
        t -= 1
    # Everything else follows from P in batched form.
    BT = np.swapaxes(B, 1, 2)
    P1 = P[1:]
    BtP = BT @ P1
    S = R + BtP @ B
    S = 0.5 * (S + np.swapaxes(S, 1, 2))
    F = np.linalg.solve(S, BT)
    K = -F @ P1 @ A
    Lam = B @ F
    Lam = 0.5 * (Lam + np.swapaxes(Lam, 1, 2))
    Acl = A + B @ K
    return RiccatiResult(P=P, K=K, S=S, F=F, Lam=Lam, Acl=Acl)
