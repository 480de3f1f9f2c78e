"""Closed-form solver: analytic limits, identities, invariances and dense references."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.linalg import solve_discrete_are

from lqgf_opt import Forecast, LQGSystem, Problem, solve
from lqgf_opt.closed_form.kalman import kalman_covariances
from lqgf_opt.closed_form.riccati import riccati

from conftest import random_forecast, random_problem, random_psd, random_system
from dense_reference import conditional_error_covariances, impulse_value

GOLDEN = (1 + np.sqrt(5)) / 2


# ---------------------------------------------------------------- the paper's scalar example
def test_scalar_riccati_tends_to_golden_ratio(scalar_r1):
    sol = solve(scalar_r1)
    P = sol.P[:, 0, 0]
    # P = 1 + P - P^2/(1+P) has the positive root (1+sqrt 5)/2; convergence is
    # geometric, so 15 steps from the end it is exact to round-off.
    assert_allclose(P[: scalar_r1.system.T - 15], GOLDEN, rtol=1e-12, atol=0)
    assert P[-1] == 1.0  # P_T = Q_T = 1
    assert np.all(P >= 1.0)  # Fig. 1(b)


def test_scalar_n0_diagonal_tends_to_inverse_golden_ratio(scalar_r1):
    sol = solve(scalar_r1)
    fc = scalar_r1.forecast
    diag = np.array([sol.N0_at(t, t)[0, 0] for t in range(fc.T)])
    # N_0(t, t) = P - P^2/(1+P) = P/(1+P) -> 1/golden = 0.618...
    assert_allclose(diag[:-15], 1 / GOLDEN, rtol=1e-12, atol=0)
    assert np.all(sol.N0[:, 0, 0] <= 0.62)  # Fig. 1(a)


def test_scalar_n0_matches_dense_impulse_problem(scalar_r100):
    sol = solve(scalar_r100)
    fc = scalar_r100.forecast
    for k in range(0, fc.K, 7):
        ref = impulse_value(scalar_r100.system, int(fc.t[k]), int(fc.tau[k]))
        # two exact formulas for the same number; only round-off separates them
        assert_allclose(sol.N0[k], ref, rtol=1e-10, atol=1e-12)


# ---------------------------------------------------------------- identities
@pytest.mark.parametrize("seed", range(6))
def test_cost_identities(seed):
    prob = random_problem(seed, time_varying=seed % 2 == 1, T=7)
    sol = solve(prob)
    c = sol.cost
    sysm, fc = prob.system, prob.forecast
    # Eq. 25, second line: sum Tr(N0 W) + sum Tr(Q Sigma) + sum Tr(P (Sigma_pred - Sigma))
    alt = (np.einsum("kij,kji->", sol.N0, fc.cov)
           + np.einsum("tij,tji->", sysm.Q, sol.Sigma)
           + np.einsum("tij,tji->", sol.P, sol.Sigma_pred - sol.Sigma))
    # same quantity summed in a different order: round-off only
    assert_allclose(c.total, alt, rtol=1e-11, atol=0)
    assert_allclose(c.total, c.lqr + c.est, rtol=1e-14, atol=0)  # definition
    assert_allclose(c.value, c.value_control + c.value_filter, rtol=1e-9, atol=1e-12)  # decomposition
    assert c.value >= -1e-9 * c.classical


@pytest.mark.parametrize("seed", range(4))
def test_classical_cost_equals_solving_without_forecast(seed):
    prob = random_problem(seed, T=6)
    sol = solve(prob)
    cl = solve(prob.system, prob.forecast.ignored())
    assert_allclose(sol.cost.classical, cl.cost.total, rtol=1e-12, atol=0)  # same formula, same data
    assert cl.cost.forecast == 0.0 and cl.cost.value == pytest.approx(0.0, abs=1e-9 * cl.cost.total)


def test_gamma_zero_reproduces_classical(robot):
    W = robot.forecast.total
    sol = solve(robot.system, Forecast.window(W, horizon=robot.system.T, H=5, gamma=0.0, alpha=1.0))
    cl = solve(robot.system, Forecast.none(W, horizon=robot.system.T))
    # gamma = 0 leaves zero-covariance portions: the formulas coincide up to round-off
    assert_allclose(sol.cost.total, cl.cost.total, rtol=1e-12, atol=0)
    assert_allclose(sol.cost.total, sol.cost.classical, rtol=1e-12, atol=0)


def test_forecast_is_worth_something(robot):
    sol = solve(robot)
    assert sol.cost.total < sol.cost.classical
    assert sol.cost.est < sol.cost.classical_est


# ---------------------------------------------------------------- limits
def test_long_horizon_riccati_tends_to_dare(robot):
    sysm = robot.system.with_horizon(400)
    P = riccati(sysm).P
    ref = solve_discrete_are(sysm.A[0], sysm.B[0], sysm.Q[0], sysm.R[0])
    # the robot's closed loop contracts by ~0.8 per step: 400 steps is converged
    assert_allclose(P[0], ref, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("seed", range(3))
def test_long_horizon_limits_random(seed):
    rng = np.random.default_rng(100 + seed)
    n, m, k = 3, 2, 2
    A = rng.standard_normal((n, n)) * 0.4
    B = rng.standard_normal((n, m))
    C = rng.standard_normal((k, n))
    Q, R, V, W = random_psd(rng, n) + np.eye(n), random_psd(rng, m) + np.eye(m), np.eye(k), random_psd(rng, n)
    sysm = LQGSystem.create(A, B, C, Q, R, np.eye(n), V, horizon=300)
    sol = solve(sysm, Forecast.none(W, horizon=300))
    # both recursions contract geometrically; 300 steps is far past convergence
    assert_allclose(sol.P[0], solve_discrete_are(A, B, Q, R), rtol=1e-8, atol=1e-10)
    assert_allclose(sol.Sigma_pred[-1], solve_discrete_are(A.T, C.T, W, V), rtol=1e-8, atol=1e-10)


# ---------------------------------------------------------------- invariances
@pytest.mark.parametrize("seed", range(4))
def test_state_coordinate_change(seed):
    prob = random_problem(seed, time_varying=True, T=6)
    s, f = prob.system, prob.forecast
    rng = np.random.default_rng(seed + 50)
    Tm = np.eye(s.n) + 0.3 * rng.standard_normal((s.n, s.n))
    Ti = np.linalg.solve(Tm, np.eye(s.n))  # Tm is well conditioned by construction
    cong = lambda M: Tm @ M @ Tm.T  # covariances
    congi = lambda M: Ti.T @ M @ Ti  # weights
    s2 = LQGSystem.create(
        Tm @ s.A @ Ti, Tm @ s.B, s.C @ Ti, congi(s.Q[: s.T]), s.R, cong(s.X), s.V,
        horizon=s.T, QT=congi(s.QT),
    )
    f2 = Forecast.explicit(cong(f.unforecast), [(a, b, cong(c)) for a, b, c in zip(f.t, f.tau, f.cov)], horizon=s.T)
    a, b = solve(s, f), solve(s2, f2)
    # an exact change of variables; only round-off of the transformed data differs
    for name in ("total", "lqr", "est", "forecast", "classical"):
        assert_allclose(getattr(b.cost, name), getattr(a.cost, name), rtol=1e-9, atol=1e-12)
    assert_allclose(b.P, congi(a.P), rtol=1e-8, atol=1e-10)
    assert_allclose(b.N0, congi(a.N0), rtol=1e-8, atol=1e-10)
    assert_allclose(b.K, a.K @ Ti, rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("a,b", [(3.0, 0.5), (0.01, 200.0)])
def test_cost_scales_linearly(a, b):
    prob = random_problem(7, T=6)
    s, f = prob.system, prob.forecast
    s2 = LQGSystem.create(s.A, s.B, s.C, a * s.Q[: s.T], a * s.R, b * s.X, b * s.V, horizon=s.T, QT=a * s.QT)
    f2 = Forecast.explicit(b * f.unforecast, [(x, y, b * c) for x, y, c in zip(f.t, f.tau, f.cov)], horizon=s.T)
    s1, s2_ = solve(s, f), solve(s2, f2)
    # J is bilinear in (weights, covariances); gains are scale-free
    assert_allclose(s2_.cost.total, a * b * s1.cost.total, rtol=1e-10, atol=0)
    assert_allclose(s2_.K, s1.K, rtol=1e-9, atol=1e-12)
    assert_allclose(s2_.L, s1.L, rtol=1e-9, atol=1e-12)


# ---------------------------------------------------------------- dense references
@pytest.mark.parametrize("seed", range(5))
def test_n0_matches_dense_impulse_problem(seed):
    prob = random_problem(seed, time_varying=True, T=6, max_lag=5)
    sol = solve(prob)
    fc = prob.forecast
    for k in range(fc.K):
        ref = impulse_value(prob.system, int(fc.t[k]), int(fc.tau[k]))
        # independent exact formulas; tolerance covers round-off in the dense solve
        assert_allclose(sol.N0[k], ref, rtol=1e-8, atol=1e-10 * np.abs(ref).max())
    for i in range(prob.system.T):
        # P_{i+1} is the value of an impulse revealed one step after it hits
        assert_allclose(sol.P[i + 1], impulse_value(prob.system, i, i + 1), rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("seed,V_zero,unforecast_rank", [(0, False, None), (1, True, None), (2, True, 1), (3, False, 0)])
def test_filter_matches_dense_conditioning(seed, V_zero, unforecast_rank):
    rng = np.random.default_rng(seed)
    sysm = random_system(rng, n=3, m=1, k=3 if V_zero else 2, T=5, time_varying=True, V_zero=V_zero)
    fc = random_forecast(rng, 5, 3, unforecast_rank=unforecast_rank)
    sol = solve(sysm, fc)
    ref = conditional_error_covariances(sysm, fc)
    scale = np.abs(ref).max() + np.abs(sysm.X).max()
    # exact Gaussian conditioning both ways; lstsq vs recursion round-off
    assert_allclose(sol.Sigma, ref, rtol=1e-7, atol=1e-9 * scale)


def test_n0_ordering_everywhere(robot):
    sol = solve(robot)
    fc = robot.forecast
    P1 = sol.P[fc.t + 1]
    tol = 1e-12 * np.abs(P1).max()
    assert np.linalg.eigvalsh(P1 - sol.N0).min() >= -tol  # N0 <= P_{t+1}
    assert np.linalg.eigvalsh(sol.N0).min() >= -tol  # N0 >= 0
    for k in range(1, fc.K):
        if fc.t[k] == fc.t[k - 1]:  # same w_t, tau[k] = tau[k-1] + 1: later reveal
            assert np.linalg.eigvalsh(sol.N0[k] - sol.N0[k - 1]).min() >= -tol


# ---------------------------------------------------------------- singular data
def test_perfect_observation_and_perfect_forecast():
    n = 2
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.0], [0.1]])
    sysm = LQGSystem.create(A, B, np.eye(n), np.diag([1.0, 0.0]), [[0.1]], np.eye(n), np.zeros((n, n)), horizon=8)
    W = np.array([[0.5, 0.1], [0.1, 0.2]])
    sol = solve(sysm, Forecast.preview(W, horizon=8, H=2))
    # V = 0 and C = I: the state is known exactly; a perfect preview leaves nothing unknown
    assert_allclose(sol.Sigma, 0.0, atol=1e-12, rtol=0)
    assert_allclose(sol.cost.est, 0.0, atol=1e-10, rtol=0)
    assert np.all(np.isfinite(sol.L))
    # with V = 0 and no forecast the filter still knows the state exactly
    cl = solve(sysm, Forecast.none(W, horizon=8))
    assert_allclose(cl.Sigma, 0.0, atol=1e-12, rtol=0)


def test_rank_deficient_everything():
    rng = np.random.default_rng(5)
    sysm = random_system(rng, n=3, m=1, k=1, T=6, Q_rank=1)
    X = random_psd(rng, 3, 1)
    sysm = LQGSystem.create(sysm.A, sysm.B, sysm.C, sysm.Q[:6], sysm.R, X, np.zeros((1, 1)), horizon=6)
    fc = random_forecast(rng, 6, 3, unforecast_rank=1, portion_rank=1)
    sol = solve(sysm, fc)
    ref = conditional_error_covariances(sysm, fc)
    # singular innovation covariances; see test_filter_matches_dense_conditioning
    assert_allclose(sol.Sigma, ref, rtol=1e-7, atol=1e-9)
    assert np.isfinite(sol.cost.total) and sol.cost.total >= 0


# ---------------------------------------------------------------- exact shortcut
@pytest.mark.parametrize("T", [40, 333, 2000])
def test_shortcut_is_bitwise_exact(robot, T):
    s = robot.system.with_horizon(T)
    W = robot.forecast.total[0]
    f = Forecast.window(W, horizon=T, H=5, gamma=0.4, alpha=1.0)
    r1, r2 = riccati(s), riccati(s, shortcut=False)
    assert np.array_equal(r1.P, r2.P)
    k1 = kalman_covariances(s.A, s.C, s.V, s.X, f.unforecast, f.total)
    k2 = kalman_covariances(s.A, s.C, s.V, s.X, f.unforecast, f.total, shortcut=False)
    for a, b in zip(k1, k2):
        assert np.array_equal(a.Sigma, b.Sigma) and np.array_equal(a.L, b.L)
        assert np.array_equal(a.Sigma_pred, b.Sigma_pred)


def test_shortcut_with_piecewise_constant_data(robot):
    """Constant stretches separated by a change: the copy must stop at the change."""
    s0 = robot.system
    T = 300
    A = np.stack([s0.A[0]] * 150 + [s0.A[0] * 0.9] * 150)
    Q = np.stack([np.eye(4)] * 100 + [2 * np.eye(4)] * 200)
    s = LQGSystem.create(A, s0.B[0], np.eye(4), Q, np.eye(2), np.eye(4), np.eye(4), horizon=T)
    W = robot.forecast.total[0]
    r1, r2 = riccati(s), riccati(s, shortcut=False)
    assert np.array_equal(r1.P, r2.P)
    Wt = np.stack([W] * 200 + [0.5 * W] * 100)
    k1, = kalman_covariances(s.A, s.C, s.V, s.X, Wt)
    k2, = kalman_covariances(s.A, s.C, s.V, s.X, Wt, shortcut=False)
    assert np.array_equal(k1.Sigma, k2.Sigma) and np.array_equal(k1.L, k2.L)


def test_solver_batched_loop_matches_standalone_recursions(robot):
    """solve() runs the control recursion with both filters in one batched loop."""
    prob = random_problem(21, time_varying=True, T=9, k=3)
    for p in (robot, prob):
        sol = solve(p)
        s, f = p.system, p.forecast
        r = riccati(s)
        kf, kc = kalman_covariances(s.A, s.C, s.V, s.X, f.unforecast, f.total)
        # same arithmetic per member; batching may only change BLAS blocking
        assert_allclose(sol.P, r.P, rtol=1e-13, atol=0)
        assert_allclose(sol.K, r.K, rtol=1e-12, atol=1e-14)
        assert_allclose(sol.Sigma, kf.Sigma, rtol=1e-13, atol=1e-15)
        assert_allclose(sol.L, kf.L, rtol=1e-12, atol=1e-14)
        assert_allclose(sol.Sigma_classical, kc.Sigma, rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("which", ["control", "filter"])
def test_overflow_is_a_clear_error(which):
    """An unstable mode that no input reaches (or no output sees) over a long horizon."""
    from lqgf_opt import SolverError
    A = np.diag([1.5, 0.5])
    if which == "control":
        s = LQGSystem.create(A, [[0.0], [1.0]], np.eye(2), np.eye(2), 1.0, np.eye(2), np.eye(2), horizon=1000)
        match = "control Riccati recursion"
    else:
        s = LQGSystem.create(A, np.eye(2), [[0.0, 1.0]], np.zeros((2, 2)), np.eye(2), np.eye(2), 1.0, horizon=1000)
        match = "Kalman filter"
    with pytest.raises(SolverError, match=match + r".*not finite at step"):
        solve(s, Forecast.none(np.eye(2), horizon=1000))
