"""The stacked causal-feedback program: an independent route to the LQG-with-forecast optimum.

The whole finite-horizon problem is posed as one sparse convex QP over every
causal linear policy (linear in the purified outputs and in the forecast
portions revealed so far); the unknowns are the closed-loop responses of x
and u to the primitive random vectors.  See :mod:`lqgf_opt.stacked.structure`
for the formulation.

The backend contract
--------------------
Every solve goes through one data object and one status vocabulary:

* :class:`~lqgf_opt.stacked.conic.ConicData`: ``minimise 1/2 x'Px + q'x + c``
  subject to ``A x + s = b``, ``s`` in a product of :class:`Cone` s (``zero``,
  ``nonneg``, ``soc``), in row order, with labelled row blocks.  The
  objective is the expected cost itself (``P = 2 H``); ``scale`` is the one
  factor every backend applies to ``P`` and ``q`` before its solver, and
  multipliers come back unscaled, in the convention ``P x + q + A'y = 0``.
  :meth:`StackedStructure.conic` is the program's data;
  :meth:`ConicData.with_rows` appends cone rows (chance constraints as
  second-order cones on :meth:`StackedStructure.x_index` /
  :meth:`~StackedStructure.u_index` positions, budgets).
* ``solve(data, options) -> ConicSolution`` per solver backend:
  :func:`~lqgf_opt.stacked.clarabel_qp.solve_clarabel` (Clarabel's API; zero,
  nonneg, soc) and :func:`~lqgf_opt.stacked.casadi_backend.solve_casadi_plugin`
  (CasADi's bundled QP plugins, PIQP by default; zero, nonneg).  The status
  is one of :data:`STATUSES`: ``optimal``, ``infeasible``, ``unbounded``,
  ``inaccurate``, ``failed``; the solver's own status, every attempt and the
  reason are kept beside it.  A backend never raises on a bad status.
* :data:`ROUTES`: the one table of routes (modelling layer + solver backend)
  that ``lqgf verify``, the CLI and the tests iterate; :func:`solve_route`
  runs one (build, solve, KKT polish, read-off) and raises
  :class:`~lqgf_opt.SolverError` with ``.status`` unless ``optimal``.
  The CVXPY route writes the data as CVXPY expressions
  (:func:`~lqgf_opt.stacked.cvxpy_backend.conic_to_cvxpy`) and hands CVXPY's
  compilation to Clarabel; the CasADi routes rebuild every coefficient in
  CasADi and extract the data by AD.
* :func:`estimate_size` bounds the unknowns, nonzeros and peak memory of a
  route *before* anything is built; :func:`check_size` refuses with
  :class:`~lqgf_opt.ProblemTooLargeError` (naming the largest horizon that
  fits) unless ``force=True``.
* ``progress=``: every long call takes an optional callback of
  :class:`~lqgf_opt.stacked.progress.ProgressEvent` (building, solving,
  attempt number, iterations, polish); library calls are quiet by default,
  :func:`~lqgf_opt.stacked.progress.stderr_progress` prints to stderr.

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
from .conic import STATUSES, Cone, ConicData, ConicSolution
from .progress import ProgressEvent, stderr_progress
from .result import StackedResult
from .routes import DEFAULT_ROUTES, ROUTES, Route, get_route, routes_for, solve_route
from .size import SizeEstimate, check_size, estimate_size
from .structure import GROUP_KINDS, StackedStructure, build_structure, psd_factor

__all__ = [
    "BACKENDS", "DEFAULT_ROUTES", "GROUP_KINDS", "ROUTES", "STATUSES", "Cone", "ConicData",
    "ConicSolution", "ProgressEvent", "Route", "SizeEstimate", "StackedResult", "StackedStructure",
    "build_structure", "check_size", "estimate_size", "get_route", "psd_factor", "routes_for",
    "solve_route", "solve_stacked", "stderr_progress",
]

#: Modelling layers of :func:`solve_stacked` (the first half of a route name).
BACKENDS = ("cvxpy", "casadi")


def solve_stacked(
    system: LQGSystem | Problem,
    forecast: Forecast | None = None,
    *,
    backend: str = "cvxpy",
    solver: str = "clarabel",
    probes: bool = False,
    options: dict[str, Any] | None = None,
    polish: bool = True,
    progress=None,
    force: bool = False,
) -> StackedResult:
    """Solve the stacked program of a problem on one route.

    Parameters
    ----------
    system : LQGSystem or Problem
    forecast : Forecast, optional
        Required with an :class:`LQGSystem`.
    backend : {"cvxpy", "casadi"}
        Modelling layer.  ``"cvxpy"`` always solves with Clarabel.
    solver : str
        With ``backend="casadi"``: ``"clarabel"`` (Clarabel's own API on the
        data CasADi extracted) or a bundled CasADi QP plugin from
        :data:`lqgf_opt.stacked.casadi_backend.QP_SOLVERS`, e.g. ``"piqp"``.
    probes : bool
        Add probe columns so that the result carries full N_0 matrices and
        the program's own P_t (about 1.8x the unknowns on the robot example).
    options : dict, optional
        Solver options (Clarabel settings for Clarabel, plugin options for a
        CasADi plugin).
    polish : bool
        KKT polish of the equality-constrained QP (see :mod:`.polish`).
    progress : callable, optional
        Progress events (see :mod:`.progress`); quiet by default.
    force : bool
        Skip the memory check of :func:`check_size`.

    Returns
    -------
    StackedResult

    Raises
    ------
    SolverError
        The solver did not report an optimal solution (the message names the status).
    ProblemTooLargeError
        The estimated peak memory exceeds the available memory (unless ``force``).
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
    if backend == "cvxpy" and solver != "clarabel":
        raise ValidationError(f"solver: the cvxpy backend solves with 'clarabel', found {solver!r}")
    if backend == "casadi":
        from .casadi_backend import check_solver_name

        check_solver_name(solver)
    route = get_route(f"{backend}/{solver}")
    if isinstance(system, Problem):
        if forecast is not None:
            raise TypeError("solve_stacked(problem) takes no separate forecast")
        problem = system
    else:
        if forecast is None:
            raise TypeError("solve_stacked(system, forecast): forecast is required")
        problem = Problem(system, forecast)
    check_size(problem, probes=probes, routes=(route.name,), force=force, progress=progress)
    st = build_structure(problem, probes=probes)
    return solve_route(st, route, options=options, polish=polish, progress=progress)
