"""Every check that ``lqgf verify`` prints can fail: one wrong answer per check name.

``WRONG`` maps each check name (with route labels written as ``R``, ``A``
and ``B``) to a function that feeds that check a wrong answer.  The test
asserts that the check of exactly that name is in the report and FAILs.
``test_every_printed_check_has_a_wrong_answer_test`` makes sure no check
name goes without an entry here.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from conftest import random_system
from lqgf_opt import Forecast, Problem, SolverError, solve
from lqgf_opt.verify import closed_loop_responses, compare, law_columns, policy_u_responses, verify
from lqgf_opt.verify import crosscheck

ROUTE = "cvxpy/clarabel"


@pytest.fixture(scope="module")
def window_problem():
    rng = np.random.default_rng(808)
    sysm = random_system(rng, n=2, m=1, k=1, T=6, time_varying=True)
    W = np.diag([0.3, 0.7])
    return Problem(sysm, Forecast.window(W, horizon=6, H=3, gamma=0.6, alpha=0.8), "window-6")


@pytest.fixture(scope="module")
def base(window_problem):
    rep = verify(window_problem, "all")
    assert rep.passed, "\n" + rep.table()
    return rep


def _template(name: str, labels: list[str]) -> str:
    """Replace route labels by R (one route) or A, B (a pair)."""
    if name.startswith("routes: "):
        head, tail = name[len("routes: "):].split(",", 1)
        b, a = head.split(" vs ")
        return f"routes: B vs A,{tail}"
    for lab in labels:
        name = name.replace(lab, "R")
    return name


# ---------------------------------------------------------------- wrong answers
def _sol_with(prob, **cost_or_arrays):
    sol = solve(prob)
    cost_fields = {k: v for k, v in cost_or_arrays.items() if k in sol.cost.__dataclass_fields__}
    arrays = {k: v for k, v in cost_or_arrays.items() if k not in cost_fields}
    if cost_fields:
        arrays["cost"] = replace(sol.cost, **{k: v(getattr(sol.cost, k)) for k, v in cost_fields.items()})
    for k, v in list(arrays.items()):
        if callable(v):
            arrays[k] = v(np.array(getattr(sol, k)))
    return replace(sol, **arrays)


def _bump(j, f=1.0 + 1e-5):
    def go(a):
        a[j] = a[j] * f
        return a
    return go


def _run(prob, backends="cvxpy", **sol_changes):
    return verify(prob, backends, solution=_sol_with(prob, **sol_changes) if sol_changes else None)


def _with_forecast(prob, fc):
    return Problem(prob.system, fc, prob.name)


def _sign_flip_controller(monkeypatch):
    from lqgf_opt.closed_form.controller import OnlineController

    orig = OnlineController.step

    def step(self, y, revealed=None):
        sol = self.solution
        flipped = replace(sol, ff_gain=-np.asarray(sol.ff_gain))
        self.solution = flipped
        try:
            return orig(self, y, revealed)
        finally:
            self.solution = sol

    monkeypatch.setattr(OnlineController, "step", step)


def _wrong_linear_policy(monkeypatch):
    import lqgf_opt.simulation.policies as pol

    orig = pol.linear_policy

    def wrong(name, solution):
        lp = orig(name, solution)
        return replace(lp, K=lp.K * (1.0 + 1e-6))

    monkeypatch.setattr(pol, "linear_policy", wrong)


def _forecast_case(what):
    def go(prob, monkeypatch):
        fc = prob.forecast
        t, tau, cov = np.array(fc.t), np.array(fc.tau), np.array(fc.cov)
        if what == "sum":
            fc = replace(fc, unforecast=np.array(fc.unforecast) * 1.001)
        elif what == "range":
            j = int(np.nonzero(t == 4)[0][0])         # lowest tau of w_4 is 2; move it to 1
            tau[j] = 1
            fc = replace(fc, tau=tau)
        elif what == "count":
            j = np.nonzero(t == 5)[0]
            cov[j[1]] += cov[j[0]]                      # two portions of w_5 merged into one
            keep = np.ones(fc.K, bool)
            keep[j[0]] = False
            fc = replace(fc, t=t[keep], tau=tau[keep], cov=cov[keep])
        elif what == "ratio":
            j = np.nonzero(t == 5)[0]
            cov[[j[0], j[-1]]] = cov[[j[-1], j[0]]]     # same sum, weights in the wrong order
            fc = replace(fc, cov=cov)
        elif what == "share":
            fc = replace(fc, params={**fc.params, "gamma": 0.5})
        elif what == "none":
            fc = replace(fc, model="none", params={"W": fc.params["W"]})
        elif what == "preview":
            prev = Forecast.preview(np.diag([0.3, 0.7]), horizon=fc.T, H=2)
            tau = np.array(prev.tau)
            tau[3] = 0                                   # w_3 revealed one step too early
            fc = replace(prev, tau=tau)
        return verify(_with_forecast(prob, fc), "cvxpy")
    return go


def _bad_qp_data(prob, monkeypatch):
    import lqgf_opt.stacked.casadi_backend as cb

    orig = cb.build_casadi

    def build(st):
        qp = orig(st)
        return replace(qp, b=np.asarray(qp.b) * (1.0 + 1e-9))

    monkeypatch.setattr(cb, "build_casadi", build)
    return verify(prob, "casadi", solvers=("piqp",))


def _failed_solve(prob, monkeypatch):
    def broken(backend, solver, st, *a, **kw):
        raise SolverError(f"{backend}/{solver}: status 'inaccurate'")

    monkeypatch.setattr(crosscheck, "_solve_route", broken)
    return verify(prob, "cvxpy")


def _failed_classical_solve(prob, monkeypatch):
    orig = crosscheck._solve_route

    def route(backend, solver, st, *a, **kw):
        if st.forecast.K == 0:        # the classical program has no portions
            raise SolverError(f"{backend}/{solver}: status 'max iterations reached'")
        return orig(backend, solver, st, *a, **kw)

    monkeypatch.setattr(crosscheck, "_solve_route", route)
    return verify(prob, "cvxpy")


def _program_numbers(change):
    """compare() on the program's own numbers, altered (checks internal to the program)."""
    def go(prob, monkeypatch, base):
        res = next(r for r in base.results if r.label == ROUTE)
        sol = solve(prob)
        ref = policy_u_responses(sol.controller(), res.structure)
        return _Checks(compare(change(res), sol, ref))
    return go


