"""The conventions README.md states against python-control, checked numerically.

python-control's formulas (its documentation of ``dlqr`` and ``dlqe``):
``dlqr``: S = DARE(A, B, Q, R), K = (R + B'SB)^{-1} B'SA, for u = -K x;
``dlqe``: P = DARE(A', C', G QN G', RN), L = A P C' (C P C' + RN)^{-1}, for the
predictor x_e[n+1] = A x_e[n] + B u[n] + L (y[n] - C x_e[n]).
They are evaluated here with scipy's DARE solver (python-control is not a dependency).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla
from numpy.testing import assert_allclose

from lqgf_opt import Forecast, LQGSystem, solve

A = np.array([[0.995037, 0.098842], [-0.098842, 0.975269]])
B = np.array([[0.004963], [0.098842]])
C = np.array([[1.0, 0.0]])
Q, R = np.diag([1.0, 0.1]), np.array([[0.1]])
X, V = 0.1 * np.eye(2), np.array([[0.01]])
W = np.diag([0.001, 0.01])
T = 1500  # long enough for the finite-horizon recursions to reach their stationary values


def python_control_dlqr(A, B, Q, R):
    S = sla.solve_discrete_are(A, B, Q, R)
    return np.linalg.solve(R + B.T @ S @ B, B.T @ S @ A), S


def python_control_dlqe(A, G, C, QN, RN):
    P = sla.solve_discrete_are(A.T, C.T, G @ QN @ G.T, RN)
    return A @ P @ C.T @ np.linalg.inv(C @ P @ C.T + RN), P


def test_feedback_sign_and_riccati():
    sol = solve(LQGSystem.create(A, B, C, Q, R, X, V, horizon=T), Forecast.none(W, horizon=T))
    K_pc, S_pc = python_control_dlqr(A, B, Q, R)
    # far from the terminal step the finite-horizon quantities equal the stationary ones;
    # the gap shrinks geometrically with T - t, so 1e-8 is round-off plus a vanishing tail
    assert_allclose(sol.K[0], -K_pc, rtol=1e-8, atol=1e-10)   # u = K x-hat here, u = -K x there
    assert_allclose(sol.P[0], S_pc, rtol=1e-8, atol=1e-10)


def test_filter_gain_is_python_controls_gain_divided_by_A():
    gamma = 0.7
    sol = solve(LQGSystem.create(A, B, C, Q, R, X, V, horizon=T),
                Forecast.window(W, horizon=T, H=5, gamma=gamma, alpha=0.8))
    # the filter sees only the unforecastable part of w: QN = tilde-W = (1 - gamma) W, G = I
    L_pc, P_pc = python_control_dlqe(A, np.eye(2), C, (1 - gamma) * W, V)
    # the forward filter has converged by t = T (same tolerance reasoning as above)
    assert_allclose(A @ sol.L[T], L_pc, rtol=1e-8, atol=1e-12)        # dlqe returns A L
    assert_allclose(sol.Sigma_pred[T], P_pc, rtol=1e-8, atol=1e-14)   # dlqe's P is the a-priori one
    assert not np.allclose(sol.L[T], L_pc, rtol=1e-3)                 # they are different gains
    # and the a-posteriori covariance is the measurement update of P
    post = P_pc - P_pc @ C.T @ np.linalg.solve(C @ P_pc @ C.T + V, C @ P_pc)
    assert_allclose(sol.Sigma[T], post, rtol=1e-8, atol=1e-14)
