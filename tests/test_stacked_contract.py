"""The backend contract: conic data, one solve per backend, one status vocabulary, the route table."""

from __future__ import annotations

import io

import numpy as np
import pytest
import scipy.sparse as sp
from numpy.testing import assert_allclose

from conftest import EXAMPLES, random_problem
from lqgf_opt import SolverError, ValidationError, load_problem
from lqgf_opt.stacked import (
    DEFAULT_ROUTES, ROUTES, STATUSES, Cone, ConicData, ConicSolution, build_structure, get_route,
    routes_for, solve_route,
)
from lqgf_opt.stacked.clarabel_qp import DivergenceWatch, solve_clarabel
from lqgf_opt.stacked.conic import conic_residuals
from lqgf_opt.stacked.progress import ProgressEvent, stderr_progress
from lqgf_opt.stacked.routes import model_conic, model_cvxpy

# Settings no solver can meet in 3 iterations: they force a non-optimal status.
IMPOSSIBLE = dict(static_regularization_enable=False, iterative_refinement_enable=False,
                  tol_feas=1e-300, tol_gap_abs=1e-300, tol_gap_rel=1e-300, max_iter=3)


def _ball_projection() -> tuple[ConicData, np.ndarray]:
    """min ||x - a||^2 s.t. ||x|| <= 1, x_0 <= 10 (solution a / ||a||), as conic data."""
    a = np.array([3.0, 4.0])
    A = np.array([[0.0, 0.0], [-1.0, 0.0], [0.0, -1.0], [1.0, 0.0]])
    data = ConicData.create(2.0 * sp.identity(2), -2.0 * a, A, [1.0, 0.0, 0.0, 10.0],
                            [("soc", 3), ("nonneg", 1)], constant=a @ a)
    return data, a / 5.0


def _qp_box() -> tuple[ConicData, np.ndarray]:
    """min 1/2 ||x||^2 - x_0 s.t. x_0 + x_1 = 1, x_0 <= 0.7 (solution (0.7, 0.3))."""
    data = ConicData.create(sp.identity(2), [-1.0, 0.0], [[1.0, 1.0], [1.0, 0.0]], [1.0, 0.7],
                            [("zero", 1), ("nonneg", 1)])
    return data, np.array([0.7, 0.3])


# ---------------------------------------------------------------- data object
def test_conic_data_checks_its_input():
    with pytest.raises(ValidationError, match="cone kind"):
        ConicData.create(sp.identity(1), [0.0], [[1.0]], [1.0], [("psd", 1)])
    with pytest.raises(ValidationError, match="add up"):
        ConicData.create(sp.identity(1), [0.0], [[1.0], [1.0]], [1.0, 1.0], [("zero", 1)])
    with pytest.raises(ValidationError, match="inconsistent shapes"):
        ConicData.create(sp.identity(2), [0.0], [[1.0]], [1.0], [("zero", 1)])
    with pytest.raises(ValidationError, match="non-finite"):
        ConicData.create(sp.identity(1), [np.nan], [[1.0]], [1.0], [("zero", 1)])
    with pytest.raises(ValidationError, match="scale"):
        ConicData.create(sp.identity(1), [0.0], [[1.0]], [1.0], [("zero", 1)], scale=0.0)
    with pytest.raises(ValidationError, match="soc"):
        Cone("soc", 0)
    with pytest.raises(ValidationError, match="status"):
        ConicSolution(status="solved", raw_status="x", x=None, y=None)


def test_structure_data_and_appended_cone_rows():
    st = build_structure(load_problem(EXAMPLES / "scalar_R1.json"))
    data = st.conic()
    A, b = st.equality()
    assert data.equality_only and data.shape == (st.neq, st.nz)
    # the objective is the expected cost z'Hz (P = 2H)
    z = np.random.default_rng(0).standard_normal(st.nz)
    assert_allclose(data.objective(z), z @ (st.objective() @ z), rtol=1e-13, atol=0)  # round-off
    idx = st.u_index(0)[0]
    idx = idx[idx >= 0]
    rows = sp.csc_matrix((-np.ones(idx.size), (np.arange(1, idx.size + 1), idx)), shape=(idx.size + 1, st.nz))
    more = data.with_rows(rows, np.r_[1.0, np.zeros(idx.size)], [("soc", idx.size + 1)], label="std u_0 <= 1")
    assert not more.equality_only and more.cone_kinds == {"zero", "soc"}
    assert more.blocks[-1].label == "std u_0 <= 1" and more.blocks[-1].stop == more.shape[0]


