"""Revised forecasts -> portions (issue 8, item 6): the controller sees exactly what it would
have seen had it been handed the portions directly."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from lqgf_opt import (
    DimensionError, Forecast, ForecastError, LQGSystem, RevisionTracker, ValidationError, load_problem,
    portions_from_revisions, solve,
)

from conftest import EXAMPLES

# the mass-spring-damper of issue 8 (ZOH at dt = 0.1)
MSD = dict(A=[[0.995037, 0.098842], [-0.098842, 0.975269]], B=[[0.004963], [0.098842]], C=[[1.0, 0.0]],
           Q=np.diag([1.0, 0.1]), R=0.1, X=0.1 * np.eye(2), V=0.01)
W = np.diag([0.001, 0.01])
T = 30


def msd_solution(forecast):
    return solve(LQGSystem.create(**MSD, horizon=T), forecast)


FORECASTS = {
    "window-lookahead": lambda: Forecast.window(W, horizon=T, H=5, gamma=0.7, alpha=0.8),
    "window-ratio": lambda: Forecast.window(W, horizon=T, H=5, gamma=0.7, alpha=1.3, convention="ratio"),
    "preview": lambda: Forecast.preview(W, horizon=T, H=3),
    "none": lambda: Forecast.none(W, horizon=T),
}


def draw_portions(forecast, rng, dyadic):
    """One realisation of every declared portion; dyadic values make every sum exact."""
    out = {}
    for i, tau, cov in zip(forecast.t.tolist(), forecast.tau.tolist(), forecast.cov):
        p = rng.multivariate_normal(np.zeros(forecast.n), cov)
        out[(i, tau)] = np.round(p * 2.0**20) / 2.0**20 if dyadic else p
    return out


def published(forecast, portions, tau, ahead):
    """What a forecaster publishes at tau: E[w_i | info at tau] = sum of portions revealed so far,
    for i = tau .. tau + ahead - 1 (zeros where nothing is known yet, as the model says)."""
    preds = {}
    for i in range(tau, min(tau + ahead, forecast.T)):
        acc = np.zeros(forecast.n)
        for s in range(tau + 1):
            if (i, s) in portions:
                acc = acc + portions[(i, s)]
        preds[i] = acc
    return preds


def direct(forecast, portions, tau):
    """The portions revealed at tau, keyed by disturbance index, as the controller takes them."""
    return {i: p for (i, s), p in portions.items() if s == tau}


def run_both(sol, portions, ys, ahead):
    fc = sol.forecast
    a, b = sol.controller(), sol.controller()
    tracker = RevisionTracker(fc)
    ua, ub = [], []
    for t in range(fc.T):
        ua.append(a.step(ys[t], direct(fc, portions, t)))
        ub.append(b.step(ys[t], tracker.portions(t, published(fc, portions, t, ahead))))
        for i in range(t + 1, fc.T):  # (the controller drops w_t once it has used it)
            assert_array_equal(tracker.handed_on(i), b.known_forecast(i))  # the tracker mirrors the controller
    return np.array(ua), np.array(ub), a, b


@pytest.mark.parametrize("name", list(FORECASTS) + ["explicit"])
def test_same_u_exactly_when_sums_are_exact(name):
    if name == "explicit":
        sol = solve(load_problem(EXAMPLES / "time_varying.json"))
    else:
        sol = msd_solution(FORECASTS[name]())
    rng = np.random.default_rng(11)
    portions = draw_portions(sol.forecast, rng, dyadic=True)
    ys = rng.normal(size=(sol.system.T, sol.system.k))
    # the forecaster publishes further ahead than the model's window: those predictions are zero
    ua, ub, a, b = run_both(sol, portions, ys, ahead=8)
    assert_array_equal(ua, ub)
    assert_array_equal(a.x_hat, b.x_hat)


def test_same_u_to_round_off_for_general_floats():
    sol = msd_solution(FORECASTS["window-lookahead"]())
    rng = np.random.default_rng(5)
    portions = draw_portions(sol.forecast, rng, dyadic=False)
    ys = rng.normal(size=(T, 1))
    ua, ub, _, _ = run_both(sol, portions, ys, ahead=5)
    # a difference of two predictions re-creates each portion to one rounding of the
    # prediction (|p| <~ 0.3 here, so ~1e-16); the linear law carries that over
    assert_allclose(ub, ua, rtol=0, atol=1e-13)
    assert not np.array_equal(ua, np.zeros_like(ua))


def test_revision_at_an_undeclared_step_is_deferred_or_an_error():
    f = Forecast.window([[1.0]], horizon=6, H=2, gamma=1.0, alpha=1.0)  # w_i revealed at i-1 and i
    tr = RevisionTracker(f)
    assert tr.portions(0, {0: [1.0], 1: [2.0], 3: [5.0]}) == {0: [1.0], 1: [2.0]}
    # w_3 was predicted at 0 but first declared at 2: handed on then, with its latest value
    assert tr.portions(1, {1: [2.5]}) == {1: [0.5], 2: [0.0]}
    assert tr.portions(2, {3: [4.0]}) == {2: [0.0], 3: [4.0]}
    assert tr.prediction(3).tolist() == [4.0] and tr.handed_on(3).tolist() == [4.0]
    strict = RevisionTracker(f, undeclared="error")
    with pytest.raises(ForecastError, match=r"predictions\[3\] at step 0: w_3 is revised at step 0, but the "
                                            r"forecast model declares no portion \(t=3, tau=0\)"):
        strict.portions(0, {3: [5.0]})
    # a republished, unchanged prediction is no revision, even where nothing is declared
    strict.reset()
    strict.portions(0, {0: [1.0], 1: [2.0]})
    strict.portions(1, {0: [9.0], 1: [2.0], 2: [0.0]})  # w_0 is in the past: ignored


def test_unmentioned_disturbances_keep_their_prediction():
    f = Forecast.window([[1.0]], horizon=4, H=3, gamma=1.0, alpha=1.0)
    tr = RevisionTracker(f)
    tr.portions(0, {0: [1.0], 1: [1.0], 2: [1.0]})
    out = tr.portions(1, None)
    assert set(out) == {1, 2, 3} and all(v.tolist() == [0.0] for v in out.values())
    out = tr.portions(2, {2: [3.0], 7: [1.0]})  # 7 >= T: ignored
    assert out[2].tolist() == [2.0]


def test_bad_input_is_named():
    f = Forecast.window(np.eye(2), horizon=3, H=2, gamma=0.5, alpha=1.0)
    tr = RevisionTracker(f)
    with pytest.raises(ForecastError, match="tau: expected step 0"):
        tr.portions(1, {})
    with pytest.raises(DimensionError, match=r"predictions\[1\] at step 0: expected shape \(2,\), found \(3,\)"):
        tr.portions(0, {1: [1.0, 2.0, 3.0]})
    with pytest.raises(ValidationError, match=r"predictions\[1\] at step 0: entry \(1,\) is the string"):
        tr.portions(0, {1: [1.0, "2"]})
    with pytest.raises(ValidationError, match="contains NaN"):
        tr.portions(0, {0: [np.nan, 0.0]})
    with pytest.raises(ForecastError, match="key '1' at step 0 is not an integer"):
        tr.portions(0, {"1": [0.0, 0.0]})
    with pytest.raises(ValidationError, match="undeclared: must be one of"):
        RevisionTracker(f, undeclared="drop")
    for t in range(3):
        tr.portions(t, {})
    with pytest.raises(ForecastError, match="the horizon T=3 is reached"):
        tr.portions(3, {})


def test_batched_loops():
    sol = msd_solution(FORECASTS["window-lookahead"]())
    rng = np.random.default_rng(3)
    batch = 4
    ctrl_a, ctrl_b = sol.controller(), sol.controller()
    ctrl_a.reset(batch)
    ctrl_b.reset(batch)
    tr = RevisionTracker(sol.forecast)
    tr.reset(batch)
    fc = sol.forecast
    portions = {(i, s): np.round(rng.normal(size=(batch, 2)) * 2**10) / 2**10
                for i, s in zip(fc.t.tolist(), fc.tau.tolist())}
    for t in range(T):
        preds = {i: sum((portions[(i, s)] for s in range(t + 1) if (i, s) in portions),
                        np.zeros((batch, 2))) for i in range(t, min(t + 5, T))}
        y = rng.normal(size=(batch, 1))
        ua = ctrl_a.step(y, {i: p for (i, s), p in portions.items() if s == t})
        ub = ctrl_b.step(y, tr.portions(t, preds))
        assert_array_equal(ua, ub)


def test_offline_helper_matches_the_tracker():
    f = FORECASTS["window-lookahead"]()
    rng = np.random.default_rng(8)
    portions = draw_portions(f, rng, dyadic=True)
    revisions = [published(f, portions, t, 5) for t in range(T)]
    out = portions_from_revisions(f, revisions)
    assert len(out) == T
    for t in range(T):
        want = direct(f, portions, t)
        assert set(out[t]) == set(want)
        for i in want:
            assert_array_equal(out[t][i], want[i])


def test_stationary_forecast_and_controller():
    system = LQGSystem.create(**MSD, horizon="infinite")
    forecast = Forecast.window(W, horizon="infinite", H=4, gamma=0.7, alpha=0.8)
    sol = solve(system, forecast)
    lags = forecast.lags.tolist()
    rng = np.random.default_rng(21)
    steps = 120
    # portion of w_i revealed at i - lag, dyadic so that every sum is exact
    portions = {(t + lag, t): np.round(rng.normal(size=2) * 2**12) / 2**12
                for t in range(steps) for lag in lags}
    a, b = sol.controller(), sol.controller()
    a.reset()
    b.reset()
    tr = RevisionTracker(forecast)
    for t in range(steps):
        preds = {i: sum((portions[(i, s)] for s in range(t + 1) if (i, s) in portions), np.zeros(2))
                 for i in range(t, t + max(lags) + 3)}
        y = rng.normal(size=1)
        ua = a.step(y, {i: p for (i, s), p in portions.items() if s == t})
        ub = b.step(y, tr.portions(t, preds))
        assert_array_equal(ua, ub)
    # an endless run keeps only what is still ahead
    assert min(tr._sent) >= steps - 1 and len(tr._predicted) <= max(lags) + 3
