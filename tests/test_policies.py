"""Baseline and linear policies (lqgf_opt.simulation.policies), run step by step."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from lqgf_opt import (
    DimensionError,
    Forecast,
    ForecastError,
    LQGSystem,
    OnlineController,
    Policy,
    Problem,
    ValidationError,
    solve,
)
from lqgf_opt.simulation.policies import (
    EarliestController,
    LinearController,
    LinearPolicy,
    TruncatedController,
    default_policy_names,
    linear_policy,
    make_policy,
    max_lookahead,
    parse_policy_name,
    resolve_policy,
)


def random_problem(seed, *, n=3, m=2, k=2, T=7, max_lag=3, zero_portion=False):
    """Seeded random time-varying problem with portions at random lags."""
    rng = np.random.default_rng(seed)

    def psd(rank, size):
        G = rng.normal(size=(size, rank))
        return G @ G.T

    A = [rng.normal(size=(n, n)) * 0.5 for _ in range(T)]
    B = [rng.normal(size=(n, m)) for _ in range(T)]
    C = [rng.normal(size=(k, n)) for _ in range(T + 1)]
    Q = [psd(n, n) for _ in range(T)]
    R = [psd(m, m) + 0.3 * np.eye(m) for _ in range(T)]
    V = [psd(k, k) + 0.1 * np.eye(k) for _ in range(T + 1)]
    system = LQGSystem.create(A, B, C, Q, R, psd(n, n), V, horizon=T)
    portions = []
    for t in range(T):
        for tau in range(max(0, t - max_lag), t + 1):
            if rng.random() < 0.7 or tau == t:
                portions.append((t, tau, psd(1 + int(rng.integers(n)), n) * 0.5))
    if zero_portion:
        portions[len(portions) // 2] = (*portions[len(portions) // 2][:2], np.zeros((n, n)))
    fc = Forecast.explicit([psd(n, n) * 0.3 for _ in range(T)], portions, horizon=T)
    return Problem(system, fc)


def drive(policy, prob, schedule, seed=0, batch=4, value_seed=None):
    """Run a policy on random outputs y and portion values (handed in at ``schedule``); return u."""
    rng = np.random.default_rng(seed)
    sysm, fc = prob.system, prob.forecast
    vrng = rng if value_seed is None else np.random.default_rng(value_seed)
    values = vrng.normal(size=(fc.K, batch, sysm.n))
    values[~np.any(fc.cov != 0, axis=(1, 2))] = 0.0
    policy.reset(batch)
    us = []
    for t in range(sysm.T):
        rev = {}
        for j in np.nonzero(schedule == t)[0]:
            i = int(fc.t[j])
            rev[i] = rev.get(i, 0) + values[j]
        us.append(policy.step(rng.normal(size=(batch, sysm.k)), rev))
    return np.stack(us)


@pytest.fixture(scope="module")
def prob():
    return random_problem(1)


@pytest.fixture(scope="module")
def sol(prob):
    return solve(prob)


def test_names():
    assert parse_policy_name("optimal") == ("optimal", None)
    assert parse_policy_name("filter-only") == ("filter-only", None)
    assert parse_policy_name("truncated-12") == ("truncated", 12)
    for bad in ("Optimal", "truncated-", "truncated-x", "filter_only", "truncated-2.5"):
        with pytest.raises(ValidationError, match="unknown policy name"):
            parse_policy_name(bad)
    with pytest.raises(ValidationError, match="at least 1"):
        parse_policy_name("truncated-0")
    with pytest.raises(ValidationError, match="expected a policy name"):
        parse_policy_name(3)


def test_default_names_and_lookahead(prob):
    fc = Forecast.window(np.eye(2), horizon=6, H=3, gamma=0.5, alpha=1.0)
    assert max_lookahead(fc) == 3
    assert max_lookahead(Forecast.window(np.eye(2), horizon=6, H=3, gamma=0.5, alpha=1.0,
                                         convention="ratio")) == 4
    assert max_lookahead(Forecast.none(np.eye(2), horizon=6)) == 0
    names = default_policy_names(prob.forecast)
    assert names[:3] == ["optimal", "classical", "filter-only"] and names[-1] == "earliest"
    assert names[3:-1] == [f"truncated-{h}" for h in range(1, max_lookahead(prob.forecast) + 1)]


def test_runnable_kinds(sol):
    assert isinstance(make_policy("optimal", sol), OnlineController)
    assert isinstance(make_policy("classical", sol), LinearController)
    assert isinstance(make_policy("filter-only", sol), LinearController)
    assert isinstance(make_policy("truncated-2", sol), TruncatedController)
    assert isinstance(make_policy("earliest", sol), EarliestController)
    for name in default_policy_names(sol.forecast):
        assert isinstance(make_policy(name, sol), Policy)


def test_optimal_spec_reproduces_online_controller(prob, sol):
    """The LinearPolicy of 'optimal', run by LinearController, is the OnlineController's law."""
    lp = linear_policy("optimal", sol)
    tau = np.asarray(prob.forecast.tau)
    u_lin = drive(lp.controller(), prob, tau)
    u_onl = drive(OnlineController(sol), prob, tau)
    # same equations, evaluated in the same order: equal to round-off
    assert_allclose(u_lin, u_onl, rtol=0, atol=1e-13 * np.abs(u_onl).max())


