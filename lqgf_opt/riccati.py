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

from .system import LQGSystem

__all__ = ["RiccatiResult", "riccati", "same_as_next"]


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


def same_as_next(*arrays: np.ndarray) -> np.ndarray:
    """``out[t]`` is True when every array is bitwise equal at t and t+1."""
    length = arrays[0].shape[0]
    out = np.ones(max(length - 1, 0), dtype=bool)
    for arr in arrays:
        out &= np.all(arr[1:] == arr[:-1], axis=tuple(range(1, arr.ndim)))
    return out


def riccati(system: LQGSystem) -> RiccatiResult:
    """Run the backward recursion.

    The loop is the only sequential part.  Once the data of consecutive steps
    is bitwise identical and P has reached a floating-point fixed point, every
    further step would compute the same bits again, so they are copied; the
    result is identical to running the loop in full.
    """
    A, B, Q, R = system.A, system.B, system.Q, system.R
    T, n = system.T, system.n
    P = np.empty((T + 1, n, n))
    P[T] = system.QT
    same = same_as_next(A, B, Q[:T], R)  # same[t]: data of step t equals step t+1
    BT = np.swapaxes(B, 1, 2)
    fixed = False
    for t in range(T - 1, -1, -1):
        if fixed and same[t]:
            P[t] = P[t + 1]
            continue
        P1 = P[t + 1]
        BtP = BT[t] @ P1
        BtPA = BtP @ A[t]
        S = R[t] + BtP @ B[t]
        G = np.linalg.solve(S, BtPA)
        Pt = Q[t] + A[t].T @ (P1 @ A[t]) - BtPA.T @ G
        Pt = 0.5 * (Pt + Pt.T)
        P[t] = Pt
        fixed = np.array_equal(Pt, P1)
    # Everything else follows from P in batched form.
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
