"""Exact evaluation of linear policies (lqgf_opt.simulation.evaluation)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from lqgf_opt import Forecast, LQGSystem, Problem, ValidationError, load_problem, solve
from lqgf_opt.simulation.evaluation import evaluate_linear, evaluate_policies, exact_cost, forecast_value
from lqgf_opt.simulation.policies import LinearPolicy, default_policy_names, linear_policy

from conftest import random_case as random_problem

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"

# The exact evaluator and the closed form are two exact computations of the same number
# (covariance propagation of the joint state vs Riccati/Kalman traces); they may differ
# only by accumulated round-off, far below this.
REL = 1e-10


def example(name):
    return load_problem(EXAMPLES / name)


CASES = {
    "robot": lambda: example("robot.json"),
    "scalar_R1": lambda: example("scalar_R1.json"),
    "scalar_R100": lambda: example("scalar_R100.json"),
    "random_tv": lambda: random_problem(1),
    "random_ti": lambda: random_problem(2, time_varying=False),
    "V_zero": lambda: random_problem(3, V_zero=True),
    "tW_zero": lambda: random_problem(4, tW_zero=True),
    "rank_deficient": lambda: random_problem(5, rank_def=True, singular_Q=True),
    "preview": lambda: Problem(random_problem(6).system, Forecast.preview(np.eye(3), horizon=8, H=3)),
}


@pytest.fixture(scope="module", params=sorted(CASES))
def case(request):
    prob = CASES[request.param]()
    return prob, solve(prob)


def test_optimal_matches_closed_form(case):
    prob, sol = case
    assert_allclose(exact_cost(sol, "optimal").total, sol.cost.total, rtol=REL, atol=0)


def test_classical_and_filter_only_match_closed_form(case):
    prob, sol = case
    c = sol.cost
    assert_allclose(exact_cost(sol, "classical").total, c.classical, rtol=REL, atol=0)
    # filter-only = classical - value_filter: its estimation error is the forecast-aware
    # filter's, and with no feedforward the control part is the classical one
    assert_allclose(exact_cost(sol, "filter-only").total, c.classical - c.value_filter, rtol=REL, atol=0)


def test_truncated_and_earliest_match_their_closed_forms(case):
    prob, sol = case
    fc = prob.forecast
    hmax = int(np.max(fc.t - fc.tau)) + 1
    for h in range(1, hmax + 1):
        ref = solve(prob.system, fc.truncated(h)).cost.total
        assert_allclose(exact_cost(sol, f"truncated-{h}").total, ref, rtol=REL, atol=0)
    ref = solve(prob.system, fc.earliest()).cost.total
    e = exact_cost(sol, "earliest")
    assert e.anticipative == bool(np.any(fc.tau > 0))
    assert_allclose(e.total, ref, rtol=REL, atol=0)


def test_ordering_of_policies(case):
    prob, sol = case
    costs = {k: v.total for k, v in evaluate_policies(sol).items()}
    J = sol.cost.total
    slack = REL * J  # round-off of the two exact computations
    for name, c in costs.items():
        if name != "earliest":
            assert c >= J - slack, name
    assert costs["earliest"] <= J + slack
    assert costs["classical"] >= costs["filter-only"] - slack
    hs = sorted(int(k.split("-")[1]) for k in costs if k.startswith("truncated-"))
    assert costs["filter-only"] >= costs[f"truncated-{hs[0]}"] - slack
    for a, b in zip(hs, hs[1:]):
        assert costs[f"truncated-{a}"] >= costs[f"truncated-{b}"] - slack
    assert_allclose(costs[f"truncated-{hs[-1]}"], J, rtol=REL, atol=0)


def test_window_truncated_H_is_optimal_and_beyond():
    prob = example("robot.json")
    sol = solve(prob)
    assert default_policy_names(prob.forecast)[3:-1] == [f"truncated-{h}" for h in range(1, 6)]
    for h in (5, 6, 9):
        assert_allclose(exact_cost(sol, f"truncated-{h}").total, sol.cost.total, rtol=REL, atol=0)
    assert exact_cost(sol, "truncated-4").total > sol.cost.total * (1 + 1e-6)


def test_per_step_sums_to_total(case):
    prob, sol = case
    e = exact_cost(sol, "optimal")
    assert e.per_step.shape == (prob.system.T + 1,)
    assert np.all(e.per_step >= 0)
    assert_allclose(e.per_step.sum(), e.total, rtol=1e-14, atol=0)  # same numbers summed


def open_loop_cost(system, forecast):
    """Cost of u = 0 by the plain state covariance recursion (independent of the evaluator)."""
    S = np.array(system.X)
    W = forecast.total
    total = 0.0
    for t in range(system.T):
        total += np.trace(system.Q[t] @ S)
        S = system.A[t] @ S @ system.A[t].T + W[t]
    return total + np.trace(system.Q[system.T] @ S)


def test_user_linear_policy_zero_input():
    prob = random_problem(11)
    sysm = prob.system
    T, n, m, k = sysm.T, sysm.n, sysm.m, sysm.k
    zero = LinearPolicy.create(sysm, prob.forecast, L=np.zeros((T, n, k)), K=np.zeros((T, m, n)), name="zero")
    # two exact computations of the open-loop cost; only round-off separates them
    assert_allclose(evaluate_linear(zero).total, open_loop_cost(sysm, prob.forecast), rtol=REL, atol=0)
    assert exact_cost(prob, zero).policy == "zero"


def test_wrong_policy_is_detected():
    """The agreement with J* is not automatic: perturbed gains cost more, by a visible amount."""
    prob = random_problem(12)
    sol = solve(prob)
    lp = linear_policy("optimal", sol)
    J = sol.cost.total
    for scale in (0.9, 1.1):
        bad = LinearPolicy.create(prob.system, prob.forecast, L=lp.L, K=lp.K * scale,
                                  feedforward=zip(lp.ff_t.tolist(), lp.ff_i.tolist(), lp.ff_gain),
                                  name="bad-K")
        assert evaluate_linear(bad).total > J * (1 + 100 * REL)
    # a perturbed feedforward gain, and a perturbed filter gain
    g = np.array(lp.ff_gain)
    g[len(g) // 2] *= 1.2
    bad = LinearPolicy.create(prob.system, prob.forecast, L=lp.L, K=lp.K,
                              feedforward=zip(lp.ff_t.tolist(), lp.ff_i.tolist(), g))
    assert evaluate_linear(bad).total > J * (1 + 100 * REL)
    bad = LinearPolicy.create(prob.system, prob.forecast, L=lp.L * 0.8, K=lp.K,
                              feedforward=zip(lp.ff_t.tolist(), lp.ff_i.tolist(), lp.ff_gain))
    assert evaluate_linear(bad).total > J * (1 + 100 * REL)
    # the same policy rebuilt through create() reproduces J*
    same = LinearPolicy.create(prob.system, prob.forecast, L=lp.L, K=lp.K,
                               feedforward=zip(lp.ff_t.tolist(), lp.ff_i.tolist(), lp.ff_gain))
    assert_allclose(evaluate_linear(same).total, J, rtol=REL, atol=0)


def test_forecast_value_decomposition():
    for prob in (example("robot.json"), random_problem(13)):
        sol = solve(prob)
        v = forecast_value(sol)
        c = sol.cost
        scale = c.classical
        # exact costs against the closed-form decomposition (round-off only)
        assert_allclose(v.value, c.value, rtol=0, atol=REL * scale)
        assert_allclose(v.value_filter, c.value_filter, rtol=0, atol=REL * scale)
        assert_allclose(v.value_feedforward, c.value_control, rtol=0, atol=REL * scale)
        # the depth values telescope from filter-only to truncated-max = optimal
        assert_allclose(sum(v.value_by_depth.values()), v.value_feedforward, rtol=0, atol=REL * scale)
        assert all(d >= -REL * scale for d in v.value_by_depth.values())
        assert v.value_earlier >= -REL * scale
        assert set(v.to_json()) >= {"value", "value_filter", "value_feedforward", "value_by_depth"}


def test_no_forecast_all_policies_coincide():
    prob = random_problem(14)
    p0 = prob.with_forecast(prob.forecast.ignored())
    costs = evaluate_policies(p0)
    assert list(costs) == ["optimal", "classical", "filter-only", "earliest"]
    J = solve(p0).cost.total
    for c in costs.values():
        assert_allclose(c.total, J, rtol=REL, atol=0)


def test_default_policies_all_evaluate():
    """Every default policy of the robot evaluates (timings live in benchmarks/)."""
    costs = evaluate_policies(example("robot.json"))
    assert list(costs) == default_policy_names(example("robot.json").forecast)


def test_bad_arguments():
    prob = random_problem(15)
    with pytest.raises(ValidationError, match="unknown policy name 'nope'"):
        exact_cost(prob, "nope")
    with pytest.raises(ValidationError, match="source"):
        exact_cost("not a problem", "optimal")

    class Opaque:
        def reset(self, batch=None):
            pass

        def step(self, y, revealed=None):
            return np.zeros(2)

    with pytest.raises(ValidationError, match="only linear policies"):
        exact_cost(prob, Opaque())
    other = random_problem(16, n=2, m=1, k=1)
    lp = linear_policy("optimal", solve(other))
    with pytest.raises(ValidationError, match="built for"):
        exact_cost(prob, lp)
