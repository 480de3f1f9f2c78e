"""Cross-check of the closed form against the stacked program (lqgf_opt.verify.crosscheck)."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
from numpy.testing import assert_allclose

from conftest import EXAMPLES, random_problem, random_psd
from lqgf_opt import Forecast, LQGSystem, Problem, SolverError, ValidationError, load_problem, solve
from lqgf_opt.stacked import build_structure
from lqgf_opt.verify import closed_loop_responses, verify
from lqgf_opt.verify import crosscheck


def _assert_passed(rep):
    assert rep.passed and rep.exit_status == 0, "\n" + rep.table()
    labels = {p.label for p in rep.programs}
    return labels


@pytest.mark.parametrize("name", ["scalar_R1", "scalar_R100"])
def test_scalar_examples_all_backends(name):
    rep = verify(load_problem(EXAMPLES / f"{name}.json"), "all")
    assert _assert_passed(rep) == {"cvxpy/clarabel", "casadi/clarabel", "casadi/piqp"}
    names = [c.name for c in rep.checks]
    for prefix in ("cost: ", "law: ", "N0: ", "P: ", "ordering: ", "routes: ", "qp data: ", "closed form: "):
        assert any(n.startswith(prefix) for n in names), prefix
    assert rep.problem == name


def test_robot_full_size_cvxpy():
    prob = load_problem(EXAMPLES / "robot.json")
    assert (prob.system.T, prob.forecast.params["H"]) == (50, 5)
    rep = verify(prob, "cvxpy")
    _assert_passed(rep)
    rec = rep.programs[0]
    assert rec.size["unknowns"] > 100_000 and rec.residuals["primal"] < 1e-12


@pytest.mark.slow
def test_robot_full_size_all_backends():
    rep = verify(load_problem(EXAMPLES / "robot.json"), "all")
    assert len(_assert_passed(rep)) == 3


@pytest.mark.parametrize("seed, kw", [
    (1, dict(T=6, time_varying=False)),
    (2, dict(T=6, time_varying=True)),
    (3, dict(T=5, n=2, m=1, k=1, time_varying=True, max_lag=4)),
    (4, dict(T=7, n=4, m=2, k=3, time_varying=True, max_lag=2, density=1.0)),
])
def test_random_systems(seed, kw):
    _assert_passed(verify(random_problem(seed, **kw), "all"))


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(10, 22))
def test_random_systems_sweep(seed):
    rng = np.random.default_rng(seed)
    kw = dict(T=int(rng.integers(3, 11)), n=int(rng.integers(1, 5)), m=int(rng.integers(1, 3)),
              k=int(rng.integers(1, 4)), time_varying=bool(seed % 2), max_lag=int(rng.integers(0, 5)))
    _assert_passed(verify(random_problem(seed, **kw), "all"))


@pytest.mark.parametrize("case, kw", [
    ("V = 0", dict(T=6, k=3, V_zero=True, time_varying=True)),
    ("tilde-W = 0", dict(T=6, unforecast_rank=0, time_varying=True)),
    ("rank-deficient portions", dict(T=6, portion_rank=1, unforecast_rank=1, time_varying=True)),
    ("singular Q", dict(T=6, Q_rank=1, time_varying=True)),
    ("all at once", dict(T=6, k=3, V_zero=True, unforecast_rank=0, portion_rank=1, Q_rank=1,
                         time_varying=True)),
])
def test_singular_cases(case, kw):
    _assert_passed(verify(random_problem(31, **kw), "all"))


@pytest.mark.parametrize("qs, rs", [(1e6, 1e-2), (1e-3, 1e3)])
def test_badly_scaled_weights(qs, rs):
    # weight ratios Q/R of 1e8 and 1e-6, with X and V far from 1
    prob = random_problem(7, T=8, time_varying=True)
    s = prob.system
    scaled = LQGSystem.create(s.A, s.B, s.C, qs * s.Q[:-1], rs * s.R, 1e-3 * s.X, 1e2 * s.V,
                              horizon=s.T, QT=qs * s.QT)
    rep = verify(Problem(scaled, prob.forecast, "scaled"), "all")
    # PIQP may stop at its iteration limit on the classical program of the 1e8-ratio
    # case: an honest solver failure (exit 3), never a FAIL of the closed form
    assert rep.verdict in ("verified", "solver"), "\n" + rep.table()
    assert all(c.name.startswith("status: ") or c.value is None for c in rep.failures), "\n" + rep.table()
    assert "cvxpy/clarabel" in rep.attribution.consensus


def test_singular_X_zero_portion_and_perfect_preview():
    # X = 0, a zero-covariance portion, Q singular, and a perfect preview
    rng = np.random.default_rng(5)
    n, T = 3, 5
    sysm = LQGSystem.create(rng.standard_normal((n, n)) * 0.7, rng.standard_normal((n, 1)),
                            rng.standard_normal((2, n)), np.diag([1.0, 0.0, 0.0]), 0.5,
                            np.zeros((n, n)), random_psd(rng, 2), horizon=T)
    portions = [(t, max(0, t - 1), random_psd(rng, n, 2)) for t in range(T)] + [(2, 2, np.zeros((n, n)))]
    fc = Forecast.explicit(random_psd(rng, n, 1), portions, horizon=T)
    _assert_passed(verify(Problem(sysm, fc, "singular"), "all"))
    prev = Forecast.preview(random_psd(rng, n), horizon=T, H=2)
    _assert_passed(verify(Problem(sysm, prev, "preview"), ("cvxpy",)))
    # no forecast at all: classical LQG, the N0 and ordering checks are vacuous
    rep = verify(Problem(sysm, Forecast.none(random_psd(rng, n), horizon=T), "classical"), ("cvxpy",))
    _assert_passed(rep)
    assert any(c.detail == "no portions declared" for c in rep.checks)


# ---------------------------------------------------------------- the check can fail
@pytest.fixture(scope="module")
def small():
    prob = random_problem(41, n=3, m=2, k=2, T=6, time_varying=True, max_lag=3)
    return prob, solve(prob)


def _failed(rep, prefix):
    return [c for c in rep.checks if c.name.startswith(prefix) and not c.passed]


def test_perturbed_feedback_gain_fails(small):
    prob, sol = small
    K = np.array(sol.K)
    K[3] *= 1.0 + 1e-4
    rep = verify(prob, "cvxpy", solution=replace(sol, K=K))
    assert not rep.passed
    assert _failed(rep, "law: ")           # the law differs from the optimum ...
    assert not _failed(rep, "cost: ")      # ... though J* itself was not touched, and
    assert not _failed(rep, "closed form: cost")  # the loop's cost moves only to 2nd order
    assert "FAIL  law: " in rep.table() and "\nFAIL: " in rep.table()
    assert rep.verdict == "closed form" and rep.exit_status == 1
    K[3] = sol.K[3] * 1.01                 # a larger error shows in the cost as well
    rep = verify(prob, "cvxpy", solution=replace(sol, K=K))
    assert _failed(rep, "closed form: cost of its closed loop")


def test_perturbed_feedforward_gain_fails(small):
    prob, sol = small
    gain = np.array(sol.ff_gain)
    gain[len(gain) // 2] *= 1.0 + 1e-3
    rep = verify(prob, "cvxpy", solution=replace(sol, ff_gain=gain))
    assert _failed(rep, "law: ") and not rep.passed


def test_perturbed_N0_fails(small):
    prob, sol = small
    N0 = np.array(sol.N0)
    N0[2] = N0[2] * (1.0 + 1e-5)
    rep = verify(prob, "cvxpy", solution=replace(sol, N0=N0))
    bad = _failed(rep, "N0: ")
    assert bad and "t=" in bad[0].detail
    assert not _failed(rep, "law: ")


def test_perturbed_cost_fails(small):
    prob, sol = small
    cost = replace(sol.cost, total=sol.cost.total * (1.0 + 1e-7))
    rep = verify(prob, "cvxpy", solution=replace(sol, cost=cost))
    assert [c.name for c in _failed(rep, "cost: ")] == ["cost: cvxpy/clarabel |J - J*|"]
    assert _failed(rep, "closed form: cost")


def test_solution_of_another_problem_fails(small):
    prob, _ = small
    other = prob.with_forecast(prob.forecast.truncated(1))  # forecast revealed later
    rep = verify(prob, "cvxpy", solution=solve(other))
    assert _failed(rep, "cost: ") and _failed(rep, "law: ")


def test_ordering_check_fails_on_a_wrong_program_number(small):
    prob, sol = small
    rep = verify(prob, "cvxpy")
    res = rep.results[0]
    N0 = np.array(res.N0)
    N0[0] = res.P[int(prob.forecast.t[0]) + 1] * 1.01  # N0 above P_{t+1}
    bad = crosscheck.compare(replace(res, N0=N0), sol,
                             closed_loop_responses(sol, res.structure))
    assert any(c.name.startswith("ordering: ") and not c.passed for c in bad)


def test_failed_solve_is_a_loud_fail(small, monkeypatch):
    prob, _ = small
    def broken(backend, solver, st, *a, **kw):
        raise SolverError(f"{backend}/{solver}: status 'inaccurate'")

    monkeypatch.setattr(crosscheck, "_solve_route", broken)
    rep = verify(prob, "cvxpy")
    assert rep.verdict == "no route" and rep.exit_status == 3
    assert not rep.passed
    assert rep.programs[0].cost is None and rep.programs[0].status.startswith("failed")
    assert [c.name for c in rep.failures] == ["status: cvxpy/clarabel"]
    json.dumps(rep.to_json(), allow_nan=False)


def test_verify_argument_errors(small):
    prob, _ = small
    with pytest.raises(ValidationError, match="backend"):
        verify(prob, "gurobi")
    with pytest.raises(ValidationError, match="refused"):
        verify(prob, "casadi", qp_solver="superscs")


# ---------------------------------------------------------------- closed-loop side
def test_closed_loop_responses_match_the_online_controller():
    prob = random_problem(51, n=3, m=2, k=2, T=6, time_varying=True, max_lag=3, portion_rank=2)
    sol = solve(prob)
    st = build_structure(prob)
    cl = closed_loop_responses(sol, st)
    sysm, fc = prob.system, prob.forecast
    batch = 7
    zeta = np.random.default_rng(np.random.SeedSequence(2024)).standard_normal((batch, st.n_primitive))

    def part(kind, index):
        sl = st.primitive_columns(kind, index)
        G = st.group_sqrt[st.col_group[sl.start]] if sl.stop > sl.start else None
        return np.zeros((batch, sysm.n if kind != "noise" else sysm.k)) if G is None else zeta[:, sl] @ G.T

    x = part("init", 0)
    portions = [part("portion", j) for j in range(fc.K)]
    ctrl = sol.controller()
    ctrl.reset(batch)
    for t in range(sysm.T):
        # linear maps applied to a sample: exact up to round-off
        assert_allclose(x, zeta @ cl.Phi_x[t][:, : st.n_primitive].T, rtol=0, atol=1e-10)
        y = x @ sysm.C[t].T + part("noise", t)
        revealed = {}
        for j in np.nonzero(fc.tau == t)[0]:
            i = int(fc.t[j])
            revealed[i] = revealed.get(i, 0.0) + portions[j]
        u = ctrl.step(y, revealed)
        assert_allclose(u, zeta @ cl.Phi_u_primitive[t].T, rtol=0, atol=1e-10)
        w = part("unforecast", t) + sum((portions[j] for j in np.nonzero(fc.t == t)[0]),
                                        np.zeros((batch, sysm.n)))
        x = x @ sysm.A[t].T + u @ sysm.B[t].T + w


def test_report_json_shape():
    rep = verify(load_problem(EXAMPLES / "scalar_R100.json"), "cvxpy")
    obj = json.loads(json.dumps(rep.to_json(), allow_nan=False))
    assert set(obj) >= {"closed_form_cost", "programs", "checks", "passed"}
    for p in obj["programs"]:
        assert set(p) >= {"backend", "solver", "cost", "status", "build_s", "solve_s"}
    for c in obj["checks"]:
        assert set(c) >= {"name", "value", "tolerance", "passed"}
    assert obj["passed"] is True
    assert_allclose(obj["closed_form_cost"], solve(load_problem(EXAMPLES / "scalar_R100.json")).cost.total,
                    rtol=1e-15, atol=0)  # the same float through JSON
