"""Attribution of failures (lqgf_opt.verify.attribution) and the issue-8 regression family."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from lqgf_opt import Forecast, LQGSystem, Problem, solve
from lqgf_opt.verify import Check, attribute, verify
from lqgf_opt.verify import crosscheck

A_MSD = [[0.995037, 0.098842], [-0.098842, 0.975269]]
B_MSD = [[0.004963], [0.098842]]


def msd(T: int = 30, R: float = 0.1) -> Problem:
    """Issue 8's mass-spring-damper: ZOH at dt = 0.1, window forecast."""
    s = LQGSystem.create(A_MSD, B_MSD, [[1.0, 0.0]], np.diag([1.0, 0.1]), R, 0.1 * np.eye(2), 0.01,
                         horizon=T)
    fc = Forecast.window(np.diag([0.001, 0.01]), horizon=T, H=5, gamma=0.7, alpha=0.8)
    return Problem(s, fc, f"msd-T{T}-R{R}")


def _table(rep):
    return "\n" + rep.table()


# ---------------------------------------------------------------- the case
@pytest.fixture(scope="module")
def msd30():
    return msd(30, 0.1)


def test_mass_spring_damper_passes_every_route(msd30):
    rep = verify(msd30, "all")
    assert rep.verdict == "verified" and rep.exit_status == 0, _table(rep)
    assert set(rep.attribution.consensus) == {"cvxpy/clarabel", "casadi/clarabel", "casadi/piqp"}


def test_mass_spring_damper_perturbed_last_gain_fails(msd30):
    # the last gain is the small one (|K_{T-1}| ~ 0.11 against ~2.8): a relative error
    # of 1e-4 there must still fail, though the metric no longer divides by that gain
    sol = solve(msd30)
    K = np.array(sol.K)
    K[-1] *= 1.0 + 1e-4
    rep = verify(msd30, "all", solution=replace(sol, K=K))
    assert rep.verdict == "closed form" and rep.exit_status == 1, _table(rep)
    worst = rep.check("law: casadi/piqp u-responses, worst step")
    assert not worst.passed and worst.detail == f"t={msd30.system.T - 1}"


def _inaccurate_clarabel(monkeypatch, size=1e-4):
    """Clarabel's answer off by a relative ``size`` in the u-responses (both clarabel routes alike)."""
    orig = crosscheck._solve_route

    def route(backend, solver, st, *a, **kw):
        res = orig(backend, solver, st, *a, **kw)
        if solver != "clarabel" or st.forecast.K == 0:
            return res
        z = np.array(res.z)
        u = np.concatenate([np.ravel(st.u_index(t)) for t in range(st.T)])
        rng = np.random.default_rng(np.random.SeedSequence(99))
        z[u] += size * np.abs(z[u]).max() * rng.standard_normal(u.size)
        return replace(res, z=z)

    monkeypatch.setattr(crosscheck, "_solve_route", route)


def test_inaccurate_solver_is_blamed_not_the_closed_form(msd30, monkeypatch):
    _inaccurate_clarabel(monkeypatch)
    rep = verify(msd30, "all")
    assert rep.verdict == "solver" and rep.exit_status == 3, _table(rep)
    assert rep.attribution.inaccurate == ("cvxpy/clarabel", "casadi/clarabel")
    assert rep.attribution.consensus == ("casadi/piqp",)
    text = rep.table()
    assert "cvxpy/clarabel is inaccurate" in text and "casadi/clarabel is inaccurate" in text
    assert "the closed form disagrees" not in text and not rep.passed
    assert not rep.check("law: cvxpy/clarabel u-responses, all steps").passed
    assert rep.check("law: casadi/piqp u-responses, all steps").passed


def test_one_solver_alone_cannot_attribute(msd30, monkeypatch):
    _inaccurate_clarabel(monkeypatch)
    rep = verify(msd30, "cvxpy")
    assert rep.verdict == "inconclusive" and rep.exit_status == 1, _table(rep)
    assert "only one solver" in rep.attribution.message


def test_closed_form_blamed_when_the_programs_agree(msd30):
    sol = solve(msd30)
    gain = np.array(sol.ff_gain)
    gain[3] *= 1.0 + 1e-3
    rep = verify(msd30, "all", solution=replace(sol, ff_gain=gain))
    assert rep.verdict == "closed form" and rep.exit_status == 1, _table(rep)
    # every pair of routes still agrees: the closed form is the outlier
    assert all(c.passed for c in rep.checks if c.name.startswith("routes: "))


