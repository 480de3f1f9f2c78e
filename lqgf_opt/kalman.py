"""Forward covariance recursion of the forecast-aware Kalman filter (Eqs. 9, 11, 17).

::

    Sigma_{0|-1} = X
    L_t        = Sigma_{t|t-1} C_t' (C_t Sigma_{t|t-1} C_t' + V_t)^+
    Sigma_t    = (I - L_t C_t) Sigma_{t|t-1} (I - L_t C_t)' + L_t V_t L_t'
    Sigma_{t+1|t} = A_t Sigma_t A_t' + Wpred_t

``Wpred_t`` is tilde-W_t for the forecast-aware filter and W_t for the
classical one.  ``^+`` is a pseudo-inverse: the innovation covariance may be
singular (V_t = 0, perfect forecasts, C rank-deficient) and the conditional
mean of a Gaussian is then still given by it.  The Joseph form keeps Sigma_t
symmetric PSD for any gain.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .riccati import same_as_next

__all__ = ["FilterResult", "kalman_covariances", "INNOVATION_RTOL"]

#: Eigenvalues of the innovation covariance below this fraction of the scale
#: that round-off in it can reach are treated as exact zeros (no information).
INNOVATION_RTOL = 1e-12


@dataclass(frozen=True)
class FilterResult:
    """Covariances and gains of the filter, time on the leading axis.

    Attributes
    ----------
    Sigma_pred : (T+1, n, n)   Sigma_{t|t-1}; Sigma_pred[0] = X
    Sigma : (T+1, n, n)        Sigma_t = Cov(x_t - x-hat_t)
    L : (T+1, n, k)            Kalman gains
    """

    Sigma_pred: np.ndarray
    Sigma: np.ndarray
    L: np.ndarray


def _gain(Sp: np.ndarray, C: np.ndarray, V: np.ndarray, tol: float) -> np.ndarray:
    CSp = C @ Sp
    Sy = CSp @ C.T + V
    Sy = 0.5 * (Sy + Sy.T)
    try:
        chol = np.linalg.cholesky(Sy)
        if np.min(np.diagonal(chol)) ** 2 > tol:
            return np.linalg.solve(Sy, CSp).T
    except np.linalg.LinAlgError:
        pass
    s, U = np.linalg.eigh(Sy)
    keep = s > max(tol, INNOVATION_RTOL * s[-1])
    if not np.any(keep):
        return np.zeros((Sp.shape[0], C.shape[0]))
    Uk = U[:, keep]
    return (CSp.T @ Uk) @ (Uk.T / s[keep, None])


def kalman_covariances(
    A: np.ndarray, C: np.ndarray, V: np.ndarray, X: np.ndarray, Wpred: np.ndarray
) -> FilterResult:
    """Run the filter's covariance recursion.

    Parameters
    ----------
    A : (T, n, n)
    C : (T+1, k, n)
    V : (T+1, k, k)
    X : (n, n)
    Wpred : (T, n, n)
        Covariance of the part of w_t unknown to the filter at time t.

    Returns
    -------
    FilterResult

    Notes
    -----
    As in :func:`lqgf_opt.riccati.riccati`, once the step data repeats bitwise
    and Sigma_{t|t-1} is a floating-point fixed point, the remaining steps are
    copied; the result is bitwise what the full loop gives.
    """
    T = A.shape[0]
    n, k = C.shape[2], C.shape[1]
    Sp_all = np.empty((T + 1, n, n))
    S_all = np.empty((T + 1, n, n))
    L_all = np.empty((T + 1, n, k))
    eye = np.eye(n)
    # Scale that round-off in Sigma_{t|t-1} (hence in the innovation covariance) can reach.
    c2 = np.sum(C * C, axis=(1, 2))
    a2 = np.sum(A * A, axis=(1, 2))
    vnorm = np.abs(V).sum(axis=(1, 2))
    wnorm = np.abs(Wpred).sum(axis=(1, 2))
    # same[t]: the data used by step t (C_t, V_t, A_t, Wpred_t) equals step t+1's
    same = np.zeros(T, dtype=bool)
    if T > 1:
        same[: T - 1] = same_as_next(C[:T], V[:T], A, Wpred)
    Sp = np.array(X, dtype=float)
    scale = np.trace(Sp)  # magnitude of what entered Sigma_{t|t-1}
    fixed = False  # step t would repeat step t-1 bit for bit
    for t in range(T + 1):
        Sp_all[t] = Sp
        if fixed:
            S_all[t] = S_all[t - 1]
            L_all[t] = L_all[t - 1]
            fixed = bool(same[t])
            continue
        Ct = C[t]
        L = _gain(Sp, Ct, V[t], INNOVATION_RTOL * (c2[t] * scale + vnorm[t]))
        IKC = eye - L @ Ct
        St = IKC @ Sp @ IKC.T + L @ V[t] @ L.T
        St = 0.5 * (St + St.T)
        S_all[t] = St
        L_all[t] = L
        if t == T:
            break
        Snext = A[t] @ St @ A[t].T + Wpred[t]
        Snext = 0.5 * (Snext + Snext.T)
        new_scale = a2[t] * np.trace(Sp) + wnorm[t] + np.trace(Snext)
        fixed = bool(same[t]) and new_scale == scale and np.array_equal(Snext, Sp)
        Sp, scale = Snext, new_scale
    return FilterResult(Sigma_pred=Sp_all, Sigma=S_all, L=L_all)
