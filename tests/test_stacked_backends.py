"""The three solves of the stacked program: agreement, status checks, lazy imports, cones."""

from __future__ import annotations

import sys

import numpy as np
import pytest
import scipy.sparse as sp
from numpy.testing import assert_allclose

from conftest import EXAMPLES, random_problem
from lqgf_opt import MissingDependencyError, SolverError, ValidationError, load_problem
from lqgf_opt.stacked import build_structure, solve_stacked
from lqgf_opt.stacked.casadi_backend import build_casadi, compare_with_structure, solve_casadi
from lqgf_opt.stacked.clarabel_qp import solve_qp
from lqgf_opt.stacked.cvxpy_backend import solve_cvxpy

# Settings no solver can meet in 3 iterations: they force a non-optimal status.
IMPOSSIBLE = dict(static_regularization_enable=False, iterative_refinement_enable=False,
                  tol_feas=1e-300, tol_gap_abs=1e-300, tol_gap_rel=1e-300, max_iter=3)


@pytest.fixture(scope="module")
def tv_problem():
    return random_problem(21, n=3, m=2, k=2, T=6, time_varying=True, max_lag=3, portion_rank=2)


@pytest.fixture(scope="module")
def three_solves(tv_problem):
    st = build_structure(tv_problem, probes=True)
    return st, [solve_cvxpy(st)] + solve_casadi(st, ("clarabel", "piqp"))


def test_casadi_extracts_the_same_qp_data(tv_problem):
    st = build_structure(tv_problem, probes=True)
    qp = build_casadi(st)
    diff = compare_with_structure(st, qp)
    # two assemblies of the same products of the same numbers: round-off only
    assert max(diff.values()) <= 1e-12, diff
    assert qp.A.shape == (st.neq, st.nz)


