"""Issue 8.1: the stacked program's solution is exact to round-off on the mass-spring-damper family.

Clarabel's interior-point answer used to leave the u-response at t = T-1
(where the gain is nearly zero) 1.2e-5 off relative, while PIQP matched the
closed form to 3e-15.  The KKT polish of every route takes the equality-
constrained QP to round-off; these tests compare each route's u-responses
with the closed form's closed loop, step by step, on the family of
examples/mass_spring_damper.json (R in {0.01, 0.1}, T in 25..70).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from numpy.testing import assert_allclose

from conftest import EXAMPLES, random_problem
from lqgf_opt import solve
from lqgf_opt.model.problem import parse_problem
from lqgf_opt.stacked import build_structure, solve_route
from lqgf_opt.stacked.clarabel_qp import solve_clarabel
from lqgf_opt.stacked.polish import polish_kkt
from lqgf_opt.verify.closed_loop import closed_loop_responses

ROUTES = ("cvxpy/clarabel", "casadi/clarabel", "casadi/piqp")

#: Per-step relative error allowed.  Measured after the polish: <= 7e-15 on
#: the family except cvxpy/clarabel at (R, T) = (0.01, 25), 1.9e-12 (CVXPY's
#: compiled data round differently); 1e-10 leaves room for other BLAS and
#: stays five orders below the 1.2e-5 of the bug.
STEP_RTOL = 1e-10


def msd(T: int, R: float):
    d = json.loads((EXAMPLES / "mass_spring_damper.json").read_text())
    d["horizon"], d["system"]["R"] = T, R
    return parse_problem(d)


def worst_step_error(res, ref) -> tuple[float, int]:
    per = [np.linalg.norm(res.Phi_u[t] - ref[t]) / np.linalg.norm(ref[t]) for t in range(ref.shape[0])]
    return float(max(per)), int(np.argmax(per))


def check_family_member(T: int, R: float) -> None:
    prob = msd(T, R)
    sol = solve(prob)
    st = build_structure(prob)
    ref = closed_loop_responses(sol, st).Phi_u_primitive
    for name in ROUTES:
        res = solve_route(st, name)
        err, t = worst_step_error(res, ref)
        assert err <= STEP_RTOL, f"{name} T={T} R={R}: step {t} off by {err:.1e}"
        # the program's own KKT residuals are at round-off after the polish
        assert res.residuals["primal"] <= 1e-14 and res.residuals["stationarity"] <= 1e-14, res.residuals
        assert_allclose(res.cost, sol.cost.total, rtol=1e-12, atol=0)  # both exact to round-off


@pytest.mark.parametrize("T, R", [(25, 0.01), (30, 0.1), (41, 0.1)])
def test_mass_spring_damper_family_fast_subset(T, R):
    check_family_member(T, R)


@pytest.mark.slow
@pytest.mark.parametrize("R", [0.01, 0.1])
@pytest.mark.parametrize("T", range(25, 71))
def test_mass_spring_damper_family(T, R):
    check_family_member(T, R)


def test_the_issue_case_is_repaired_by_the_polish():
    # the bug itself: Clarabel as it was called (static regularisation 1e-12,
    # unscaled weights) stops at its tolerances 1e-6 .. 1e-5 off at the last
    # step; the polish of that very point brings it to round-off
    prob = msd(30, 0.1)
    st = build_structure(prob)
    ref = closed_loop_responses(solve(prob), st).Phi_u_primitive
    data = st.conic().scaled(1.0)
    raw = solve_clarabel(data, {"static_regularization_constant": 1e-12})
    assert raw.status == "optimal"

    def err(z):
        _, Phi_u = st.responses(z)
        per = [np.linalg.norm(Phi_u[t, :, : st.n_primitive] - ref[t]) / np.linalg.norm(ref[t])
               for t in range(st.T)]
        return max(per), int(np.argmax(per))

    e, t = err(raw.x)
    assert e > 1e-8 and t == st.T - 1, (e, t)
    out = polish_kkt(data, raw.x, raw.y)
    assert out.applied and out.after["stationarity"] < 1e-3 * out.before["stationarity"]
    assert err(out.x)[0] <= STEP_RTOL


def test_polish_reaches_a_solution_of_a_singular_kkt_system():
    # tilde-W = 0: the gains Y are not unique and the KKT matrix is singular;
    # the regularised refinement still converges to an exact KKT point
    prob = random_problem(31, T=6, unforecast_rank=0, time_varying=True)
    st = build_structure(prob)
    data = st.conic()
    out = polish_kkt(data, np.zeros(st.nz), None)
    assert out.applied and out.after["primal"] <= 1e-13 and out.after["stationarity"] <= 1e-13, out.after
    ref = closed_loop_responses(solve(prob), st).Phi_u_primitive
    _, Phi_u = st.responses(out.x)
    # responses are unique even where the gains are not: round-off of a direct solve
    assert_allclose(Phi_u[:, :, : st.n_primitive], ref, rtol=0, atol=1e-10 * np.abs(ref).max())


def test_polish_keeps_the_better_point_and_skips_cone_data():
    prob = msd(25, 0.1)
    st = build_structure(prob)
    data = st.conic()
    exact = solve_route(st, "casadi/piqp")
    out = polish_kkt(data, np.asarray(exact.z), None)
    assert out.after["stationarity"] <= out.before["stationarity"] or not out.applied
    more = data.with_rows(np.zeros((1, st.nz)), [1.0], [("nonneg", 1)])
    skipped = polish_kkt(more, np.asarray(exact.z), None)
    assert not skipped.applied and "cone" in skipped.skipped
