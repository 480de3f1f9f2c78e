"""The stationary online controller: ring buffer, long simulation against per_step, problem files, CLI."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from numpy.testing import assert_allclose

from conftest import EXAMPLES
from lqgf_opt import load_problem, parse_problem, solve
from lqgf_opt.exceptions import DimensionError, ForecastError, ProblemFileError, ValidationError
from lqgf_opt.simulation.stationary import exact_per_step, simulate_stationary

ROBOT = EXAMPLES / "robot_stationary.json"


@pytest.fixture(scope="module")
def robot():
    return solve(load_problem(ROBOT))


def lqgf(*args):
    return subprocess.run([sys.executable, "-m", "lqgf_opt.cli", *args], capture_output=True, text=True,
                          timeout=120)


def test_online_controller_long_run_matches_per_step(robot):
    res = simulate_stationary(robot, steps=4000, replicas=32, batches=20, seed=12345)
    # the batch-means standard error is a few tenths of a percent here: the test has power
    assert res.stderr < 0.01 * robot.cost.per_step
    assert abs(res.z_score(robot.cost.per_step)) <= 4.0, res
    assert res.ci95[0] - 2 * res.stderr <= robot.cost.per_step <= res.ci95[1] + 2 * res.stderr
    # the same run cannot pass for the classical cost (a wrong answer is told apart)
    assert abs(res.z_score(robot.cost.classical)) > 10
    assert res.burn_in >= robot.forecast.max_lag + 1
    assert abs(res.batch_lag1) < 0.5                     # batches long enough to be nearly independent


def test_truncated_policy_simulation_matches_its_exact_cost(robot):
    res = simulate_stationary(robot, "truncated-2", steps=2000, replicas=32, batches=10, seed=4)
    exact = exact_per_step(robot, "truncated-2").per_step
    assert abs(res.z_score(exact)) <= 4.0
    assert abs(res.z_score(robot.cost.per_step)) > 4.0   # truncation costs more than the SE resolves


def test_simulation_is_seeded(robot):
    a = simulate_stationary(robot, steps=200, replicas=4, batches=4, seed=9)
    b = simulate_stationary(robot, steps=200, replicas=4, batches=4, seed=9)
    c = simulate_stationary(robot, steps=200, replicas=4, batches=4, seed=10)
    assert a.mean == b.mean and a.mean != c.mean


def test_step_and_step_leads_agree_and_run_indefinitely(robot):
    fc = robot.forecast
    n = robot.system.n
    one, two = robot.controller(), robot.controller()
    one.reset(3)
    two.reset(3)
    rng = np.random.default_rng(0)
    for t in range(250):                    # far past any buffer wrap-around
        y = rng.standard_normal((3, robot.system.k))
        r = rng.standard_normal((3, fc.K, n))
        u1 = one.step(y, {t + int(l): r[:, q] for q, l in enumerate(fc.lags)})
        u2 = two.step_leads(y, r)
        # one linear map, two bookkeeping orders: round-off only
        assert_allclose(u1, u2, rtol=1e-12, atol=1e-12)
    assert one.t == 250 and one.depth == fc.max_lag + 1
    assert_allclose(one.known_forecast(250 + fc.max_lag), two.known_forecast(250 + fc.max_lag), atol=1e-12)


def test_controller_refuses_bad_reveals(robot):
    ctrl = robot.controller()
    ctrl.reset()
    full = {int(l): np.zeros(4) for l in robot.forecast.lags}
    with pytest.raises(ForecastError, match="lag 10 is not a declared lag"):
        ctrl.step(np.zeros(4), {**full, 10: np.zeros(4)})
    missing = dict(full)
    missing.pop(3)
    with pytest.raises(ForecastError, match=r"w_3 \(lag 3\) was not handed in"):
        ctrl.step(np.zeros(4), missing)
    with pytest.raises(DimensionError):
        ctrl.step(np.zeros(3), full)
    with pytest.raises(ValidationError, match="a stationary solution runs one of"):
        robot.controller().__class__(robot, "earliest")


def test_feedforward_is_optimal_against_a_random_perturbation(robot):
    """Perturb one feedforward gain: the exact per-step cost goes up (the law is a minimiser)."""
    import dataclasses

    rng = np.random.default_rng(1)
    G = robot.ff_gain.copy()
    G[2] += 0.05 * rng.standard_normal(G[2].shape)
    worse = dataclasses.replace(robot, ff_gain=G)
    assert exact_per_step(worse).per_step > robot.cost.per_step * (1 + 1e-6)


# ---------------------------------------------------------------------- files
def _robot_dict():
    return json.loads(ROBOT.read_text())


def test_problem_file_round_trip_and_models():
    prob = load_problem(ROBOT)
    assert prob.stationary and prob.system.T is None
    again = parse_problem(prob.to_dict())
    assert_allclose(again.forecast.cov, prob.forecast.cov, rtol=0, atol=0)
    d = _robot_dict()
    d["forecast"] = {"model": "explicit", "unforecast": np.eye(4).tolist(),
                     "portions": [{"lag": 2, "cov": (0.5 * np.eye(4)).tolist()}]}
    ex = parse_problem(d)
    assert ex.forecast.lags.tolist() == [2]
    assert parse_problem(ex.to_dict()).forecast.lags.tolist() == [2]
    d["forecast"] = {"model": "none", "W": np.eye(4).tolist()}
    assert parse_problem(d).forecast.K == 0
    del d["system"]["X"]                       # optional for a stationary file
    assert_allclose(parse_problem(d).system.X, 0.0, atol=0)


@pytest.mark.parametrize("edit, match", [
    (lambda d: d["system"].__setitem__("A", [d["system"]["A"]] * 3), "system.A: a stationary"),
    (lambda d: d["system"].__setitem__("QT", d["system"]["Q"]), r"unknown key\(s\) \['QT'\]"),
    (lambda d: d["forecast"].__setitem__("H", 0), "forecast.H: must be at least 1"),
    (lambda d: d.__setitem__("horizon", "forever"), "horizon"),
    (lambda d: d["forecast"].update(model="explicit", unforecast=1, portions=[{"t": 1, "tau": 0, "cov": 1}]),
     "forecast"),
])
def test_problem_file_errors(edit, match):
    d = _robot_dict()
    for key in ("H", "gamma", "alpha", "convention", "W") if "explicit" in match else ():
        d["forecast"].pop(key, None)
    edit(d)
    with pytest.raises((ProblemFileError, ValidationError, DimensionError), match=match):
        parse_problem(d)


# ---------------------------------------------------------------------- CLI
def test_cli_solve_json_has_the_finite_keys_and_per_step(robot):
    out = lqgf("solve", str(ROBOT), "--json")
    assert out.returncode == 0, out.stderr
    obj = json.loads(out.stdout)
    finite = json.loads(lqgf("solve", str(EXAMPLES / "robot.json"), "--json").stdout)
    assert set(obj) == set(finite)
    assert set(obj["cost"]) == set(finite["cost"]) | {"per_step"}
    assert obj["horizon"] == "infinite"
    assert obj["cost"]["per_step"] == robot.cost.per_step       # JSON floats round-trip exactly
    assert np.array(obj["P"]).shape == (4, 4) and np.array(obj["L"]).shape == (4, 4)   # no time axis
    assert [e["lag"] for e in obj["N0"]] == list(range(10))
    text = lqgf("solve", str(ROBOT))
    assert text.returncode == 0 and "cost per step" in text.stdout


def test_cli_evaluate_and_simulate(robot):
    out = lqgf("evaluate", str(ROBOT), "--json")
    assert out.returncode == 0, out.stderr
    costs = json.loads(out.stdout)
    assert_allclose(costs["optimal"], robot.cost.per_step, rtol=1e-12)   # Lyapunov vs DARE: round-off
    assert_allclose(costs["classical"], robot.cost.classical, rtol=1e-12)
    assert costs["truncated-1"] > costs["truncated-5"] > costs["optimal"]
    out = lqgf("simulate", str(ROBOT), "--samples", "400", "--replicas", "8", "--batches", "8", "--json")
    assert out.returncode == 0, out.stderr
    sim = json.loads(out.stdout)
    assert sim["horizon"] == "infinite" and sim["burn_in"] > 0 and sim["batches"] == 8
    assert sim["steps"] == 400 and sim["replicas"] == 8
    assert abs(sim["z"]) < 5
    text = lqgf("simulate", str(ROBOT), "--samples", "200", "--replicas", "4", "--burn-in", "30")
    assert text.returncode == 0 and "burn-in of 30 steps" in text.stdout and "batch means" in text.stdout


def test_cli_stationary_errors_exit_2(tmp_path):
    d = _robot_dict()
    d["forecast"] = {"model": "preview", "W": d["forecast"]["W"], "H": 3}
    path = tmp_path / "unit.json"
    path.write_text(json.dumps(d))
    out = lqgf("solve", str(path))
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert "unit circle" in out.stderr and "tilde-W" in out.stderr
    out = lqgf("simulate", str(ROBOT), "--samples", "5", "--batches", "10")
    assert out.returncode == 2 and "cannot fill" in out.stderr
    out = lqgf("simulate", str(ROBOT), "--workers", "2")
    assert out.returncode == 2 and "--workers: not used by a stationary simulation" in out.stderr
    out = lqgf("evaluate", str(ROBOT), "--policy", "earliest")
    assert out.returncode == 2 and "a stationary solution runs one of" in out.stderr


def test_short_reprs(robot):
    assert repr(robot.system) == "StationarySystem(horizon='infinite', n=4, m=2, k=4)"
    assert "lags=[0, 1, 2, 3, 4, 5, 6, 7, 8, 9]" in repr(robot.forecast)
    assert repr(robot).startswith("StationarySolution(J* per step=37.0705")
