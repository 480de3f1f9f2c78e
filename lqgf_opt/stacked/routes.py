"""The route registry: one table of (modelling layer, solver) pairs, and the driver.

A *route* builds the program's conic data in one modelling layer and solves
it with one backend of the contract in :mod:`.conic`:

=================  ==============================================  ===============  ======================
route              modelling layer -> :class:`ConicData`           solver backend   cones
=================  ==============================================  ===============  ======================
cvxpy/clarabel     CVXPY expressions over the structure, compiled  Clarabel API     zero, nonneg, soc
                   by CVXPY's own canonicalisation
casadi/clarabel    CasADi SX algebra on the slabs, extracted by AD Clarabel API     zero, nonneg, soc
casadi/piqp        the same CasADi data                            CasADi plugin    zero, nonneg
casadi/osqp, ...   the same CasADi data                            CasADi plugin    zero, nonneg
=================  ==============================================  ===============  ======================

:data:`ROUTES` is that table; ``lqgf verify``, the CLI and the tests iterate
it (:data:`DEFAULT_ROUTES` are the three run by default).  :func:`solve_route`
runs one route: build, solve (the backend's attempts and limits), KKT polish
(:mod:`.polish`, equality-only data), map back to the program's unknowns,
recompute the residuals on the program's own data, and read the result off.
"""

from __future__ import annotations

import time
import types
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from ..exceptions import MissingDependencyError, SolverError, ValidationError
from .conic import ConicData, ConicSolution, conic_residuals
from .polish import polish_kkt
from .progress import ProgressCallback, emit
from .result import StackedResult, make_result
from .structure import StackedStructure

__all__ = [
    "Route", "ROUTES", "DEFAULT_ROUTES", "Modelled", "get_route", "route_names", "routes_for",
    "solve_route", "model_conic", "model_cvxpy", "model_casadi", "solver_error", "CERTIFY_TOL",
]


@dataclass(frozen=True, eq=False)
class Modelled:
    """A modelling layer's output: solver-ready data and the way back.

    Attributes
    ----------
    data : ConicData
        What the solver backend receives.
    recover : callable
        ``recover(x, y) -> (z, y_program)``: the program's unknowns and the
        multipliers of the program's rows (:meth:`StackedStructure.conic`)
        from the solver's point.
    build_s : float
        Seconds spent building (expressions, compilation, extraction).
    timings : dict
    """

    data: ConicData
    recover: Callable
    build_s: float
    timings: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Route:
    """One row of :data:`ROUTES`.

    Attributes
    ----------
    name : str
        ``"modelling/solver"``.
    modelling : {"cvxpy", "casadi"}
    solver : str
    extra : str
        The lqgf-opt extra that installs what the route needs.
    cones : frozenset of str
        Cone kinds the solver backend accepts.
    description : str
    """

    name: str
    modelling: str
    solver: str
    extra: str
    cones: frozenset
    description: str

    def model(self, st: StackedStructure, progress: ProgressCallback | None = None,
              t0: float | None = None) -> Modelled:
        """Build the route's conic data for a structure."""
        t0 = time.perf_counter() if t0 is None else t0
        emit(progress, self.name, "build", t0, f"{self.modelling} model, {st.nz:,} unknowns")
        return model_cvxpy(st) if self.modelling == "cvxpy" else model_casadi(st)

    def solve(self, data: ConicData, options: dict | None = None, *,
              progress: ProgressCallback | None = None, t0: float | None = None) -> ConicSolution:
        """``solve(data, options)`` of the route's solver backend (``t0``: route start, for events)."""
        kinds = data.cone_kinds - self.cones
        if kinds:
            raise ValidationError(f"route {self.name}: the solver does not take {sorted(kinds)} cones")
        if self.solver == "clarabel":
            from .clarabel_qp import solve_clarabel

            return solve_clarabel(data, options, progress=progress, route=self.name, extra=self.extra, t0=t0)
        from .casadi_backend import solve_casadi_plugin

        return solve_casadi_plugin(data, options, plugin=self.solver, progress=progress, route=self.name,
                                   t0=t0)

    def missing(self) -> str | None:
        """None if the route's dependencies import, else the error message."""
        try:
            if self.modelling == "cvxpy":
                from .cvxpy_backend import _cvxpy

                _cvxpy()
            else:
                from .casadi_backend import _casadi

                ca = _casadi()
                if self.solver != "clarabel" and not ca.has_conic(self.solver):
                    return f"the CasADi plugin {self.solver!r} is not in this casadi build"
            if self.solver == "clarabel":
                from .clarabel_qp import _clarabel

                _clarabel(self.extra)
        except MissingDependencyError as exc:
            return str(exc)
        return None