class _Checks:
    def __init__(self, checks):
        self.checks = checks


def _pair(change):
    def go(prob, monkeypatch, base):
        a = next(r for r in base.results if r.label == "casadi/piqp")
        b = next(r for r in base.results if r.label == ROUTE)
        return _Checks(crosscheck._pair_checks(a, change(b), crosscheck.TOLERANCES, 1.0))
    return go


def _n0_zeta(res):
    z = list(res.N0_zeta)
    z[2] = z[2] * (1.0 + 1e-4)
    return replace(res, N0_zeta=tuple(z))


def _n0_above_p(res):
    N0 = np.array(res.N0)
    N0[0] = res.P[int(res.structure.forecast.t[0]) + 1] * 1.01
    return replace(res, N0=N0)


def _n0_order(res):
    fc = res.structure.forecast
    j = int(np.nonzero(fc.t[1:] == fc.t[:-1])[0][-1])
    N0 = np.array(res.N0)
    N0[[j, j + 1]] = N0[[j + 1, j]]            # the earlier reveal worth less than the later
    return replace(res, N0=N0)


WRONG = {
    "closed form: cost of its closed loop vs Eq. 25": lambda p, mp: _run(p, total=lambda v: v * (1 + 1e-7)),
    "closed form: N0 of its closed loop vs Eq. 20": lambda p, mp: _run(p, N0=_bump(3, 1 + 1e-7)),
    "closed form: value decomposition identities": lambda p, mp: _run(p, value=lambda v: v + 1e-5),
    "controller: OnlineController vs closed loop": lambda p, mp: (_sign_flip_controller(mp), _run(p))[1],
    "controller: simulate's LinearPolicy vs closed loop": lambda p, mp: (_wrong_linear_policy(mp), _run(p))[1],
    "forecast: hat-W + tilde-W = W": _forecast_case("sum"),
    "forecast: window range": _forecast_case("range"),
    "forecast: window count": _forecast_case("count"),
    "forecast: window ratio": _forecast_case("ratio"),
    "forecast: window share gamma": _forecast_case("share"),
    "forecast: none has no portions": _forecast_case("none"),
    "forecast: preview range": _forecast_case("preview"),
    "qp data: casadi vs vectorised assembly": _bad_qp_data,
    "status: R": _failed_solve,
    "cost: R |J - J*|": lambda p, mp: _run(p, total=lambda v: v * (1 + 1e-7)),
    "law: R u-responses, all steps": lambda p, mp: _run(p, K=_bump(2, 1 + 1e-4)),
    "law: R u-responses, worst step": lambda p, mp: _run(p, K=_bump(5, 1 + 1e-4)),
    "N0: R worst portion vs Eq. 20": lambda p, mp: _run(p, N0=_bump(3, 1 + 1e-5)),
    "P: R worst step vs Riccati": lambda p, mp: _run(p, P=_bump(2, 1 + 1e-5)),
    "N0: R portion columns vs probe": _program_numbers(_n0_zeta),
    "ordering: R P_(t+1) - N0 >= 0": _program_numbers(_n0_above_p),
    "ordering: R N0(tau) - N0(tau-1) >= 0": _program_numbers(_n0_order),
    "status: R classical program": _failed_classical_solve,
    "classical: R forecast ignored vs Eq. 12": lambda p, mp: _run(p, classical=lambda v: v * (1 + 1e-7)),
    "value: R value_control vs tr((P_(t+1) - N0) hat-W)":
        lambda p, mp: _run(p, value_control=lambda v: v * (1 + 1e-6) + 1e-7),
    "value: R value_filter vs the programs": lambda p, mp: _run(p, value_filter=lambda v: v * (1 + 1e-6) + 1e-7),
    "routes: B vs A, cost": _pair(lambda r: replace(r, cost=r.cost * (1 + 1e-7))),
    "routes: B vs A, u-responses": _pair(lambda r: replace(r, z=np.asarray(r.z) * (1 + 1e-5))),
    "routes: B vs A, N0": _pair(lambda r: replace(r, N0=np.asarray(r.N0) * (1 + 1e-5))),
}


