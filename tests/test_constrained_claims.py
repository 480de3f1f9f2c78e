"""The constraint experiments' claims: PASS on the real numbers, FAIL on wrong ones; the saturated law."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from lqgf_opt.exceptions import DimensionError, ValidationError
from lqgf_opt.paper import constrained_claims as cc
from lqgf_opt.paper.constrained_experiments import point_job, run_experiments
from lqgf_opt.paper.constrained_setup import ConstrainedSettings, robot_problem

# a tiny grid: every claim has the points it needs, in a few seconds
TINY = ConstrainedSettings.make(quick=True, T=8, eps_grid=(1e-2, 0.1), eps_focus=0.1, lead_H=3,
                                energy_fractions=(0.7, 0.9, 0.97, 1.05, 1.3), mc_samples=4000,
                                baseline_samples=4000)


@pytest.fixture(scope="module")
def res():
    return run_experiments(TINY, workers=1)


def _by_id(results):
    return {r.id: r for r in results}


def _run(res, claim_id):
    claim = next(c for c in cc.CONSTRAINED_CLAIMS if c.id == claim_id)
    return cc.run_constrained_claims(res, TINY, [claim])[0]


def test_every_claim_passes_on_the_real_numbers(res):
    out = cc.run_constrained_claims(res, TINY)
    assert {r.id for r in out} == {c.id for c in cc.CONSTRAINED_CLAIMS}
    assert all(r.id.startswith("constrained-") and r.source.startswith("beyond the paper") for r in out)
    assert all(r.passed for r in out), [(r.id, r.error or r.measured) for r in out if not r.passed]
    found = cc.findings(res, TINY)
    assert [f["error"] for f in found] == ["", ""]
    assert "Measured" in found[0]["text"]


def _chance(res, gamma, eps):
    return res["points"][cc.chance_key(gamma, eps)]


def test_calibration_exact_fails_on_a_probability_above_its_risk(res):
    bad = copy.deepcopy(res)
    _chance(bad, TINY.gamma, 0.1)["sides"][0]["probability"][3] = 0.1 + 1e-5
    assert not _run(bad, "constrained-calibration-exact").passed


def test_calibration_montecarlo_fails_on_a_wrong_count(res):
    bad = copy.deepcopy(res)
    p = _chance(bad, TINY.gamma, 1e-2)
    side = p["sides"][0]
    t = int(np.argmax(side["probability"]))
    p["mc"]["counts"][0][t] = int(3 * side["probability"][t] * p["mc"]["samples"]) + 20
    r = _run(bad, "constrained-calibration-montecarlo")
    assert not r.passed and r.measured["misses (Bonferroni)"] >= 1


def test_calibration_montecarlo_fails_on_a_wrong_exact_value(res):
    bad = copy.deepcopy(res)
    p = _chance(bad, TINY.gamma, 0.1)
    P = np.array([s["probability"] for s in p["sides"]])
    i, t = np.unravel_index(np.argmax(P), P.shape)
    assert P[i, t] == pytest.approx(0.1, rel=1e-6)   # a binding step
    p["sides"][i]["probability"][t] = 0.07   # 6 standard errors off at 4000 samples
    assert not _run(bad, "constrained-calibration-montecarlo").passed


def test_settings_are_checked():
    with pytest.raises(ValidationError, match="eps_focus"):
        ConstrainedSettings.make(quick=True, eps_focus=0.2)
    with pytest.raises(ValidationError, match="lead_H"):
        ConstrainedSettings.make(quick=True, lead_H=40)


def test_bonferroni_widens_the_interval():
    assert cc.bonferroni_z(1, 0.05) == pytest.approx(1.959963984540054, rel=1e-12)  # exact quantile
    assert cc.bonferroni_z(100, 0.05) > 3.4


def test_price_nonnegative_fails_below_jstar(res):
    bad = copy.deepcopy(res)
    p = _chance(bad, 0.9, 0.1)
    p["J_c"] = p["J_star"] * (1 - 1e-6)
    assert not _run(bad, "constrained-price-nonnegative").passed


def test_price_monotone_fails_when_more_risk_costs_more(res):
    bad = copy.deepcopy(res)
    lo, hi = _chance(bad, 0.0, 1e-2), _chance(bad, 0.0, 0.1)
    hi["J_c"] = lo["J_c"] * (1 + 1e-4)
    assert not _run(bad, "constrained-price-monotone").passed


def test_gamma_order_fails_when_the_forecast_does_not_help(res):
    bad = copy.deepcopy(res)
    _chance(bad, 0.9, 1e-2)["J_c"] = _chance(bad, 0.5, 1e-2)["J_c"]
    assert not _run(bad, "constrained-price-gamma-order").passed


def test_lead_fails_when_a_later_forecast_is_better(res):
    bad = copy.deepcopy(res)
    bad["points"]["lead h=3"]["J_c"] = bad["points"]["lead h=2"]["J_c"] * (1 + 1e-4)
    assert not _run(bad, "constrained-lead-monotone").passed
    bad = copy.deepcopy(res)
    bad["points"]["lead h=2"]["J_star"] = bad["points"]["lead h=1"]["J_star"] * (1 + 1e-6)
    assert not _run(bad, "constrained-lead-monotone").passed


def test_energy_slack_fails_on_a_cost_above_jstar(res):
    bad = copy.deepcopy(res)
    p = bad["points"]["energy c=1.3 E0"]
    p["J_c"] = p["J_star"] * (1 + 1e-7)
    assert not _run(bad, "constrained-energy-slack").passed


def test_energy_kink_fails_when_misplaced(res):
    bad = copy.deepcopy(res)
    bad["energy_E0"] *= 0.8    # E0 no longer between the last binding and the first slack budget
    assert not _run(bad, "constrained-energy-kink").passed
    bad = copy.deepcopy(res)
    p = bad["points"]["energy c=0.97 E0"]
    p["energy"] = 0.99 * p["budget"]   # a budget below E0 that does not bind
    assert not _run(bad, "constrained-energy-kink").passed


def test_energy_frontier_fails_when_not_convex(res):
    bad = copy.deepcopy(res)
    a, b, c = (bad["points"][f"energy c={f:g} E0"] for f in (0.7, 0.9, 0.97))
    b["J_c"] = 0.5 * (a["J_c"] + c["J_c"]) + 0.2 * (a["J_c"] - c["J_c"])  # above the chord
    assert not _run(bad, "constrained-energy-frontier").passed


def test_baselines_fail_on_wrong_numbers(res):
    bad = copy.deepcopy(res)
    bad["points"]["saturated"]["mc"]["counts"][0][2] = 1   # a clipped input left its box
    assert not _run(bad, "constrained-baselines").passed
    bad = copy.deepcopy(res)
    bad["points"]["saturated"]["mc"]["cost_mean"] = bad["points"]["unconstrained"]["cost"] * 0.8
    assert not _run(bad, "constrained-baselines").passed   # below J*, impossible for a causal law
    bad = copy.deepcopy(res)
    for s in bad["points"]["unconstrained"]["sides"]:
        s["probability"] = [0.0 for _ in s["probability"]]
    assert not _run(bad, "constrained-baselines").passed   # constraints that do not bite


def test_a_failed_point_is_a_fail_with_its_error(res):
    bad = copy.deepcopy(res)
    bad["points"]["lead h=2"] = {"error": "SolverError: deliberately broken"}
    r = _run(bad, "constrained-lead-monotone")
    assert not r.passed and "deliberately broken" in r.error


def test_a_failing_point_returns_its_error_instead_of_raising():
    out = point_job("chance", TINY, {"eps": 0.5, "gamma": 0.5, "truncate": None})
    assert "error" not in out and out["J_c"] >= out["J_star"]  # risk 0.5: the mean constraint
    out = point_job("nonsense", TINY, {})
    assert "unknown experiment point kind" in out["error"] and "Traceback" in out["traceback"]


@pytest.mark.slow
def test_workers_do_not_change_the_numbers(res):
    two = run_experiments(TINY, workers=2)
    strip = lambda r: {k: {kk: vv for kk, vv in v.items() if kk not in ("wall_s", "cpu_s", "solver")}
                       for k, v in r["points"].items()}
    assert strip(two) == strip(res)


# ---------------------------------------------------------------------------- the saturated law
def _sat_setup():
    from lqgf_opt.closed_form.solver import solve

    prob = robot_problem(TINY)
    return prob, solve(prob)


def test_saturated_law_clips_and_tells_its_predictor():
    from lqgf_opt.simulation.policies.saturated import SaturatedController

    prob, sol = _sat_setup()
    opt, sat = sol.controller(), SaturatedController(sol, -1.0, [1.0, 2.0])
    opt.reset(3)
    sat.reset(3)
    rng = np.random.default_rng(5)
    y = rng.standard_normal((3, prob.system.k)) * 5
    rev = {int(prob.forecast.t[j]): rng.standard_normal((3, prob.system.n))
           for j in prob.forecast.revealed_at(0)}
    u, us = opt.step(y, rev), sat.step(y, rev)
    np.testing.assert_array_equal(us, np.clip(u, [-1.0, -1.0], [1.0, 2.0]))  # clipping is exact
    # predictor: the optimal one minus B (u - clip(u)); a few ulps of A x + B u summation
    np.testing.assert_allclose(sat.x_pred, opt.x_pred + (us - u) @ prob.system.B[0].T, rtol=0, atol=1e-12)


def test_saturated_law_with_a_wide_box_is_the_optimal_law():
    from lqgf_opt.simulation.constraint_mc import simulate_constraints
    from lqgf_opt.simulation.policies.saturated import SaturatedController

    prob, sol = _sat_setup()
    a = simulate_constraints(sol.controller(), prob, 500, seed=3)
    b = simulate_constraints(SaturatedController(sol, -1e9, 1e9), prob, 500, seed=3)
    assert a.cost_mean == b.cost_mean  # same noise, no clip active: the same loop


def test_saturated_law_rejects_bad_boxes():
    from lqgf_opt.simulation.policies.saturated import SaturatedController

    _, sol = _sat_setup()
    with pytest.raises(DimensionError, match="lower"):
        SaturatedController(sol, [0.0, 0.0, 0.0], 1.0)
    with pytest.raises(ValidationError, match=r"upper\[1\]"):
        SaturatedController(sol, -1.0, [1.0, float("nan")])
    with pytest.raises(ValidationError, match=r"lower\[0\]"):
        SaturatedController(sol, [2.0, 0.0], 1.0)
