"""Forecast models: window conventions, preview, none, derived forecasts."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from lqgf_opt import Forecast

W = np.array([[1.0, 0.3], [0.3, 2.0]])


@pytest.mark.parametrize("convention,depth", [("lookahead", 3), ("ratio", 4)])
@pytest.mark.parametrize("alpha", [0.5, 1.0, 3.0])
def test_window_portions(convention, depth, alpha):
    T, H, gamma = 8, 3, 0.6
    f = Forecast.window(W, horizon=T, H=H, gamma=gamma, alpha=alpha, convention=convention)
    assert_allclose(f.unforecast, (1 - gamma) * np.broadcast_to(W, (T, 2, 2)), rtol=1e-15, atol=0)  # definition
    for t in range(T):
        rows = np.nonzero(f.t == t)[0]
        taus = f.tau[rows]
        assert taus.tolist() == list(range(max(0, t - depth + 1), t + 1))
        # hat-W_t sums to gamma W_t (renormalised over the taus that exist)
        assert_allclose(f.cov[rows].sum(axis=0), gamma * W, rtol=1e-13, atol=0)
        for a, b in zip(rows[:-1], rows[1:]):  # tau and tau+1
            assert_allclose(f.cov[a], alpha * f.cov[b], rtol=1e-12, atol=0)  # hat-W^(tau-1) = alpha hat-W^(tau)
    assert_allclose(f.total, np.broadcast_to(W, (T, 2, 2)), rtol=1e-14, atol=0)


def test_window_extreme_alpha_does_not_overflow():
    f = Forecast.window(W, horizon=6, H=4, gamma=1.0, alpha=1e300)
    assert np.all(np.isfinite(f.cov))
    # essentially all of hat-W_t is revealed at the earliest tau
    assert_allclose(f.cov[f.index(5, 2)], W, rtol=1e-12, atol=0)


def test_preview_and_none():
    f = Forecast.preview(W, horizon=5, H=2)
    assert f.tau.tolist() == [0, 0, 1, 2, 3] and f.t.tolist() == [0, 1, 2, 3, 4]
    assert not np.any(f.unforecast)
    g = Forecast.none([W * (t + 1) for t in range(5)], horizon=5)
    assert g.K == 0 and np.array_equal(g.unforecast[3], 4 * W)


def test_earliest_truncated_ignored():
    f = Forecast.window(W, horizon=6, H=3, gamma=0.5, alpha=2.0)
    e = f.earliest()
    assert np.all(e.tau == 0) and e.t.tolist() == list(range(6))
    assert_allclose(e.cov, f.forecastable, rtol=1e-14, atol=0)  # merged per t
    tr = f.truncated(1)
    assert np.array_equal(tr.tau, tr.t)  # everything revealed just in time
    assert_allclose(tr.forecastable, f.forecastable, rtol=1e-14, atol=0)
    assert np.array_equal(f.truncated(3).tau, f.tau) and np.array_equal(f.truncated(9).cov, f.cov)
    ig = f.ignored()
    assert ig.K == 0
    assert_allclose(ig.unforecast, f.total, rtol=1e-14, atol=0)  # sums of the same numbers


def test_round_trip_through_dict():
    from lqgf_opt import LQGSystem, Problem, parse_problem
    s = LQGSystem.create(np.eye(2), [[0.0], [1.0]], np.eye(2), np.eye(2), 1.0, np.eye(2), np.eye(2), horizon=4)
    for f in (Forecast.window(W, horizon=4, H=2, gamma=0.5, alpha=2.0),
              Forecast.preview(W, horizon=4, H=3), Forecast.none(W, horizon=4),
              Forecast.explicit(0.5 * W, [(1, 0, W), (3, 3, 0.1 * W)], horizon=4)):
        p2 = parse_problem(Problem(s, f).to_dict())
        assert np.array_equal(p2.forecast.cov, f.cov) and np.array_equal(p2.forecast.tau, f.tau)
        assert np.array_equal(p2.forecast.unforecast, f.unforecast)
        assert np.array_equal(p2.system.A, s.A)