@pytest.mark.parametrize("h", [1, 2, 3, 4])
def test_truncated_wrapper_equals_delayed_schedule(prob, sol, h):
    """Withholding portions (TruncatedController) == handing them in late (LinearPolicy schedule)."""
    fc = prob.forecast
    lp = linear_policy(f"truncated-{h}", sol)
    assert np.array_equal(lp.schedule, np.maximum(fc.tau, fc.t - h + 1))
    assert not lp.anticipative
    u_wrap = drive(TruncatedController(sol, h), prob, np.asarray(fc.tau))
    u_lin = drive(lp.controller(), prob, lp.schedule)
    # two implementations of the same law; they sum the held portions in another order
    assert_allclose(u_wrap, u_lin, rtol=0, atol=1e-12 * np.abs(u_lin).max())
    if h >= max_lookahead(fc):
        u_opt = drive(OnlineController(sol), prob, np.asarray(fc.tau))
        assert_allclose(u_wrap, u_opt, rtol=0, atol=1e-12 * np.abs(u_opt).max())  # same law


def test_truncated_uses_less_than_optimal(prob, sol):
    fc = prob.forecast
    u1 = drive(TruncatedController(sol, 1), prob, np.asarray(fc.tau))
    uo = drive(OnlineController(sol), prob, np.asarray(fc.tau))
    assert np.abs(u1 - uo).max() > 1e-3 * np.abs(uo).max()


def test_earliest_is_clairvoyant(prob, sol):
    ctrl = make_policy("earliest", sol)
    sched = ctrl.reveal_schedule(prob.forecast)
    assert np.array_equal(sched, np.zeros(prob.forecast.K))
    lp = linear_policy("earliest", sol)
    assert lp.anticipative
    u_e = drive(ctrl, prob, sched)
    u_l = drive(lp.controller(), prob, lp.schedule)
    assert_allclose(u_e, u_l, rtol=0, atol=1e-12 * np.abs(u_l).max())  # same law, round-off
    with pytest.raises(ForecastError):
        drive(make_policy("earliest", sol), prob, np.asarray(prob.forecast.tau))


def test_what_each_policy_does_with_the_forecast(prob, sol):
    """classical ignores the portions; filter-only uses them one step later (predictor only);
    optimal feeds them forward at once."""
    tau = np.asarray(prob.forecast.tau)
    runs = {name: [drive(make_policy(name, sol), prob, tau, seed=3, value_seed=v) for v in (1, 2)]
            for name in ("classical", "filter-only", "optimal")}
    a, b = runs["classical"]
    assert np.array_equal(a, b)
    a, b = runs["filter-only"]
    assert np.array_equal(a[0], b[0]) and not np.allclose(a[1:], b[1:])
    a, b = runs["optimal"]
    assert not np.allclose(a[0], b[0])
    assert linear_policy("classical", sol).predict is False
    assert linear_policy("filter-only", sol).ff_t.size == 0
    assert_allclose(linear_policy("classical", sol).L, sol.L_classical[:-1], rtol=0, atol=0)  # copied


def test_zero_covariance_portions_may_be_omitted():
    prob = random_problem(2, zero_portion=True)
    sol = solve(prob)
    fc = prob.forecast
    zero = ~np.any(fc.cov != 0, axis=(1, 2))
    assert zero.any()
    for name in ("truncated-2", "filter-only"):
        ctrl = make_policy(name, sol)
        sched = np.asarray(fc.tau)
        sched_drop = np.where(zero, -1, sched)  # never handed in
        a = drive(ctrl, prob, sched)
        b = drive(make_policy(name, sol), prob, sched_drop)
        assert_allclose(a, b, rtol=0, atol=0)  # a zero portion adds exactly zero


