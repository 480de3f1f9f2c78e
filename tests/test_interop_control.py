"""python-control interop: dlqr/dlqe agreement, StateSpace in and out, closing the loop there."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from conftest import EXAMPLES, random_psd
from lqgf_opt import Forecast, LQGSystem, ValidationError, load_problem, solve
from lqgf_opt.simulation.stationary import exact_per_step, simulate_stationary

control = pytest.importorskip("control")

from lqgf_opt.interop.control import (  # noqa: E402
    closed_loop_statespace, controller_statespace, loop_cost, loop_noise, plant_statespace,
)


@pytest.fixture(scope="module")
def robot():
    return solve(load_problem(EXAMPLES / "robot_stationary.json"))


def _random_stationary(seed: int, n=4, m=2, k=3):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n)) * 0.5
    A[0, 0] = 1.05                           # one unstable direction, still stabilisable
    B = rng.standard_normal((n, m))
    C = rng.standard_normal((k, n))
    sysm = LQGSystem.create(A, B, C, random_psd(rng, n) + 0.1 * np.eye(n), random_psd(rng, m) + 0.2 * np.eye(m),
                            None, random_psd(rng, k) + 0.1 * np.eye(k), horizon="infinite")
    W = random_psd(rng, n) + 0.05 * np.eye(n)
    return sysm, W


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_K_and_P_equal_dlqr(seed):
    sysm, W = _random_stationary(seed)
    sol = solve(sysm, Forecast.window(W, horizon="infinite", H=3, gamma=0.6, alpha=0.7))
    K, S, _ = control.dlqr(sysm.A, sysm.B, sysm.Q, sysm.R)
    # python-control's dlqr returns the gain of u = -K x; ours is u = K x (theory.md §1).
    # Both solve the same DARE with LAPACK: agreement to round-off of the matrices' scale.
    assert_allclose(sol.K, -K, rtol=1e-9, atol=1e-10 * np.abs(K).max())
    assert_allclose(sol.P, S, rtol=1e-9, atol=1e-10 * np.abs(S).max())
    # a wrong sign must be told apart
    assert not np.allclose(sol.K, K, rtol=1e-3)


@pytest.mark.parametrize("seed", [0, 1])
def test_filter_gains_equal_dlqe(seed):
    """dlqe returns the predictor gain A L (x-hat_{t+1|t} = A x-hat + ... + A L innovation) and Sigma_{t|t-1}."""
    sysm, W = _random_stationary(seed)
    sol = solve(sysm, Forecast.window(W, horizon="infinite", H=3, gamma=0.6, alpha=0.7))
    n = sysm.n
    for Wp, L, Sp in ((sol.forecast.total, sol.L_classical, sol.Sigma_pred_classical),
                      (sol.forecast.unforecast, sol.L, sol.Sigma_pred)):
        Lq, Pq, _ = control.dlqe(sysm.A, np.eye(n), sysm.C, Wp, sysm.V)
        # same DARE solved by two codes: round-off of the matrices' scale
        assert_allclose(sysm.A @ L, Lq, rtol=1e-8, atol=1e-10 * np.abs(Lq).max())
        assert_allclose(Sp, Pq, rtol=1e-8, atol=1e-10 * np.abs(Pq).max())
        # dlqe's gain is NOT the measurement-update gain L itself (A != I here)
        assert not np.allclose(L, Lq, rtol=1e-3)


def test_from_statespace_round_trip():
    rng = np.random.default_rng(5)
    A, B, C = rng.standard_normal((3, 3)) * 0.5, rng.standard_normal((3, 1)), rng.standard_normal((2, 3))
    plant = control.ss(A, B, C, np.zeros((2, 1)), dt=0.1)
    sysm = LQGSystem.from_statespace(plant, np.eye(3), 1.0, None, np.eye(2), horizon="infinite")
    assert sysm.T is None
    assert_allclose(sysm.A, A, rtol=0, atol=0)  # copied, not computed
    fin = LQGSystem.from_statespace(plant, np.eye(3), 1.0, np.eye(3), np.eye(2), horizon=7)
    assert fin.T == 7 and fin.B.shape == (7, 3, 1)


def test_from_statespace_rejects_continuous_and_feedthrough():
    cont = control.ss([[0.0]], [[1.0]], [[1.0]], [[0.0]])          # dt = 0: continuous time
    with pytest.raises(ValidationError, match="continuous-time"):
        LQGSystem.from_statespace(cont, 1, 1, None, 1, horizon="infinite")
    ff = control.ss([[0.5]], [[1.0]], [[1.0]], [[2.0]], dt=True)
    with pytest.raises(ValidationError, match="sys.D: must be zero"):
        LQGSystem.from_statespace(ff, 1, 1, None, 1, horizon="infinite")
    with pytest.raises(ValidationError, match="expected a python-control StateSpace"):
        LQGSystem.from_statespace(control.tf([1], [1, 0.5], True), 1, 1, None, 1, horizon="infinite")


def test_controller_statespace_matches_online_controller(robot):
    """The StateSpace controller and the ring-buffer controller give the same inputs."""
    ctrl_ss = controller_statespace(robot)
    assert ctrl_ss.isdtime(strict=True)
    s, fc = robot.system, robot.forecast
    assert ctrl_ss.ninputs == s.k + fc.K * s.n and ctrl_ss.noutputs == s.m
    rng = np.random.default_rng(11)
    N = 60
    ys = rng.standard_normal((N, s.k))
    rs = rng.standard_normal((N, fc.K, s.n))
    U = np.concatenate([ys, rs.reshape(N, -1)], axis=1).T
    resp = control.forced_response(ctrl_ss, T=np.arange(N), U=U)
    online = robot.controller()
    online.reset()
    u_online = np.array([online.step(ys[t], {t + int(l): rs[t, q] for q, l in enumerate(fc.lags)})
                         for t in range(N)])
    # the same linear recursion evaluated in two orders: round-off only
    assert_allclose(resp.outputs.T, u_online, rtol=1e-10, atol=1e-10 * np.abs(u_online).max())


def _noise(sol, N, rng):
    return loop_noise(sol, N, rng).T


def _batch_stats(c, batches):
    bm = c[: len(c) // batches * batches].reshape(batches, -1).mean(axis=1)
    return float(bm.mean()), float(bm.std(ddof=1) / math.sqrt(batches))


def test_python_control_closed_loop_cost_matches_monte_carlo(robot):
    """Close the loop in python-control, simulate it with forced_response, and compare the cost."""
    cl = closed_loop_statespace(robot)
    s = robot.system
    n = s.n
    rng = np.random.default_rng(2024)
    burn, N, batches = 100, 30000, 30
    U = _noise(robot, burn + N, rng)
    resp = control.forced_response(cl, T=np.arange(burn + N), U=U.T)
    x, u = resp.outputs[:n].T[burn:], resp.outputs[n:].T[burn:]
    c = np.einsum("ti,ij,tj->t", x, s.Q, x) + np.einsum("ti,ij,tj->t", u, s.R, u)
    pc_mean, pc_se = _batch_stats(c, batches)
    # loop_cost is the same time average (all 30000 steps divide into the batches)
    assert loop_cost(robot, resp, burn_in=burn) == pytest.approx(pc_mean, rel=1e-12)
    mc = simulate_stationary(robot, steps=2000, replicas=16, batches=10, seed=3)
    exact = exact_per_step(robot).per_step
    assert_allclose(exact, robot.cost.per_step, rtol=1e-12)  # Lyapunov vs DARE formulas: round-off
    # two independent estimates of the same per-step cost: within 4 combined standard errors
    comb = math.hypot(pc_se, mc.stderr)
    assert abs(pc_mean - mc.mean) <= 4 * comb, (pc_mean, mc.mean, comb)
    assert abs(pc_mean - exact) <= 4 * pc_se
    # the check has power: the classical cost is many standard errors away
    assert abs(pc_mean - robot.cost.classical) > 8 * comb


def test_python_control_loop_equals_toolkit_loop_on_the_same_noise(robot):
    """Same noise sequence through python-control's loop and through the online controller + plant."""
    cl = closed_loop_statespace(robot)
    s, fc = robot.system, robot.forecast
    n, k = s.n, s.k
    rng = np.random.default_rng(7)
    N = 300
    U = _noise(robot, N, rng)
    resp = control.forced_response(cl, T=np.arange(N), U=U.T)
    wt, v, r = U[:, :n], U[:, n:n + k], U[:, n + k:].reshape(N, fc.K, n)
    ctrl = robot.controller()
    ctrl.reset()
    D = fc.max_lag + 1
    x = np.zeros(n)
    future = np.zeros((D, n))
    xs, us = [], []
    for t in range(N):
        future[(t + fc.lags) % D] += r[t]
        u = ctrl.step_leads(s.C @ x + v[t], r[t])
        xs.append(x)
        us.append(u)
        x = s.A @ x + s.B @ u + future[t % D] + wt[t]
        future[t % D] = 0.0
    # identical arithmetic up to evaluation order: round-off relative to the signals' scale
    scale = np.abs(resp.outputs).max()
    assert_allclose(resp.outputs[:n].T, np.array(xs), rtol=0, atol=1e-9 * scale)
    assert_allclose(resp.outputs[n:].T, np.array(us), rtol=0, atol=1e-9 * scale)


def test_plant_and_controller_refuse_finite_solutions():
    sol = solve(load_problem(EXAMPLES / "robot.json"))
    with pytest.raises(ValidationError, match="stationary"):
        controller_statespace(sol)
    with pytest.raises(ValidationError, match="stationary"):
        plant_statespace(sol)
