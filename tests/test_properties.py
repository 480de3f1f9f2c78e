"""Property-based tests (hypothesis) over random small systems."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from lqgf_opt import solve

from conftest import random_problem
from dense_reference import impulse_value

problems = st.builds(
    lambda seed, n, m, k, T, tv, V0, lag, rank: random_problem(
        seed, n=n, m=m, k=k if not V0 else n, T=T, time_varying=tv, V_zero=V0,
        max_lag=lag, portion_rank=rank,
    ),
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 3),
    m=st.integers(1, 2),
    k=st.integers(1, 3),
    T=st.integers(1, 7),
    tv=st.booleans(),
    V0=st.booleans(),
    lag=st.integers(0, 6),
    rank=st.one_of(st.none(), st.just(1)),
)

SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@SETTINGS
@given(problems)
def test_structure_and_ordering(prob):
    sol = solve(prob)
    s, f, c = prob.system, prob.forecast, sol.cost
    scale = max(abs(c.classical), 1e-300)
    # the forecast never hurts, and both of its parts are non-negative
    assert c.total <= c.classical + 1e-9 * scale
    assert c.value_control >= -1e-9 * scale and c.value_filter >= -1e-9 * scale
    assert c.est >= -1e-9 * scale and c.lqr >= -1e-9 * scale
    # Riccati and filter covariances stay symmetric PSD
    for M in (sol.P, sol.Sigma, sol.Sigma_pred):
        assert np.array_equal(M, np.swapaxes(M, 1, 2))
        lam = np.linalg.eigvalsh(M)
        assert lam.min() >= -1e-9 * max(1.0, np.abs(lam).max())
    # N_0 <= P_{t+1}, and an earlier reveal is worth at least as much
    if f.K:
        P1 = sol.P[f.t + 1]
        tol = 1e-9 * max(1.0, np.abs(P1).max())
        assert np.linalg.eigvalsh(P1 - sol.N0).min() >= -tol
        for a in range(1, f.K):
            if f.t[a] == f.t[a - 1]:
                assert np.linalg.eigvalsh(sol.N0[a] - sol.N0[a - 1]).min() >= -tol
    # an earliest-revealed forecast is a lower bound
    early = solve(s, f.earliest()).cost.total
    assert early <= c.total + 1e-9 * scale


@SETTINGS
@given(problems)
def test_n0_against_dense_impulse(prob):
    sol = solve(prob)
    f = prob.forecast
    for k in range(0, f.K, max(1, f.K // 4)):
        ref = impulse_value(prob.system, int(f.t[k]), int(f.tau[k]))
        # two exact routes; allow round-off growing with conditioning
        assert_allclose(sol.N0[k], ref, rtol=1e-7, atol=1e-8 * max(1.0, np.abs(ref).max()))


@SETTINGS
@given(problems, st.floats(0.05, 20.0), st.floats(0.05, 20.0))
def test_bilinear_scaling(prob, a, b):
    from lqgf_opt import Forecast, LQGSystem
    s, f = prob.system, prob.forecast
    s2 = LQGSystem.create(s.A, s.B, s.C, a * s.Q[: s.T], a * s.R, b * s.X, b * s.V, horizon=s.T, QT=a * s.QT)
    f2 = Forecast.explicit(b * f.unforecast, [(x, y, b * c) for x, y, c in zip(f.t, f.tau, f.cov)], horizon=s.T)
    j1, j2 = solve(s, f).cost.total, solve(s2, f2).cost.total
    # J is linear in the weights and in the covariances
    assert_allclose(j2, a * b * j1, rtol=1e-8, atol=1e-12)
