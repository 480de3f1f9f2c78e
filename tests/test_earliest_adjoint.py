"""The earliest bound in adjoint form: O(T) evaluation and control, checked against the dense routes."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from lqgf_opt import Forecast, Problem, load_problem, solve
from lqgf_opt.simulation.evaluation import evaluate_adjoint, evaluate_linear, evaluate_policies, exact_cost
from lqgf_opt.simulation.policies import REGISTRY, AdjointFeedforward, EarliestController, linear_policy

from conftest import random_case as random_problem

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"

# Two exact computations of one number (adjoint covariance propagation vs the dense
# joint-state propagation, or vs the closed form's traces): round-off only.
REL = 1e-10

CASES = {
    "robot": lambda: load_problem(EXAMPLES / "robot.json"),
    "time_varying": lambda: load_problem(EXAMPLES / "time_varying.json"),
    "random_tv": lambda: random_problem(11),
    "random_ti": lambda: random_problem(12, time_varying=False),
    "V_zero": lambda: random_problem(13, V_zero=True),
    "tW_zero": lambda: random_problem(14, tW_zero=True),
    "rank_deficient": lambda: random_problem(15, rank_def=True, singular_Q=True),
    "long_lags": lambda: random_problem(16, T=12, max_lag=11),
    "no_forecast": lambda: Problem(random_problem(17).system, Forecast.none(np.eye(3), horizon=8)),
}


@pytest.fixture(scope="module", params=sorted(CASES))
def case(request):
    prob = CASES[request.param]()
    return prob, solve(prob)


def compact(sol):
    return REGISTRY["earliest"].compact("earliest", sol, None)


def test_adjoint_cost_equals_dense_evaluation_and_closed_form(case):
    prob, sol = case
    ref = solve(prob.system, prob.forecast.earliest()).cost.total
    fast = exact_cost(sol, "earliest")
    dense = evaluate_linear(linear_policy("earliest", sol))
    assert_allclose(fast.total, ref, rtol=REL, atol=0)
    assert_allclose(dense.total, ref, rtol=REL, atol=0)
    assert_allclose(fast.per_step, dense.per_step, rtol=REL, atol=REL * abs(ref))
    assert fast.anticipative == dense.anticipative == bool(np.any(prob.forecast.tau > 0))


def test_materialised_gains_are_the_earliest_solutions(case):
    prob, sol = case
    ref = solve(prob.system, prob.forecast.earliest())
    lp = linear_policy("earliest", sol)
    # the filter and LQR gains do not depend on when the forecast is revealed
    assert np.array_equal(lp.K, ref.K) and np.array_equal(lp.L, ref.L[: prob.system.T])
    pairs = {(t, i): g for t, i, g in zip(lp.ff_t.tolist(), lp.ff_i.tolist(), lp.ff_gain)}
    assert len(pairs) == lp.ff_t.size
    scale = max(1.0, float(np.abs(ref.ff_gain).max(initial=0.0)))
    for t, i, g in zip(ref.ff_t.tolist(), ref.ff_i.tolist(), ref.ff_gain):
        # same products of P, Acl and F in another association: round-off
        assert_allclose(pairs[(t, i)], g, rtol=0, atol=1e-12 * scale)
    # every pair the adjoint form adds has d_i = 0 in the earliest problem
    extra = set(pairs) - set(zip(ref.ff_t.tolist(), ref.ff_i.tolist()))
    declared = set(ref.forecast.t.tolist())
    assert all(i not in declared for _, i in extra)


def test_a_wrong_feedforward_is_seen(case):
    """The adjoint evaluator must be able to disagree: a perturbed F costs more than J*."""
    prob, sol = case
    if not np.any(prob.forecast.cov):
        pytest.skip("no forecast: the feedforward acts on zeros")
    pol = compact(sol)
    bad_ff = dataclasses.replace(pol.feedforward, F=pol.feedforward.F * 1.2)
    bad = dataclasses.replace(pol, feedforward=bad_ff)
    ref = solve(prob.system, prob.forecast.earliest()).cost.total
    worse = evaluate_adjoint(bad).total
    assert worse > ref * (1 + 1e-8)
    # and the dense route agrees on the wrong policy's cost too
    t, i, g = bad_ff.gains(np.asarray(prob.forecast.t))
    lp = linear_policy("earliest", sol)
    dense = evaluate_linear(dataclasses.replace(lp, ff_t=t, ff_i=i, ff_gain=g))
    assert_allclose(worse, dense.total, rtol=REL, atol=0)


def test_controller_runs_the_same_law_as_the_explicit_gains(case):
    prob, sol = case
    sysm, fc = prob.system, prob.forecast
    rng = np.random.default_rng(5)
    batch = 3
    d = {i: rng.normal(size=(batch, sysm.n)) for i in sorted(set(fc.t.tolist()))}
    ys = rng.normal(size=(sysm.T, batch, sysm.k))
    runs = []
    for ctrl in (EarliestController(sol), linear_policy("earliest", sol).controller()):
        ctrl.reset(batch)
        runs.append(np.stack([ctrl.step(ys[t], d if t == 0 else {}) for t in range(sysm.T)]))
    # the same law, feedforward summed in another order
    assert_allclose(runs[0], runs[1], rtol=0, atol=1e-11 * max(1.0, np.abs(runs[1]).max()))


def test_adjoint_recursion_sums_the_gains():
    sol = solve(random_problem(21, T=6, max_lag=5))
    ff = AdjointFeedforward.of_solution(sol)
    rng = np.random.default_rng(0)
    d = rng.normal(size=(6, 3))
    r = ff.adjoint(d)
    t, i, g = ff.gains(np.arange(6))
    want = np.zeros((6, 2))
    np.add.at(want, t, np.einsum("qmn,qn->qm", g, d[i]))
    # F_t r_t = sum_i G_{t,i} d_i; two summation orders of the same products
    assert_allclose(np.einsum("tmn,tn->tm", ff.F, r), want, rtol=0, atol=1e-12 * np.abs(want).max())


def test_long_horizon_earliest_is_linear_in_T():
    """T = 600 would need 180,000 explicit gains; the adjoint form needs none (kept small for CI)."""
    prob = load_problem(EXAMPLES / "robot.json")
    d = prob.to_dict()
    d["horizon"] = 600
    from lqgf_opt import parse_problem

    long = parse_problem(d)
    sol = solve(long)
    costs = evaluate_policies(sol, ["optimal", "earliest"], progress=False)
    assert costs["earliest"].total < costs["optimal"].total
    assert costs["earliest"].anticipative


def test_progress_bar_when_asked(capsys):
    sol = solve(load_problem(EXAMPLES / "robot.json"))
    evaluate_policies(sol, ["optimal", "earliest"], progress=True)
    assert "evaluate" in capsys.readouterr().err
    evaluate_policies(sol, ["optimal", "earliest"], progress=False)
    assert capsys.readouterr().err == ""


def test_explicit_earliest_gains_are_refused_beyond_the_memory_limit(monkeypatch, capsys):
    from lqgf_opt import ProblemTooLargeError
    from lqgf_opt.cli import main
    from lqgf_opt.simulation.policies import registry

    prob = load_problem(EXAMPLES / "robot.json")
    sol = solve(prob)
    T, m, n = prob.system.T, prob.system.m, prob.system.n
    # a limit between the sizes of T=30 and T=31 makes the robot (T=50) too large
    monkeypatch.setattr(registry, "EXPLICIT_GAINS_BYTES", registry.explicit_gains_bytes(30, m, n) + 1)
    with pytest.raises(ProblemTooLargeError, match=r"largest horizon that fits is T=30\b") as exc:
        linear_policy("earliest", sol)
    assert exc.value.largest_T == 30
    # the exact cost needs no explicit gains, so it still works
    assert exact_cost(sol, "earliest").total > 0
    assert main(["simulate", str(EXAMPLES / "robot.json"), "--policy", "earliest", "--samples", "10"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("lqgf: error: policy 'earliest'") and "Traceback" not in err
    monkeypatch.setattr(registry, "EXPLICIT_GAINS_BYTES", registry.explicit_gains_bytes(T, m, n))
    assert linear_policy("earliest", sol).ff_t.size == T * (T + 1) // 2