_QP = frozenset({"zero", "nonneg"})
_CONIC = frozenset({"zero", "nonneg", "soc"})

#: The route table (see the module docstring).
ROUTES: dict[str, Route] = {r.name: r for r in (
    Route("cvxpy/clarabel", "cvxpy", "clarabel", "cvxpy", _CONIC,
          "CVXPY + Clarabel (Clarabel's API on CVXPY's compiled data)"),
    Route("casadi/clarabel", "casadi", "clarabel", "casadi", _CONIC,
          "CasADi + Clarabel (Clarabel's API on CasADi-extracted data)"),
    Route("casadi/piqp", "casadi", "piqp", "casadi", _QP,
          "CasADi + PIQP (bundled plugin: sparse proximal interior point)"),
    Route("casadi/osqp", "casadi", "osqp", "casadi", _QP, "CasADi + OSQP (bundled plugin: ADMM)"),
    Route("casadi/proxqp", "casadi", "proxqp", "casadi", _QP,
          "CasADi + ProxQP (bundled plugin: proximal augmented Lagrangian)"),
    Route("casadi/qrqp", "casadi", "qrqp", "casadi", _QP, "CasADi + qrqp (bundled active-set QP)"),
)}

#: Routes of a default ``lqgf verify``.
DEFAULT_ROUTES = ("cvxpy/clarabel", "casadi/clarabel", "casadi/piqp")

def route_names() -> list[str]:
    """Every route name, in table order."""
    return list(ROUTES)


def get_route(name: str) -> Route:
    """The route of a name (``"cvxpy/clarabel"``, ...).

    Raises
    ------
    ValidationError
        Unknown or refused route; the message lists the valid names.
    """
    if isinstance(name, Route):
        return name
    if name in ROUTES:
        return ROUTES[name]
    from .casadi_backend import _REFUSED

    solver = str(name).rsplit("/", 1)[-1]
    if solver in _REFUSED:
        raise ValidationError(f"qp_solver {solver!r} is refused: {_REFUSED[solver]}")
    raise ValidationError(f"route: must be one of {route_names()}, found {name!r}")


def routes_for(backend: str | Sequence[str] = "all", qp_solver: str = "piqp") -> list[Route]:
    """Routes selected by the ``--backend`` / ``--qp-solver`` vocabulary of ``lqgf verify``.

    Parameters
    ----------
    backend : "all", "cvxpy", "casadi", a route name, or a sequence of these
        ``"cvxpy"``: cvxpy/clarabel; ``"casadi"``: casadi/clarabel and
        casadi/<qp_solver>; ``"all"``: both.
    qp_solver : str
        The bundled CasADi plugin of the casadi backend.

    Returns
    -------
    list of Route
        Without duplicates, in the order asked.

    Raises
    ------
    ValidationError
        Unknown backend, route or solver.
    """
    items = [backend] if isinstance(backend, str) else list(backend)
    if not items:
        raise ValidationError("backend: at least one backend is needed")
    out: list[Route] = []
    for item in items:
        if item == "all":
            names = ["cvxpy/clarabel", "casadi/clarabel", f"casadi/{qp_solver}"]
        elif item == "cvxpy":
            names = ["cvxpy/clarabel"]
        elif item == "casadi":
            names = ["casadi/clarabel", f"casadi/{qp_solver}"]
        elif "/" in str(item):
            names = [item]
        else:
            raise ValidationError(f"backend: must be one of ['cvxpy', 'casadi', 'all'] or a route "
                                  f"{route_names()}, found {item!r}")
        for n in names:
            r = get_route(n)
            if r not in out:
                out.append(r)
    return out


