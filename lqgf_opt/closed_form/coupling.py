"""Coupling matrices M_{i,t} (Eq. 19), coefficients N_0 (Eq. 20) and feedforward gains.

With the closed-loop matrix Acl_t = A_t + B_t K_t and Lam_t = B_t S_t^{-1} B_t'::

    M_{i,i+1} := P_{i+1}                       (convention, makes the formulas uniform)
    M_{i,t}    = M_{i,t+1} Acl_t,  t <= i      (Eq. 19)
    N_0(hat-w_i^(tau)) = P_{i+1} - sum_{s=tau}^{i} M_{i,s+1} Lam_s M_{i,s+1}'   (Eq. 20, unrolled)

and the optimal law (Eq. 21) is ``u_t = K_t x-hat_t - sum_{i>=t} G_{t,i} hat-w_{i|t}`` with
``G_{t,i} = S_t^{-1} B_t' M_{i,t+1}'``.

Only the pairs the forecast needs are formed: M_{i,j} for j in
(min tau of w_i, i], i.e. sum_i (i - min tau_i) matrices, computed lag by lag
in batched form.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["CouplingResult", "coupling"]


@dataclass(frozen=True)
class CouplingResult:
    """Sparse coupling data.

    Attributes
    ----------
    N0 : (K, n, n)
        N_0 of each declared portion, aligned with the forecast arrays.
    M_i, M_j : (P,) int
        Stored coupling matrices are M_{M_i[p], M_j[p]}, sorted by (j, i).
    M : (P, n, n)
    ff_t, ff_i : (Q,) int
        Feedforward pairs (t, i), i >= t, sorted by (t, i).
    ff_gain : (Q, m, n)
        G_{t,i}; ``ff_start[t]:ff_start[t+1]`` are the rows of step t.
    ff_start : (T+1,) int
    """

    N0: np.ndarray
    M_i: np.ndarray
    M_j: np.ndarray
    M: np.ndarray
    ff_t: np.ndarray
    ff_i: np.ndarray
    ff_gain: np.ndarray
    ff_start: np.ndarray


def coupling(
    P: np.ndarray,
    Acl: np.ndarray,
    Lam: np.ndarray,
    F: np.ndarray,
    t: np.ndarray,
    tau: np.ndarray,
) -> CouplingResult:
    """Compute N_0 for portions (t[k], tau[k]) and the M / feedforward data they need."""
    T, n = Acl.shape[0], Acl.shape[1]
    m = F.shape[1]
    K = t.size
    N0 = np.empty((K, n, n))
    # disturbance indices i with portions (t is sorted)
    rows = t[np.concatenate(([True], t[1:] != t[:-1]))] if K else t
    min_tau = np.full(T, T, dtype=np.int64)
    np.minimum.at(min_tau, t, tau)
    lag = rows - min_tau[rows]                # deepest reveal lag of each w_i
    row_of = np.full(T, -1, dtype=np.int64)
    row_of[rows] = np.arange(rows.size)
    # portion k is finished after adding the term s = tau[k], i.e. at lag t-tau
    port_lag = t - tau
    port_row = row_of[t] if K else np.zeros(0, dtype=np.int64)

    cur = P[rows + 1].copy()                  # M_{i, i+1-k} at lag k
    cum = np.zeros_like(cur)
    Mi, Mj, Ms = [], [], []
    maxlag = int(lag.max()) if rows.size else -1
    for k in range(maxlag + 1):
        act = np.nonzero(lag >= k)[0]
        s = rows[act] - k
        Ma = cur[act]
        cum[act] += Ma @ Lam[s] @ Ma.transpose(0, 2, 1).copy()
        done = np.nonzero(port_lag == k)[0]
        if done.size:
            r = port_row[done]
            N0[done] = P[t[done] + 1] - cum[r]
        nxt = np.nonzero(lag >= k + 1)[0]
        if nxt.size:
            # M_{i, s} = M_{i, s+1} Acl_s for the rows that go one lag deeper
            s_n = rows[nxt] - k
            cur[nxt] = cur[nxt] @ Acl[s_n]
            Mi.append(rows[nxt])
            Mj.append(s_n)
            Ms.append(cur[nxt].copy())
    N0 = 0.5 * (N0 + np.swapaxes(N0, 1, 2))

    if Mi:
        M_i = np.concatenate(Mi)
        M_j = np.concatenate(Mj)
        M = np.concatenate(Ms)
        order = np.lexsort((M_i, M_j))
        M_i, M_j, M = M_i[order], M_j[order], M[order]
    else:
        M_i = np.zeros(0, dtype=np.int64)
        M_j = np.zeros(0, dtype=np.int64)
        M = np.zeros((0, n, n))

    # Feedforward: step t uses d_t (gain F_t P_{t+1}) and every d_i, i > t, with a
    # portion revealed by t, i.e. a stored M_{i, t+1}.
    cur_t = rows
    cur_g = F[rows] @ P[rows + 1]
    fut_t = M_j - 1
    fut_g = F[fut_t] @ M.transpose(0, 2, 1).copy()
    ff_t = np.concatenate([cur_t, fut_t]).astype(np.int64)
    ff_i = np.concatenate([rows, M_i]).astype(np.int64)
    ff_gain = np.concatenate([cur_g, fut_g]) if ff_t.size else np.zeros((0, m, n))
    order = np.lexsort((ff_i, ff_t))
    ff_t, ff_i, ff_gain = ff_t[order], ff_i[order], ff_gain[order]
    ff_start = np.searchsorted(ff_t, np.arange(T + 1)).astype(np.int64)
    return CouplingResult(
        N0=N0, M_i=M_i, M_j=M_j, M=M, ff_t=ff_t, ff_i=ff_i, ff_gain=ff_gain, ff_start=ff_start
    )