def test_compare_with_structure_sees_a_wrong_coefficient(tv_problem):
    st = build_structure(tv_problem)
    qp = build_casadi(st)
    A = qp.A.copy()
    A.data[A.data.size // 2] += 1e-6
    from dataclasses import replace

    assert compare_with_structure(st, replace(qp, A=A))["A"] > 1e-8


def test_three_routes_agree(three_solves):
    st, results = three_solves
    ref = results[0]
    assert [r.label for r in results] == ["cvxpy/clarabel", "casadi/clarabel", "casadi/piqp"]
    for r in results:
        assert r.residuals["primal"] <= 1e-10
        assert r.residuals["stationarity"] <= 1e-8
        # the same QP solved by interior-point methods to ~1e-12 residuals
        assert_allclose(r.cost, ref.cost, rtol=1e-9, atol=0)
        assert_allclose(r.Phi_u, ref.Phi_u, rtol=0, atol=1e-7 * np.abs(ref.Phi_u).max())
        assert_allclose(r.P, ref.P, rtol=0, atol=1e-8 * np.abs(ref.P).max())
        assert r.build_s >= 0 and r.solve_s >= 0
    assert "solver_res_primal" in ref.residuals and "solver_res_primal" in results[1].residuals


def test_result_accounting(three_solves, tv_problem):
    st, results = three_solves
    r = results[0]
    fc = tv_problem.forecast
    # the objective is the primitives' cost plus the probes' (N0 and P traces)
    probe = sum(np.trace(N) for N in r.N0) + sum(np.trace(P) for P in r.P)
    assert_allclose(r.objective, r.cost + probe, rtol=1e-12, atol=0)  # round-off of sums
    assert len(r.N0_zeta) == fc.K and r.portion_cost.shape == (fc.K,)
    # the portion's own columns hold G' N0 G (separability of the program)
    for j in range(fc.K):
        G = st.group_sqrt[st.groups_of("portion")[j]]
        # two column sets of one solve: solver round-off only
        assert_allclose(r.N0_zeta[j], G.T @ r.N0[j] @ G, rtol=0, atol=1e-9 * np.abs(r.N0[j]).max())
    # P_T is Q_T: no input acts after the last step
    assert_allclose(r.P[-1], tv_problem.system.QT, rtol=0, atol=1e-10)  # solver round-off
    u = r.u_response("portion", 0)
    assert u.shape == (st.T, st.m, st.group_r[st.groups_of("portion")[0]])
    assert np.all(u[: int(fc.tau[0])] == 0.0)      # nothing before the reveal
    x = r.x_response("noise", 2)
    assert np.all(x[:3] == 0.0)                     # v_2 reaches x_3 first
    rec = r.record()
    assert set(rec) >= {"backend", "solver", "cost", "status", "build_s", "solve_s", "residuals"}


def test_without_probes_the_primitives_are_unchanged(three_solves, tv_problem):
    _, results = three_solves
    plain = solve_stacked(tv_problem)
    assert plain.N0 is None and plain.P is None
    # separability: probes do not move the primitive columns' optimum
    assert_allclose(plain.cost, results[0].cost, rtol=1e-10, atol=0)
    assert_allclose(plain.Phi_u, results[0].Phi_u, rtol=0, atol=1e-9 * np.abs(plain.Phi_u).max())


def test_non_optimal_status_raises_naming_it():
    # without the polish, which would certify these inaccurate points
    # (tests/test_stacked_contract.py)
    st = build_structure(load_problem(EXAMPLES / "scalar_R1.json"))
    with pytest.raises(SolverError, match="status 'inaccurate'.*AlmostSolved") as err:
        solve_cvxpy(st, solver_options=IMPOSSIBLE, polish=False)
    assert err.value.status == "inaccurate" and err.value.solution.raw_status == "AlmostSolved"
    with pytest.raises(SolverError, match="AlmostSolved"):
        solve_casadi(st, ("clarabel",), clarabel_options=IMPOSSIBLE, polish=False)
    with pytest.raises(SolverError, match="max iterations"):
        solve_casadi(st, ("piqp",), qp_options={"piqp": {"max_iter": 1}})


def test_clarabel_attempts_are_recorded(monkeypatch):
    # a first attempt that cannot succeed (no iterations allowed) is followed
    # by the next one; both are on record, on both Clarabel routes
    import lqgf_opt.stacked.clarabel_qp as cq

    prob = random_problem(31, T=6, unforecast_rank=0, time_varying=True)
    hopeless = dict(tol_feas=1e-300, tol_gap_abs=1e-300, tol_gap_rel=1e-300, max_iter=2)
    monkeypatch.setattr(cq, "CLARABEL_ATTEMPTS", (hopeless, {}))
    for backend in ("cvxpy", "casadi"):
        res = solve_stacked(prob, backend=backend)
        attempts = res.stats["attempts"]
        assert len(attempts) == 2 and attempts[0] in cq.RETRY_STATUSES and attempts[1] == "Solved", attempts
        assert res.record()["attempts"] == attempts
    monkeypatch.undo()
    # one attempt when the first succeeds (tilde-W = 0: a singular KKT matrix)
    res = solve_stacked(prob, backend="casadi")
    assert res.stats["attempts"] == ["Solved"]
    # and only distinct settings are tried
    res = solve_stacked(prob, backend="casadi", options={"static_regularization_constant": 1e-8})
    assert len(cq.attempt_options({"static_regularization_constant": 1e-8})) == 1


def test_solve_qp_rejects_infeasible_and_bad_cones():
    P = sp.identity(1, format="csc")
    A = sp.csc_matrix(np.array([[1.0], [1.0]]))
    with pytest.raises(SolverError, match="PrimalInfeasible"):
        solve_qp(P, np.zeros(1), A, np.array([1.0, 2.0]), [("zero", 2)])
    with pytest.raises(ValidationError, match="cone kind"):
        solve_qp(P, np.zeros(1), A, np.ones(2), [("psd", 2)])
    with pytest.raises(ValidationError, match="add up"):
        solve_qp(P, np.zeros(1), A, np.ones(2), [("zero", 1)])


def test_solve_qp_with_second_order_and_nonnegative_cones():
    # min ||x - a||^2  s.t.  ||x|| <= 1, x_0 <= 10: the projection of a onto the unit ball
    a = np.array([3.0, 4.0])
    P = 2.0 * sp.identity(2, format="csc")
    q = -2.0 * a
    # SOC: (1, x) in K  <=>  b - A x = (1, x);  nonneg: x_0 <= 10  <=>  10 - x_0 >= 0
    A = sp.csc_matrix(np.array([[0.0, 0.0], [-1.0, 0.0], [0.0, -1.0], [1.0, 0.0]]))
    b = np.array([1.0, 0.0, 0.0, 10.0])
    out = solve_qp(P, q, A, b, [("soc", 3), ("nonneg", 1)])
    # the optimal value (16) is met to the gap tolerance, 1e-10 relative
    assert_allclose(np.sum((out.x - a) ** 2), 16.0, rtol=1e-9, atol=0)
    # along the active cone's tangent the objective is flat to first order, so
    # the point is only accurate to about sqrt(1e-10) = 1e-5
    assert_allclose(out.x, a / 5.0, rtol=0, atol=1e-5)
    assert out.status == "Solved"


def test_a_response_constraint_is_a_small_addition():
    # Issue 5's chance constraints act on the responses: bound the standard
    # deviation of u_0, ||Phi_u,0||_F <= beta, with one SOC block of rows.
    prob = load_problem(EXAMPLES / "scalar_R1.json")
    st = build_structure(prob)
    A_eq, b_eq = st.equality()
    H = st.objective()
    free = solve_stacked(prob)
    std0 = np.linalg.norm(free.Phi_u[0])
    beta = 0.5 * std0
    idx = st.u_index(0)[0]
    idx = idx[idx >= 0]
    rows = sp.csc_matrix((-np.ones(idx.size), (np.arange(1, idx.size + 1), idx)),
                         shape=(idx.size + 1, st.nz))
    rhs = np.zeros(idx.size + 1)
    rhs[0] = beta
    out = solve_qp(2 * H, np.zeros(st.nz), sp.vstack([A_eq, rows]).tocsc(), np.concatenate([b_eq, rhs]),
                   [("zero", st.neq), ("soc", idx.size + 1)])
    Phi_x, Phi_u = st.responses(out.x)
    # active constraint, to the solver's feasibility tolerance (1e-10 relative)
    assert_allclose(np.linalg.norm(Phi_u[0]), beta, rtol=1e-7, atol=0)
    assert out.x @ (H @ out.x) > free.cost


def test_unknown_and_refused_solvers():
    prob = load_problem(EXAMPLES / "scalar_R1.json")
    with pytest.raises(ValidationError, match="backend"):
        solve_stacked(prob, backend="mosek")
    with pytest.raises(ValidationError, match="solves with 'clarabel'"):
        solve_stacked(prob, backend="cvxpy", solver="piqp")
    with pytest.raises(ValidationError, match="superscs.*refused"):
        solve_stacked(prob, backend="casadi", solver="superscs")
    with pytest.raises(ValidationError, match="ipqp.*refused"):
        solve_stacked(prob, backend="casadi", solver="ipqp")
    with pytest.raises(ValidationError, match="qp_solver"):
        solve_stacked(prob, backend="casadi", solver="gurobi")


@pytest.mark.parametrize("module, extra, backend", [("cvxpy", "cvxpy", "cvxpy"),
                                                    ("casadi", "casadi", "casadi"),
                                                    ("clarabel", "cvxpy", "cvxpy"),
                                                    ("clarabel", "casadi", "casadi")])
def test_missing_dependency_names_the_extra(monkeypatch, module, extra, backend):
    prob = load_problem(EXAMPLES / "scalar_R1.json")
    monkeypatch.setitem(sys.modules, module, None)  # makes ``import module`` fail
    with pytest.raises(MissingDependencyError, match=rf"pip install 'lqgf-opt\[{extra}\]'"):
        solve_stacked(prob, backend=backend)


@pytest.mark.parametrize("name", ["osqp", "proxqp", "qrqp"])
def test_other_bundled_qp_solvers_on_the_scalar_example(name):
    from lqgf_opt.verify import verify

    rep = verify(load_problem(EXAMPLES / "scalar_R1.json"), "casadi", qp_solver=name)
    assert rep.passed, rep.table()
    assert [p.label for p in rep.programs] == ["casadi/clarabel", f"casadi/{name}"]