# ---------------------------------------------------------------------- modelling layers
def model_cvxpy(st: StackedStructure) -> Modelled:
    """The route ``cvxpy/clarabel``'s modelling layer on the program (:func:`model_conic` of
    :meth:`StackedStructure.conic`)."""
    t0 = time.perf_counter()
    prog = st.conic()
    t1 = time.perf_counter()
    out = model_conic(prog)
    return Modelled(data=out.data, recover=out.recover, build_s=time.perf_counter() - t0,
                    timings={"assembly_s": t1 - t0, **out.timings})


def model_conic(prog: ConicData) -> Modelled:
    """CVXPY expressions of conic data, compiled by CVXPY for Clarabel.

    One variable ``z``, the objective ``1/2 z' P z + q' z`` with ``P`` wrapped
    in ``psd_wrap`` (CVXPY passes it on as the quadratic term), and one CVXPY
    constraint per cone block (``==`` on zero cones, ``<=`` on nonnegative
    ones, ``cp.SOC`` on second-order ones); see
    :func:`.cvxpy_backend.conic_to_cvxpy`.  The data Clarabel receives are
    CVXPY's compilation of these expressions (``prog.scale`` applied);
    ``recover`` maps a solver point back to ``z`` and to the (unscaled)
    multipliers of ``prog``'s rows.
    """
    import scipy.sparse as sp

    from .cvxpy_backend import _cvxpy, conic_to_cvxpy

    cp = _cvxpy()
    t1 = time.perf_counter()
    prob, z, cons = conic_to_cvxpy(cp, prog)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # CVXPY's notes on problem size
        data, chain, inverse = prob.get_problem_data(cp.CLARABEL)
    inverse[-1].solver_options = {}
    dims = data["dims"]
    if getattr(dims, "exp", 0) or getattr(dims, "psd", []) or getattr(dims, "p3d", []):
        raise SolverError("cvxpy/clarabel: CVXPY compiled cones outside zero, nonneg and soc")
    cones = [c for c in [("zero", dims.zero), ("nonneg", dims.nonneg)] + [("soc", d) for d in dims.soc]
             if c[1]]
    nx = data["A"].shape[1]
    P = data.get("P")
    solver_data = ConicData.create(P if P is not None else sp.csc_matrix((nx, nx)), data["c"],
                                   data["A"], data["b"], cones, meta={"built_by": "cvxpy"})
    t2 = time.perf_counter()

    def recover(x, y):
        sol = types.SimpleNamespace(status="Solved", x=x, z=y, s=None, obj_val=solver_data.objective(x),
                                    solve_time=0.0, iterations=0)
        prob.unpack_results(sol, chain, inverse)
        zval = np.asarray(z.value, dtype=float).ravel()
        duals = []
        for c in cons:
            parts = c.dual_value if isinstance(c.dual_value, list) else [c.dual_value]
            duals.extend(np.atleast_1d(np.asarray(v, dtype=float)).ravel() for v in parts)
        # CVXPY saw the scaled objective: its multipliers are scaled too
        return zval, (np.concatenate(duals) / prog.scale if duals else np.zeros(0))

    return Modelled(data=solver_data, recover=recover, build_s=t2 - t1, timings={"compile_s": t2 - t1})


def model_casadi(st: StackedStructure) -> Modelled:
    """CasADi's own assembly of the program (:func:`.casadi_backend.build_casadi`)."""
    from .casadi_backend import build_casadi

    data = build_casadi(st)
    return Modelled(data=data, recover=lambda x, y: (x, y), build_s=float(data.meta["build_s"]),
                    timings=dict(data.meta.get("timings", {})))


# ---------------------------------------------------------------------- driver
def solver_error(route: str, sol: ConicSolution) -> SolverError:
    """The :class:`SolverError` for a non-optimal solve; carries ``.status`` and ``.solution``."""
    tried = " then ".join(repr(a) for a in sol.attempts) or repr(sol.raw_status)
    err = SolverError(f"{route}: status {sol.status!r} (solver: {tried})"
                      + (f"; {sol.reason}" if sol.reason and sol.reason not in tried else ""))
    err.status = sol.status
    err.solution = sol
    return err