# ---------------------------------------------------------------- statuses
@pytest.mark.parametrize("route", ["cvxpy/clarabel", "casadi/clarabel"])
def test_clarabel_routes_solve_cone_data(route):
    data, x_star = _ball_projection()
    r = get_route(route)
    # the CVXPY route solves CVXPY's own compilation of the expressions
    m = model_conic(data) if r.modelling == "cvxpy" else None
    sol = r.solve(m.data if m else data)
    assert sol.status == "optimal" and sol.raw_status == "Solved"
    x, y = m.recover(sol.x, sol.y) if m else (sol.x, sol.y)
    res = conic_residuals(data, x, y)
    # interior-point tolerances 1e-10 (CLARABEL_TOLERANCES); the multipliers
    # mapped back by CVXPY follow the contract's sign convention
    assert res["primal"] <= 1e-9 and res["stationarity"] <= 1e-9 and res["complementarity"] <= 1e-9
    # on an active SOC the point is only accurate to about sqrt(1e-10)
    assert_allclose(x, x_star, rtol=0, atol=1e-5)


@pytest.mark.parametrize("route", ["casadi/clarabel", "casadi/piqp", "casadi/osqp"])
def test_every_qp_backend_takes_zero_and_nonneg_cones(route):
    data, x_star = _qp_box()
    sol = get_route(route).solve(data)
    assert sol.status == "optimal", sol
    # tolerances 1e-10 (Clarabel), 1e-12 (PIQP, OSQP with polish)
    assert_allclose(sol.x, x_star, rtol=0, atol=1e-8)
    # the contract's multiplier convention: P x + q + A'y = 0, y >= 0 on nonneg rows
    res = conic_residuals(data, sol.x, sol.y)
    assert res["stationarity"] <= 1e-8 and sol.y[1] >= -1e-9


def test_plugins_refuse_second_order_cones():
    data, _ = _ball_projection()
    with pytest.raises(ValidationError, match="soc"):
        get_route("casadi/piqp").solve(data)


def test_status_vocabulary_of_clarabel():
    one = sp.identity(1)
    infeasible = ConicData.create(one, [0.0], [[1.0], [1.0]], [1.0, 2.0], [("zero", 2)])
    unbounded = ConicData.create(sp.csc_matrix((1, 1)), [-1.0], [[-1.0]], [0.0], [("nonneg", 1)])
    data, _ = _qp_box()
    program = build_structure(load_problem(EXAMPLES / "scalar_R1.json")).conic()
    got = {
        "infeasible": solve_clarabel(infeasible),
        "unbounded": solve_clarabel(unbounded),
        "inaccurate": solve_clarabel(program, IMPOSSIBLE),
        "failed": solve_clarabel(data, {"max_iter": 0}),
        "optimal": solve_clarabel(data),
    }
    assert set(got) == set(STATUSES)
    for status, sol in got.items():
        assert sol.status == status, (status, sol.attempts)
    assert got["infeasible"].raw_status == "PrimalInfeasible"
    assert got["failed"].raw_status == "MaxIterations" and "MaxIterations" in got["failed"].reason


def test_status_vocabulary_of_a_plugin():
    infeasible = ConicData.create(sp.identity(1), [0.0], [[1.0], [-1.0]], [-1.0, -1.0], [("nonneg", 2)])
    sol = get_route("casadi/piqp").solve(infeasible)
    assert sol.status == "infeasible", sol.raw_status
    data, _ = _qp_box()
    sol = get_route("casadi/piqp").solve(data, {"piqp": {"max_iter": 1}})
    assert sol.status == "failed" and "max" in sol.raw_status.lower()


def test_a_route_raises_with_the_status_attached():
    st = build_structure(load_problem(EXAMPLES / "scalar_R1.json"))
    with pytest.raises(SolverError, match="inaccurate") as err:
        solve_route(st, "casadi/clarabel", options=IMPOSSIBLE, polish=False)
    assert err.value.status == "inaccurate"
    assert isinstance(err.value.solution, ConicSolution)


def test_an_inaccurate_equality_qp_is_certified_by_its_polished_kkt_point():
    # the KKT conditions of an equality-constrained convex QP are sufficient:
    # a polished point at round-off residuals is optimal, whatever the status
    st = build_structure(load_problem(EXAMPLES / "scalar_R1.json"))
    res = solve_route(st, "casadi/clarabel", options=IMPOSSIBLE)
    assert res.stats["certified_by_polish"] and res.stats["raw_status"] == "AlmostSolved"
    assert res.residuals["primal"] <= 1e-12 and res.residuals["stationarity"] <= 1e-12
    ref = solve_route(st, "casadi/piqp")
    assert not ref.stats["certified_by_polish"]
    assert_allclose(res.cost, ref.cost, rtol=1e-12, atol=0)  # both at round-off


