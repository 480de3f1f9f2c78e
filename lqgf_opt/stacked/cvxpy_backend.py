"""The stacked program in CVXPY, solved by Clarabel.

CVXPY is handed three big sparse objects from :mod:`.structure`: one stacked
variable ``z``, the objective ``z' H z`` (``H`` block diagonal PSD, wrapped
with ``psd_wrap`` so CVXPY passes it to Clarabel as the quadratic term instead
of introducing auxiliary variables) and the equalities ``A_eq z == b_eq``.  A
later constraint on the responses is one more CVXPY constraint on ``z``
(see :meth:`StackedStructure.x_index` / :meth:`StackedStructure.u_index`).
"""

from __future__ import annotations

import time
import warnings
from typing import Any

import numpy as np

from ..exceptions import SolverError, missing_dependency
from .clarabel_qp import RETRY_STATUSES, attempt_options
from .result import StackedResult, check_solution, kkt_residuals, make_result
from .structure import StackedStructure

__all__ = ["solve_cvxpy"]


def _cvxpy():
    try:
        import cvxpy as cp
    except ImportError:
        raise missing_dependency("cvxpy", "cvxpy") from None
    try:
        import clarabel  # noqa: F401
    except ImportError:
        raise missing_dependency("clarabel", "cvxpy") from None
    if "CLARABEL" not in cp.installed_solvers():
        raise missing_dependency("clarabel", "cvxpy")
    return cp


def solve_cvxpy(st: StackedStructure, *, solver_options: dict[str, Any] | None = None) -> StackedResult:
    """Build the program in CVXPY and solve it with Clarabel.

    Parameters
    ----------
    st : StackedStructure
        From :func:`lqgf_opt.stacked.build_structure`.
    solver_options : dict, optional
        Clarabel settings passed through CVXPY over each attempt of
        :data:`~lqgf_opt.stacked.clarabel_qp.CLARABEL_ATTEMPTS` (the tolerances
        of :data:`~lqgf_opt.stacked.clarabel_qp.CLARABEL_TOLERANCES`; a second
        attempt with less static regularisation if the first one stalls).

    Returns
    -------
    StackedResult
        ``backend="cvxpy"``, ``solver="clarabel"``.

    Raises
    ------
    SolverError
        No attempt ends with CVXPY status ``optimal`` and Clarabel status
        ``Solved`` (``optimal_inaccurate`` is rejected); the message names
        every status.
    MissingDependencyError
        cvxpy or clarabel is missing (``pip install 'lqgf-opt[cvxpy]'``).

    Examples
    --------
    >>> from lqgf_opt import load_problem
    >>> from lqgf_opt.stacked import build_structure
    >>> res = solve_cvxpy(build_structure(load_problem("examples/scalar_R1.json")))  # doctest: +SKIP
    >>> res.status  # doctest: +SKIP
    'optimal'
    """
    cp = _cvxpy()
    t0 = time.perf_counter()
    A, b = st.equality()
    H = st.objective()
    t_struct = time.perf_counter() - t0
    z = cp.Variable(st.nz, name="z")
    eq = A @ z == b
    prob = cp.Problem(cp.Minimize(cp.quad_form(z, cp.psd_wrap(H))), [eq])
    t1 = time.perf_counter()
    statuses: list[str] = []
    compile_s = 0.0
    for opts in attempt_options(solver_options):
        try:
            with warnings.catch_warnings():
                # CVXPY warns on an inaccurate solve; that status is handled below
                warnings.filterwarnings("ignore", message="Solution may be inaccurate")
                prob.solve(solver=cp.CLARABEL, warm_start=False, **opts)
            status = str(prob.status)
        except cp.error.SolverError:
            # CVXPY raises when Clarabel ends without a usable point (e.g.
            # NumericalError); Clarabel's own status is read below
            status = "solver_error"
        compile_s += float(getattr(prob, "compilation_time", 0.0) or 0.0)
        inner = _clarabel_status(prob)
        statuses.append(status if inner is None else f"{status} [Clarabel: {inner}]")
        if status == cp.OPTIMAL and inner in (None, "Solved"):
            break
        if inner is not None and inner not in RETRY_STATUSES and inner != "Solved":
            break
    t2 = time.perf_counter()
    if not (status == cp.OPTIMAL and inner in (None, "Solved")):
        raise SolverError(
            f"cvxpy/clarabel: CVXPY status {' then '.join(repr(s) for s in statuses)} "
            f"(only {cp.OPTIMAL!r} is accepted)"
        )
    zval = check_solution(z.value, "cvxpy/clarabel")
    y = eq.dual_value
    res = kkt_residuals(A, b, H, zval, None if y is None else np.asarray(y))
    iterations = int(prob.solver_stats.num_iters or 0)
    info = _clarabel_info(prob)
    if info is not None:
        res.update(solver_res_primal=float(info.res_primal), solver_res_dual=float(info.res_dual),
                   solver_gap_abs=float(info.gap_abs), solver_gap_rel=float(info.gap_rel))
    return make_result(
        st, zval, backend="cvxpy", solver="clarabel", status=str(prob.status),
        build_s=(t1 - t0) + compile_s, solve_s=(t2 - t1) - compile_s,
        iterations=iterations, residuals=res,
        stats={"assembly_s": t_struct, "compile_s": compile_s,
               "clarabel_solve_s": float(prob.solver_stats.solve_time or 0.0),
               "attempts": statuses, "settings": dict(opts)},
    )


def _clarabel_info(prob):
    """Clarabel's info object of the last solve (CVXPY keeps the solver in its cache)."""
    solver_obj = getattr(prob, "_solver_cache", {}).get("CLARABEL")
    if solver_obj is None or not hasattr(solver_obj, "get_info"):
        return None
    return solver_obj.get_info()


def _clarabel_status(prob) -> str | None:
    info = _clarabel_info(prob)
    return None if info is None else str(info.status)