#: KKT residuals (relative, see :func:`.conic.conic_residuals`) at which a
#: polished point of an equality-only QP is optimal whatever the solver's
#: status said (the KKT conditions are necessary and sufficient).
CERTIFY_TOL = 1e-12


def _certifies(res: dict) -> bool:
    return (res["primal"] <= CERTIFY_TOL and res["stationarity"] is not None
            and res["stationarity"] <= CERTIFY_TOL)


def solve_route(
    st: StackedStructure,
    route: str | Route,
    *,
    options: dict | None = None,
    polish: bool = True,
    progress: ProgressCallback | None = None,
    modelled: Modelled | None = None,
) -> StackedResult:
    """Run one route on a structure: build, solve, polish, read the result off.

    Parameters
    ----------
    st : StackedStructure
    route : str or Route
        A name of :data:`ROUTES`.
    options : dict, optional
        Solver options: Clarabel settings for Clarabel (over each attempt),
        plugin options for a CasADi plugin.
    polish : bool
        Refine the solution against the exact KKT system when the data are
        equality-only (:func:`.polish.polish_kkt`); the residuals before and
        after are in ``result.residuals`` (``solver_data_*`` keys) and
        ``result.stats["polish"]``.
    progress : callable, optional
        Receives :class:`~.progress.ProgressEvent` objects (quiet by default).
    modelled : Modelled, optional
        Reuse data already built by this route's modelling layer.

    Returns
    -------
    StackedResult
        ``status="optimal"``; ``stats["raw_status"]`` is the solver's own.
        An ``inaccurate`` solve of equality-only data whose polished point
        meets :data:`CERTIFY_TOL` is accepted (``stats["certified_by_polish"]``).

    Raises
    ------
    SolverError
        The status is not ``optimal``; ``err.status`` is the contract's
        status and ``err.solution`` the :class:`ConicSolution`.
    ValidationError
        Unknown route, or cones the route's solver does not take.
    MissingDependencyError
        The route's dependencies are missing (the message names the extra).
    """
    r = get_route(route)
    t0 = time.perf_counter()
    if modelled is None:
        modelled = r.model(st, progress, t0)
    sol = r.solve(modelled.data, options, progress=progress, t0=t0)
    certified = False
    pol = None
    if polish and sol.x is not None and (sol.optimal or (sol.status == "inaccurate"
                                                          and modelled.data.equality_only)):
        emit(progress, r.name, "polish", t0, "KKT refinement" if modelled.data.equality_only
             else "skipped (cone rows)")
        pol = polish_kkt(modelled.data, sol.x, sol.y)
        certified = not sol.optimal and pol.applied and _certifies(pol.after)
    if not (sol.optimal or certified):
        emit(progress, r.name, "done", t0, f"status {sol.status}")
        raise solver_error(r.name, sol)
    x, y = (pol.x, pol.y) if pol is not None else (sol.x, sol.y)
    z, yprog = modelled.recover(x, y)
    if not np.all(np.isfinite(z)):
        raise SolverError(f"{r.name}: the solver reported success but returned a non-finite solution")
    prog = st.conic()
    res = conic_residuals(prog, z, yprog if yprog is not None and yprog.size == prog.shape[0] else None)
    res.update(sol.info)
    if pol is not None:
        res.update({f"solver_data_{k}_before_polish": v for k, v in pol.before.items() if v is not None})
    stats = {**modelled.timings, "attempts": list(sol.attempts), "settings": dict(sol.settings),
             "raw_status": sol.raw_status, "certified_by_polish": certified}
    if pol is not None:
        stats["polish"] = pol.record()
    result = make_result(
        st, z, backend=r.modelling, solver=r.solver, status="optimal", build_s=modelled.build_s,
        solve_s=sol.solve_s + (pol.total_s if pol is not None else 0.0), iterations=sol.iterations,
        residuals=res, stats=stats,
    )
    emit(progress, r.name, "done", t0, f"optimal, J = {result.cost:.12g}, primal res {res['primal']:.1e}, "
         f"stationarity {res['stationarity'] if res['stationarity'] is not None else float('nan'):.1e}")
    return result