# ---------------------------------------------------------------- the rules on synthetic checks
def _c(name, ok, scope, routes=()):
    return Check(name, 0.0 if ok else 1.0, 0.5, ok, scope=scope, routes=tuple(routes))


ROUTES = ["cvxpy/clarabel", "casadi/clarabel", "casadi/piqp"]


def _checks(bad_routes=(), bad_pairs=(), cf_bad=False, unsolved=()):
    out = [_c("closed form: x", not cf_bad, "closed form")]
    for r in ROUTES:
        out.append(_c(f"status: {r}", r not in unsolved, "route", (r,)))
        out.append(_c(f"cost: {r}", r not in bad_routes, "route", (r,)))
    for i, a in enumerate(ROUTES):
        for b in ROUTES[i + 1:]:
            out.append(_c(f"routes: {b} vs {a}", {a, b} not in [set(p) for p in bad_pairs], "pair", (a, b)))
    return out


@pytest.mark.parametrize("case, verdict, inaccurate", [
    (dict(), "verified", ()),
    # PIQP alone off: it disagrees with the closed form and with both Clarabel routes
    (dict(bad_routes=["casadi/piqp"], bad_pairs=[ROUTES[::2], ROUTES[1:]]), "solver", ("casadi/piqp",)),
    # both Clarabel routes off, together: one solver's evidence against the closed form and PIQP
    (dict(bad_routes=ROUTES[:2], bad_pairs=[ROUTES[::2], ROUTES[1:]]), "solver", tuple(ROUTES[:2])),
    # every route agrees with the others and none with the closed form
    (dict(bad_routes=ROUTES), "closed form", ()),
    # a closed-form self-check fails: the closed form, whatever the routes say
    (dict(cf_bad=True), "closed form", ()),
    # nobody agrees with anybody
    (dict(bad_routes=ROUTES, bad_pairs=[ROUTES[:2], ROUTES[::2], ROUTES[1:]]), "inconclusive", ()),
    # a route that did not solve, the others verify
    (dict(bad_routes=["casadi/piqp"], unsolved=["casadi/piqp"]), "solver", ("casadi/piqp",)),
    (dict(bad_routes=ROUTES, unsolved=ROUTES), "no route", ()),
])
def test_attribution_rules(case, verdict, inaccurate):
    att = attribute(_checks(**case), ROUTES)
    assert att.verdict == verdict, att.message
    assert att.inaccurate == inaccurate


def test_exit_status_semantics():
    from lqgf_opt.verify.attribution import EXIT_STATUS

    assert EXIT_STATUS == {"verified": 0, "closed form": 1, "inconclusive": 1, "solver": 3, "no route": 3}


# ---------------------------------------------------------------- no spurious FAIL at J* = 0
def test_zero_optimal_cost_is_not_a_fail():
    # Q = Q_T = 0: u = 0 is optimal, J* = 0 exactly, and the program's J is round-off
    s = LQGSystem.create(A_MSD, B_MSD, [[1.0, 0.0]], np.zeros((2, 2)), 0.1, 0.1 * np.eye(2), 0.01,
                         horizon=8, QT=np.zeros((2, 2)))
    fc = Forecast.window(np.diag([0.001, 0.01]), horizon=8, H=3, gamma=0.7, alpha=0.8)
    prob = Problem(s, fc, "zero-cost")
    assert solve(prob).cost.total == 0.0
    rep = verify(prob, "all")
    assert rep.verdict == "verified", _table(rep)


def test_noise_free_problem_is_not_a_fail():
    # no randomness at all: no columns, every response empty
    s = LQGSystem.create(A_MSD, B_MSD, [[1.0, 0.0]], np.diag([1.0, 0.1]), 0.1, np.zeros((2, 2)), 0.0, horizon=5)
    rep = verify(Problem(s, Forecast.none(np.zeros((2, 2)), horizon=5), "noise-free"), "all")
    assert rep.verdict == "verified", _table(rep)


# ---------------------------------------------------------------- the regression family
@pytest.mark.parametrize("T, R", [(25, 0.01), (30, 0.1)])
def test_mass_spring_damper_family_fast(T, R):
    rep = verify(msd(T, R), "all")
    assert rep.verdict == "verified", _table(rep)


@pytest.mark.slow
@pytest.mark.parametrize("R", [0.01, 0.1])
@pytest.mark.parametrize("T", [25, 35, 45, 55, 70])
def test_mass_spring_damper_family(T, R):
    rep = verify(msd(T, R), "all")
    assert rep.verdict == "verified", _table(rep)
