"""The online controller: Eq. 21 step by step, the MMSE estimate, batching, errors."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from lqgf_opt import DimensionError, ForecastError, solve

from conftest import random_problem
from dense_reference import conditional_gains


def sample_primitives(prob, rng):
    s, f = prob.system, prob.forecast

    def draw(C):
        ev, U = np.linalg.eigh(C)
        return U @ (np.sqrt(np.clip(ev, 0, None)) * rng.standard_normal(len(ev)))

    return dict(
        x0=draw(s.X), v=[draw(s.V[t]) for t in range(s.T + 1)],
        wt=[draw(f.unforecast[t]) for t in range(s.T)], p=[draw(c) for c in f.cov],
    )


def run_loop(prob, prim, ctrl):
    s, f = prob.system, prob.forecast
    x = prim["x0"].copy()
    xs, us, ys, hats = [], [], [], []
    ctrl.reset()
    for t in range(s.T):
        y = s.C[t] @ x + prim["v"][t]
        rev = {}
        for k in f.revealed_at(t):
            i = int(f.t[k])
            rev[i] = rev.get(i, 0) + prim["p"][k]
        u = ctrl.step(y, rev)
        xs.append(x); us.append(u); ys.append(y); hats.append(ctrl.x_hat)
        w = prim["wt"][t] + sum(prim["p"][k] for k in np.nonzero(f.t == t)[0])
        x = s.A[t] @ x + s.B[t] @ u + w
    return xs, us, ys, hats


@pytest.mark.parametrize("seed", range(4))
def test_controller_follows_eq21(seed):
    prob = random_problem(seed, T=6, time_varying=seed % 2 == 0, max_lag=4)
    sol = solve(prob)
    s, f = prob.system, prob.forecast
    prim = sample_primitives(prob, np.random.default_rng(seed))
    xs, us, ys, hats = run_loop(prob, prim, sol.controller())
    for t in range(s.T):
        # Eq. 21 written out with the coupling matrices M_{i,t+1}
        known = {}
        for k in range(f.K):
            if f.tau[k] <= t and f.t[k] >= t:
                known[int(f.t[k])] = known.get(int(f.t[k]), 0) + prim["p"][k]
        P1, B = sol.P[t + 1], s.B[t]
        r = P1 @ s.A[t] @ hats[t] + P1 @ known.get(t, np.zeros(s.n))
        for i, d in known.items():
            if i > t:
                r = r + sol.M(i, t + 1).T @ d
        u_ref = -np.linalg.solve(sol.S[t], B.T @ r)
        # the same linear law evaluated in two orders: round-off only
        assert_allclose(us[t], u_ref, rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize("seed,V_zero", [(0, False), (1, True), (2, False)])
def test_estimate_is_the_conditional_mean(seed, V_zero):
    prob = random_problem(seed, T=5, time_varying=True, V_zero=V_zero, k=3 if V_zero else 2)
    sol = solve(prob)
    s, f = prob.system, prob.forecast
    prim = sample_primitives(prob, np.random.default_rng(10 + seed))
    xs, us, ys, hats = run_loop(prob, prim, sol.controller())
    gains = conditional_gains(s, f)
    # z: the model state driven by the applied inputs and the known hat-w
    z = np.zeros(s.n)
    etas = []
    for t in range(s.T):
        etas.append(ys[t] - s.C[t] @ z)
        ref = z + gains[t] @ np.concatenate(etas)
        # exact conditional mean both ways; lstsq round-off in the dense one
        assert_allclose(hats[t], ref, rtol=1e-7, atol=1e-8 * (1 + np.abs(ref).max()))
        what = sum((prim["p"][k] for k in np.nonzero(f.t == t)[0]), np.zeros(s.n))
        z = s.A[t] @ z + s.B[t] @ us[t] + what


def test_stored_and_recomputed_coupling_agree(robot):
    sol = solve(robot)
    for i, j, M in list(zip(sol.M_i, sol.M_j, sol.M_stored))[::37]:
        ref = sol.P[i + 1].copy()
        for s_ in range(i, j - 1, -1):
            ref = ref @ sol.Acl[s_]
        # same products in the same order
        assert_allclose(M, ref, rtol=1e-12, atol=1e-12)
    # a pair the forecast does not need is computed on demand
    assert_allclose(sol.M(40, 10), sol.M(40, 11) @ sol.Acl[10], rtol=1e-12, atol=1e-12)
    assert np.array_equal(sol.M(7, 8), sol.P[8])


def test_batch_equals_single_loops():
    prob = random_problem(3, T=5)
    sol = solve(prob)
    s, f = prob.system, prob.forecast
    rng = np.random.default_rng(0)
    N = 3
    Y = rng.standard_normal((s.T, N, s.k))
    revs = []
    for t in range(s.T):
        revs.append({int(f.t[k]): rng.standard_normal((N, s.n)) for k in f.revealed_at(t)})
    batch = sol.controller()
    batch.reset(N)
    ub = np.stack([batch.step(Y[t], revs[t]) for t in range(s.T)])
    for j in range(N):
        c = sol.controller()
        c.reset()
        uj = np.stack([c.step(Y[t, j], {i: v[j] for i, v in revs[t].items()}) for t in range(s.T)])
        # identical arithmetic per row, up to BLAS blocking
        assert_allclose(ub[:, j], uj, rtol=1e-13, atol=1e-13)


def test_controller_errors(robot):
    sol = solve(robot)
    c = sol.controller()
    c.reset()
    W = np.zeros(4)
    with pytest.raises(DimensionError, match=r"y\[0\]: expected shape \(4,\)"):
        c.step(np.zeros(3), {})
    with pytest.raises(ForecastError, match="no portion of w_7 is declared with tau=0"):
        c.step(np.zeros(4), {7: W})
    with pytest.raises(ForecastError, match=r"portion \(t=0, tau=0\) is declared but was not handed in"):
        c.step(np.zeros(4), {})
    full = {i: W for i in range(5)}
    c.step(np.zeros(4), full)
    assert c.t == 1
    with pytest.raises(DimensionError, match=r"revealed\[5\] at step 1"):
        c.step(np.zeros(4), {5: np.zeros(3)})
    c.reset(2)
    with pytest.raises(DimensionError, match=r"expected shape \(2, 4\)"):
        c.step(np.zeros(4), full)
    with pytest.raises(ValueError, match="batch"):
        c.reset(0)


def test_step_past_horizon_and_zero_portions():
    from lqgf_opt import Forecast, LQGSystem
    s = LQGSystem.create(1, 1, 1, 1, 1, 1, 1, horizon=2)
    sol = solve(s, Forecast.window(1, horizon=2, H=2, gamma=0.0, alpha=1.0))
    c = sol.controller()
    c.reset()
    c.step([1.0])  # zero-covariance portions may be omitted: they are 0 a.s.
    c.step([1.0])
    with pytest.raises(DimensionError, match="horizon T=2 is reached"):
        c.step([1.0])
