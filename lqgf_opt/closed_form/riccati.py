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

from ..model.system import LQGSystem

__all__ = ["RiccatiResult", "riccati", "riccati_gains", "dual_member"]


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


def dual_member(system: LQGSystem) -> tuple[np.ndarray, ...]:
    """The control recursion as a filter recursion of the dual system, time reversed.

    Step j of the member is time t = T-1-j: "update" with (B_t', R_t), then
    "predict" with (A_t', Q_t), starting from Q_T, so that its predicted
    covariance after step j is P_{T-1-j}.  Step T only updates (with no
    outputs) and is discarded.
    """
    T, n, m = system.T, system.n, system.m
    rev = slice(T - 1, None, -1)
    C = np.concatenate([np.swapaxes(system.B[rev], 1, 2), np.zeros((1, m, n))])
    V = np.concatenate([system.R[rev], np.eye(m)[None]])
    return C, V, np.swapaxes(system.A[rev], 1, 2), system.Q[:T][rev], system.QT


def riccati_gains(system: LQGSystem, P: np.ndarray) -> RiccatiResult:
    """Gains, S, S^{-1}B', B S^{-1} B' and the closed loop from P, in batched form."""
    A, B, R = system.A, system.B, system.R
    BT = np.swapaxes(B, 1, 2)
    P1 = P[1:]
    S = R + BT @ P1 @ B
    S = 0.5 * (S + np.swapaxes(S, 1, 2))
    F = np.linalg.solve(S, BT)  # S is positive definite because R is
    K = -F @ P1 @ A
    Lam = B @ F
    Lam = 0.5 * (Lam + np.swapaxes(Lam, 1, 2))
    Acl = A + B @ K
    return RiccatiResult(P=P, K=K, S=S, F=F, Lam=Lam, Acl=Acl)


def riccati(system: LQGSystem, *, shortcut: bool = True) -> RiccatiResult:
    """Run the backward recursion.

    It is run as the dual filter recursion (:func:`dual_member`) by
    :func:`lqgf_opt.closed_form.kalman.covariance_recursions`, which the solver also uses
    to run it together with the filters.  With ``shortcut`` (default), once P
    cycles bit for bit over a stretch of identical step data the rest of the
    stretch is copied (see :mod:`lqgf_opt.closed_form._recursion`); the result is bitwise
    identical to ``shortcut=False``.

    Raises
    ------
    SolverError
        P left the floating-point range (an unstable mode no input reaches,
        over a long horizon), or R_t + B_t' P_{t+1} B_t failed to factor.
    """
    from .kalman import covariance_recursions

    Sp, _, _ = covariance_recursions(
        [dual_member(system)], shortcut=shortcut, definite=[True],
        names=["control Riccati recursion (run backwards: step j is t = T-1-j)"])
    return riccati_gains(system, Sp[0][::-1].copy())