@pytest.mark.parametrize("name", sorted(WRONG))
def test_each_check_fails_on_a_wrong_answer(name, window_problem, base, monkeypatch):
    make = WRONG[name]
    try:
        rep = make(window_problem, monkeypatch)
    except TypeError:
        rep = make(window_problem, monkeypatch, base)
    labels = ["cvxpy/clarabel", "casadi/clarabel", "casadi/piqp"]
    hits = [c for c in rep.checks if _template(c.name, labels) == name]
    assert hits, f"no check named {name!r} in " + ", ".join(c.name for c in rep.checks)
    assert any(not c.passed for c in hits), "\n".join(c.line() for c in hits)
    if hasattr(rep, "exit_status"):
        assert rep.exit_status != 0


def test_every_printed_check_has_a_wrong_answer_test(window_problem, base):
    labels = [p.label for p in base.programs]
    names = {_template(c.name, labels) for c in base.checks}
    for fc in (Forecast.preview(np.eye(2), horizon=6, H=2), Forecast.none(np.eye(2), horizon=6)):
        rep = verify(_with_forecast(window_problem, fc), "cvxpy")
        assert rep.passed, "\n" + rep.table()
        names |= {_template(c.name, labels) for c in rep.checks}
    assert names == set(WRONG)


def test_the_same_checks_pass_on_the_right_answer(base):
    # the baseline of the wrong answers above: every check of the run passes
    assert base.exit_status == 0 and not base.failures
    assert len({c.name for c in base.checks}) == len(base.checks)  # names are unique


def test_law_reference_is_the_deployed_controller(window_problem, base):
    res = base.results[0]
    sol = solve(window_problem)
    cl = closed_loop_responses(sol, res.structure)
    ctrl = policy_u_responses(sol.controller(), res.structure)
    cols = law_columns(res.structure)
    # the controller and the Solution's closed loop are the same linear map: round-off apart
    np.testing.assert_allclose(ctrl, cl.Phi_u[:, :, cols], rtol=0, atol=1e-12 * np.abs(ctrl).max())