def test_linear_policy_create_validation(prob, sol):
    sysm, fc = prob.system, prob.forecast
    T, n, m, k = sysm.T, sysm.n, sysm.m, sysm.k
    L, K = sol.L, sol.K
    ok = LinearPolicy.create(sysm, fc, L=L, K=K, feedforward=[(0, 1, np.ones((m, n)))], name="x")
    assert ok.L.shape == (T, n, k) and not ok.L.flags.writeable
    with pytest.raises(DimensionError, match=r"policy.L: expected shape \(7, 3, 2\)"):
        LinearPolicy.create(sysm, fc, L=L[:, :, :1], K=K)
    with pytest.raises(DimensionError, match="policy.K"):
        LinearPolicy.create(sysm, fc, L=L, K=K[:-1])
    bad = np.array(K)
    bad[4, 0, 0] = np.nan
    with pytest.raises(ValidationError, match=r"policy.K\[4\]: contains NaN"):
        LinearPolicy.create(sysm, fc, L=L, K=bad)
    with pytest.raises(ValidationError, match=r"feedforward\[0\]: pair \(t=3, i=2\) needs t <= i"):
        LinearPolicy.create(sysm, fc, L=L, K=K, feedforward=[(3, 2, np.ones((m, n)))])
    with pytest.raises(ValidationError, match=r"feedforward\[0\]: pair \(t=0, i=7\)"):
        LinearPolicy.create(sysm, fc, L=L, K=K, feedforward=[(0, T, np.ones((m, n)))])
    with pytest.raises(DimensionError, match=r"feedforward\[1\].G"):
        LinearPolicy.create(sysm, fc, L=L, K=K, feedforward=[(0, 1, np.ones((m, n))), (0, 2, np.ones((n, m)))])
    with pytest.raises(ValidationError, match="given twice"):
        LinearPolicy.create(sysm, fc, L=L, K=K, feedforward=[(0, 1, np.ones((m, n)))] * 2)
    with pytest.raises(ValidationError, match="expected a triple"):
        LinearPolicy.create(sysm, fc, L=L, K=K, feedforward=[(0, 1)])
    with pytest.raises(DimensionError, match="one step per portion"):
        LinearPolicy.create(sysm, fc, L=L, K=K, schedule=[0, 1])
    late = np.asarray(fc.t).copy()
    late[3] += 1
    with pytest.raises(ValidationError, match=r"policy.schedule\[3\]: .* needs 0 <= step <= t="):
        LinearPolicy.create(sysm, fc, L=L, K=K, schedule=late)
    with pytest.raises(ValidationError, match="must be integers"):
        LinearPolicy.create(sysm, fc, L=L, K=K, schedule=np.asarray(fc.t) + 0.5)


def test_step_validation(prob, sol):
    sysm = prob.system
    for name in ("classical", "truncated-2", "earliest"):
        ctrl = make_policy(name, sol)
        ctrl.reset(3)
        with pytest.raises(DimensionError, match=r"y\[0\]: expected shape \(3, 2\)"):
            ctrl.step(np.zeros((3, sysm.k + 1)), {})
    ctrl = make_policy("truncated-2", sol)
    ctrl.reset()
    with pytest.raises(ForecastError, match=r"revealed\[5\] at step 0: no portion of w_5"):
        ctrl.step(np.zeros(sysm.k), {5: np.zeros(sysm.n)})
    ctrl = make_policy("classical", sol)
    ctrl.reset(2)
    with pytest.raises(ValidationError, match="batch"):
        ctrl.reset(0)
    ctrl.reset(2)
    for t in range(sysm.T):
        ctrl.step(np.zeros((2, sysm.k)), {})
    with pytest.raises(DimensionError, match="horizon T=7 is reached"):
        ctrl.step(np.zeros((2, sysm.k)), {})


def test_resolve_policy(sol):
    name, run, lin = resolve_policy("truncated-2", sol)
    assert name == "truncated-2" and isinstance(run, TruncatedController) and lin is not None
    name, run, lin = resolve_policy("optimal", sol, runnable=False)
    assert run is None and lin.name == "optimal"
    lp = linear_policy("classical", sol)
    assert resolve_policy(lp, None)[2] is lp
    ctrl = lp.controller()
    assert resolve_policy(ctrl, None)[2] is lp
    name, run, lin = resolve_policy(OnlineController(sol), None)
    assert name == "OnlineController" and lin is None
    with pytest.raises(ValidationError, match="reset\\(batch\\) and step"):
        resolve_policy(42, sol)
    with pytest.raises(ValidationError, match="needs the problem's solution"):
        resolve_policy("optimal", None)