# ---------------------------------------------------------------- registry
def test_route_table():
    assert set(DEFAULT_ROUTES) <= set(ROUTES)
    for name, r in ROUTES.items():
        assert name == f"{r.modelling}/{r.solver}" and r.cones <= {"zero", "nonneg", "soc"}
        assert r.missing() is None, (name, r.missing())   # the test extra installs everything
    assert [r.name for r in routes_for("all")] == list(DEFAULT_ROUTES)
    assert [r.name for r in routes_for("casadi", "osqp")] == ["casadi/clarabel", "casadi/osqp"]
    assert [r.name for r in routes_for(["cvxpy", "cvxpy/clarabel"])] == ["cvxpy/clarabel"]
    with pytest.raises(ValidationError, match="route"):
        get_route("casadi/gurobi")
    with pytest.raises(ValidationError, match="refused"):
        get_route("casadi/superscs")
    with pytest.raises(ValidationError, match="backend"):
        routes_for("mosek")
    with pytest.raises(ValidationError, match="at least one"):
        routes_for([])


@pytest.mark.parametrize("name", list(ROUTES))
def test_every_route_solves_the_program(name):
    prob = random_problem(41, n=2, m=1, k=1, T=4, time_varying=True, max_lag=2)
    st = build_structure(prob, probes=True)
    ref = solve_route(st, "casadi/piqp")
    res = solve_route(st, name)
    assert res.label == name and res.status == "optimal"
    # after the KKT polish every route is at round-off on the program's own rows
    assert res.residuals["primal"] <= 1e-13 and res.residuals["stationarity"] <= 1e-12, res.residuals
    assert_allclose(res.cost, ref.cost, rtol=1e-12, atol=0)  # both polished to round-off
    assert_allclose(res.Phi_u, ref.Phi_u, rtol=0, atol=1e-11 * np.abs(ref.Phi_u).max())


def test_cvxpy_route_compiles_its_own_data():
    st = build_structure(load_problem(EXAMPLES / "scalar_R1.json"))
    m = model_cvxpy(st)
    assert m.data.meta["built_by"] == "cvxpy" and m.data.equality_only
    assert m.data.shape[0] == st.neq


# ---------------------------------------------------------------- progress and divergence
def test_progress_events_and_quiet_library(capsys):
    st = build_structure(load_problem(EXAMPLES / "scalar_R1.json"))
    events: list[ProgressEvent] = []
    solve_route(st, "casadi/clarabel", progress=events.append)
    stages = [e.stage for e in events]
    assert stages[0] == "build" and stages[-1] == "done" and "solve" in stages and "polish" in stages
    first = next(e for e in events if e.stage == "solve")
    assert first.attempt == 1 and first.attempts == 2 and first.route == "casadi/clarabel"
    assert "optimal" in events[-1].message
    solve_route(st, "cvxpy/clarabel")
    out = capsys.readouterr()
    assert out.out == "" and out.err == ""
    buf = io.StringIO()
    solve_route(st, "cvxpy/clarabel", progress=stderr_progress(buf))
    text = buf.getvalue()
    assert "cvxpy/clarabel build" in text and "solve attempt 1/2" in text and "done" in text


class _Info:
    def __init__(self, it, pcost, gap, rd):
        self.iterations, self.cost_primal, self.gap_rel, self.res_dual = it, pcost, gap, rd


def test_divergence_watch_stops_a_blow_up_and_not_a_convergence():
    # the T = 80 mass-spring-damper trace: converging to 5e-7, then blowing up
    trace = [(0, 3601.0, 1.9e-6, 1.2e-6), (1, 3601.0, 3.9e-7, 6.9e-7), (2, 3601.0, 6.9e-8, 5.9e-7),
             (6, 3601.0, 4.8e-6, 3.6e-6), (7, 3606.0, 2.7e-3, 1.9e-4), (8, 9614.0, 4.9, 1.5e-3)]
    w = DivergenceWatch(None, "r", 0.0, 1, 2)
    stops = [w(_Info(*row)) for row in trace]
    assert stops == [False, False, False, False, True, True] and "iteration 7" in w.diverged
    healthy = DivergenceWatch(None, "r", 0.0, 1, 2)
    assert not any(healthy(_Info(i, 1.0, 10.0 ** -i, 10.0 ** -i)) for i in range(12))
    assert DivergenceWatch(None, "r", 0.0, 1, 2)(_Info(0, np.inf, 1.0, 1.0))
    assert not DivergenceWatch(None, "r", 0.0, 1, 2, detect=False)(_Info(0, np.inf, 1.0, 1.0))
