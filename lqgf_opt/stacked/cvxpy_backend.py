"""The CVXPY modelling layer: CVXPY expressions over the structure's conic data.

:func:`conic_to_cvxpy` writes any :class:`~.conic.ConicData` as a CVXPY
problem: one stacked variable ``z``, the objective ``1/2 z' P z + q' z``
(``P`` wrapped with ``psd_wrap`` so CVXPY passes it to the solver as the
quadratic term instead of introducing auxiliary variables) and one
constraint per cone block (``==`` on zero cones, ``<=`` on nonnegative ones,
``cp.SOC`` on second-order ones).  The route ``cvxpy/clarabel``
(:mod:`.routes`) compiles it with CVXPY and calls Clarabel through
:func:`.clarabel_qp.solve_clarabel`, so the attempts, limits and divergence
detection are those of every Clarabel route.
"""

from __future__ import annotations

from typing import Any

from ..exceptions import missing_dependency
from .conic import ConicData
from .progress import ProgressCallback
from .result import StackedResult
from .structure import StackedStructure

__all__ = ["conic_to_cvxpy", "solve_cvxpy"]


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


def conic_to_cvxpy(cp, data: ConicData):
    """The CVXPY problem of conic data.

    Parameters
    ----------
    cp : module
        ``cvxpy``.
    data : ConicData

    Returns
    -------
    problem : cvxpy.Problem
    z : cvxpy.Variable
    constraints : list
        One per cone of ``data.cones``, in row order (zero-dimensional cones skipped).
    """
    z = cp.Variable(data.nx, name="z")
    obj = 0.5 * cp.quad_form(z, cp.psd_wrap(data.P * data.scale))
    if data.q.any():
        obj = obj + (data.q * data.scale) @ z
    cons = []
    for cone, rows in data.cone_slices():
        if cone.dim == 0:
            continue
        A, b = data.A[rows], data.b[rows]
        if cone.kind == "zero":
            cons.append(A @ z == b)
        elif cone.kind == "nonneg":
            cons.append(A @ z <= b)
        else:
            cons.append(cp.SOC(b[0] - A[0] @ z, b[1:] - A[1:] @ z))
    return cp.Problem(cp.Minimize(obj), cons), z, cons


def solve_cvxpy(
    st: StackedStructure,
    *,
    solver_options: dict[str, Any] | None = None,
    polish: bool = True,
    progress: ProgressCallback | None = None,
) -> StackedResult:
    """Run the route ``cvxpy/clarabel`` (see :func:`lqgf_opt.stacked.routes.solve_route`).

    Parameters
    ----------
    st : StackedStructure
        From :func:`lqgf_opt.stacked.build_structure`.
    solver_options : dict, optional
        Clarabel settings over each attempt of
        :data:`~lqgf_opt.stacked.clarabel_qp.CLARABEL_ATTEMPTS`.
    polish : bool
        KKT polish of the equality-constrained QP (default True).
    progress : callable, optional
        Progress events (quiet by default).

    Returns
    -------
    StackedResult
        ``backend="cvxpy"``, ``solver="clarabel"``.

    Raises
    ------
    SolverError
        The status is not ``optimal``; the message names every attempt's status.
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
    from .routes import solve_route

    return solve_route(st, "cvxpy/clarabel", options=solver_options, polish=polish, progress=progress)
