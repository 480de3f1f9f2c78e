"""Brute-force dense references, independent of the closed-form recursions.

They solve small instances directly from the problem statement (stacked
least squares and Gaussian conditioning), so they share no code with
lqgf_opt's Riccati, Kalman or coupling modules.
"""

from __future__ import annotations

import numpy as np

from lqgf_opt import Forecast, LQGSystem


def impulse_value(system: LQGSystem, i: int, tau: int) -> np.ndarray:
    """N_0 of a portion of w_i revealed at tau, from the deterministic impulse problem.

    The impulse d enters x_{i+1}; inputs u_tau..u_{T-1} may react to it from
    tau on.  The optimal cost is d' N d with
    N = Psi' Qb Psi - Psi' Qb Gam (Gam' Qb Gam + Rb)^{-1} Gam' Qb Psi.
    With tau = i + 1 this is P_{i+1}.
    """
    T, n, m = system.T, system.n, system.m
    s0 = tau  # inputs u_tau..u_{T-1}
    lo = min(tau, i) + 1  # states x_lo..x_T (x_tau = 0 when the inputs start first)
    ns, nu = T - lo + 1, T - s0
    Gam = np.zeros((ns * n, max(nu, 1) * m))
    Psi = np.zeros((ns * n, n))
    for s in range(lo, T + 1):
        row = slice((s - lo) * n, (s - lo + 1) * n)
        for r in range(s0, s):
            Phi = np.eye(n)
            for q in range(s - 1, r, -1):
                Phi = Phi @ system.A[q]
            Gam[row, (r - s0) * m:(r - s0 + 1) * m] = Phi @ system.B[r]
        if s >= i + 1:
            Phi = np.eye(n)
            for q in range(s - 1, i, -1):
                Phi = Phi @ system.A[q]
            Psi[row] = Phi
    Qb = np.zeros((ns * n, ns * n))
    for s in range(lo, T + 1):
        sl = slice((s - lo) * n, (s - lo + 1) * n)
        Qb[sl, sl] = system.Q[s]
    base = Psi.T @ Qb @ Psi
    if nu == 0:
        return base
    Rb = np.zeros((nu * m, nu * m))
    for r in range(s0, T):
        sl = slice((r - s0) * m, (r - s0 + 1) * m)
        Rb[sl, sl] = system.R[r]
    H = Gam.T @ Qb @ Gam + Rb  # positive definite because R is
    cross = Gam.T @ Qb @ Psi
    out = base - cross.T @ np.linalg.solve(H, cross)
    return 0.5 * (out + out.T)


def conditional_error_covariances(system: LQGSystem, forecast: Forecast) -> np.ndarray:
    """Sigma_t = Cov(x_t | y_0..y_t, revealed portions) by dense Gaussian conditioning."""
    return _conditioning(system, forecast)[0]


def conditional_gains(system: LQGSystem, forecast: Forecast) -> list[np.ndarray]:
    """G_t with E[e_t | eta_0..eta_t] = G_t [eta_0; ...; eta_t] (see below)."""
    return _conditioning(system, forecast)[1]


def _conditioning(system: LQGSystem, forecast: Forecast):
    """Dense Gaussian conditioning of e_t on the purified outputs.

    x_t = (known part) + e_t with e_{t+1} = A_t e_t + tilde-w_t, e_0 = x_0, and the
    purified outputs eta_s = C_s e_s + v_s; the portions are independent of e.
    """
    T, n, k = system.T, system.n, system.k
    nprim = n + T * n + (T + 1) * k  # x_0, tilde-w_0..T-1, v_0..T
    cov = np.zeros((nprim, nprim))
    cov[:n, :n] = system.X
    for t in range(T):
        sl = slice(n + t * n, n + (t + 1) * n)
        cov[sl, sl] = forecast.unforecast[t]
    for t in range(T + 1):
        sl = slice(n + T * n + t * k, n + T * n + (t + 1) * k)
        cov[sl, sl] = system.V[t]
    E = np.zeros((n, nprim))
    E[:, :n] = np.eye(n)
    etas = []
    gains = []
    out = np.zeros((T + 1, n, n))
    for t in range(T + 1):
        H = system.C[t] @ E
        H[:, n + T * n + t * k: n + T * n + (t + 1) * k] += np.eye(k)
        etas.append(H)
        Y = np.vstack(etas)
        Syy = Y @ cov @ Y.T
        Sxy = E @ cov @ Y.T
        Sxx = E @ cov @ E.T
        # least squares instead of an inverse: Syy may be singular (V = 0, ...)
        gain = np.linalg.lstsq(Syy, Sxy.T, rcond=1e-12)[0].T
        out[t] = Sxx - gain @ Sxy.T
        gains.append(gain)
        if t < T:
            Enew = system.A[t] @ E
            Enew[:, n + t * n: n + (t + 1) * n] += np.eye(n)
            E = Enew
    return 0.5 * (out + np.swapaxes(out, 1, 2)), gains
