"""The stacked causal-feedback program: an independent route to the LQG-with-forecast optimum.

The whole finite-horizon problem is posed as one sparse convex QP over every
causal linear policy (linear in the purified outputs and in the forecast
portions revealed so far); the unknowns are the closed-loop responses of x
and u to the primitive random vectors.  See :mod:`lqgf_opt.stacked.structure`
for the formulation.

This subpackage never imports the closed-form recursion (Riccati, Kalman,
coupling, the closed-form solver or its Solution); ``tests/test_stacked_independence.py``
reads its imports to make sure.

Examples
--------
>>> from lqgf_opt import load_problem
>>> from lqgf_opt.stacked import solve_stacked
>>> res = solve_stacked(load_problem("examples/scalar_R1.json"))  # doctest: +SKIP
>>> round(res.cost, 6)  # doctest: +SKIP
31.886872
"""

from __future__ import annotations

from typing import Any

from ..exceptions import ValidationError
from ..model.forecast import Forecast
from ..model.problem import Problem
from ..model.system import LQGSystem
from .result import StackedResult
from .structure import GROUP_KINDS, StackedStructure, build_structure, psd_factor

__all__ = [
    "BACKENDS", "GROUP_KINDS", "StackedResult", "StackedStructure", "build_structure",
    "psd_factor", "solve_stacked",
]

#: Modelling layers of :func:`solve_stacked`.
BACKENDS = ("cvxpy", "casadi")


def solve_stacked(
    system: LQGSystem | Problem,
    forecast: Forecast | None = None,
    *,
    backend: str = "cvxpy",
    solver: str = "clarabel",
    probes: bool = False,
    options: dict[str, Any] | None = None,
) -> StackedResult:
    """Solve the stacked program of a problem.

    Parameters
    ----------
    system : LQGSystem or Problem
    forecast : Forecast, optional
        Required with an :class:`LQGSystem`.
    backend : {"cvxpy", "casadi"}
        Modelling layer.  ``"cvxpy"`` always solves with Clarabel.
    solver : str
        With ``backend="casadi"``: ``"clarabel"`` (Clarabel's own API on the
        matrices CasADi extracted) or a bundled CasADi QP plugin from
        :data:`lqgf_opt.stacked.casadi_backend.QP_SOLVERS`, e.g. ``"piqp"``.
    probes : bool
        Add probe columns so that the result carries full N_0 matrices and
        the program's own P_t (about 1.8x the unknowns on the robot example).
    options : dict, optional
        Solver options (Clarabel settings for Clarabel, plugin options for a
        CasADi plugin).

    Returns
    -------
    StackedResult

    Raises
    ------
    SolverError
        The solver did not report an optimal solution (the message names the status).
    ValidationError
        Unknown backend or solver.
    MissingDependencyError
        The backend's optional dependency is missing; the message names the extra.

    Examples
    --------
    >>> from lqgf_opt import LQGSystem, Forecast
    >>> sysm = LQGSystem.create(1, 1, 1, 1, 1, 1, 1, horizon=5)
    >>> res = solve_stacked(sysm, Forecast.preview(1, horizon=5, H=2))
    >>> res.status, res.label
    ('optimal', 'cvxpy/clarabel')
    """
    if backend not in BACKENDS:
        raise ValidationError(f"backend: must be one of {list(BACKENDS)}, found {backend!r}")
    st = build_structure(system, forecast, probes=probes)
    if backend == "cvxpy":
        if solver != "clarabel":
            raise ValidationError(f"solver: the cvxpy backend solves with 'clarabel', found {solver!r}")
        from .cvxpy_backend import solve_cvxpy

        return solve_cvxpy(st, solver_options=options)
    from .casadi_backend import solve_casadi

    if solver == "clarabel":
        return solve_casadi(st, ("clarabel",), clarabel_options=options)[0]
    return solve_casadi(st, (solver,), qp_options=options)[0]
