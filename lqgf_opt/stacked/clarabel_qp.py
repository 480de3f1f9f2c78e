"""Clarabel through its own Python API, for conic QP data built anywhere.

The CasADi route extracts sparse QP data and hands it here (the pip casadi
wheel ships no Clarabel plugin).  Problems have the form::

    minimise  1/2 x' P x + q' x   subject to   A x + s = b,  s in K,

with ``K`` a product of cones given as ``(kind, dim)`` pairs, kind in
``"zero"`` (equalities), ``"nonneg"`` and ``"soc"``.  Only equalities are used
today; inequality and second-order-cone rows (chance constraints, energy
budgets) are further blocks of rows of the same A, b.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import scipy.sparse as sp

from ..exceptions import SolverError, ValidationError, missing_dependency

__all__ = [
    "CLARABEL_TOLERANCES", "CLARABEL_ATTEMPTS", "RETRY_STATUSES", "ClarabelOutcome",
    "attempt_options", "clarabel_settings", "solve_qp",
]

#: Tolerances tightened from Clarabel's defaults (1e-8) so that a solve with
#: cones still meets the 1e-8 relative cost check with margin.  With
#: equality rows only and a well-scaled problem, Clarabel solves the KKT
#: system directly (0 iterations) and these do not bind.
CLARABEL_TOLERANCES = {
    "tol_gap_abs": 1e-10,
    "tol_gap_rel": 1e-10,
    "tol_feas": 1e-10,
    "tol_ktratio": 1e-8,
    # Clarabel refines each KKT solve to an *absolute* 1e-12 by default; a
    # tiny input response (large R) then keeps only a few digits.  Refining
    # to round-off costs a few extra triangular solves.
    "iterative_refinement_reltol": 1e-16,
    "iterative_refinement_abstol": 1e-16,
    "iterative_refinement_max_iter": 50,
}

#: Settings tried in turn, each over :data:`CLARABEL_TOLERANCES`.  A static
#: regularisation of 1e-12 (Clarabel's default is 1e-8) keeps the KKT solve
#: accurate when the weights are badly scaled (with 1e-8, Q/R ~ 1e8 stalls at
#: AlmostSolved and Q/R ~ 1e-12 reports Solved with input responses off by
#: 5e-4 relative, in our trials); when the KKT matrix is singular (non-unique gains
#: Y, e.g. tilde-W = 0 or rank-deficient portions) it fails with
#: NumericalError, and the default 1e-8 solves those.  Every attempt is
#: status-checked; only ``Solved`` is accepted, and the result records the
#: status of each attempt.
CLARABEL_ATTEMPTS = ({"static_regularization_constant": 1e-12}, {})

#: Statuses after which the next attempt is tried (accuracy, not infeasibility).
RETRY_STATUSES = ("AlmostSolved", "MaxIterations", "MaxTime", "NumericalError",
                  "InsufficientProgress")

_CONES = ("zero", "nonneg", "soc")


def _clarabel(extra: str):
    try:
        import clarabel
    except ImportError:
        raise missing_dependency("clarabel", extra) from None
    return clarabel


def attempt_options(options: dict | None = None) -> list[dict]:
    """The distinct option sets of :data:`CLARABEL_ATTEMPTS`, each updated by ``options``."""
    out: list[dict] = []
    for step in CLARABEL_ATTEMPTS:
        merged = {**CLARABEL_TOLERANCES, **step, **(options or {})}
        if merged not in out:
            out.append(merged)
    return out


def clarabel_settings(*, extra: str = "cvxpy", **options: Any):
    """Clarabel settings from ``options`` (over ``verbose=False``).

    Parameters
    ----------
    extra : str
        The lqgf-opt extra named if clarabel is missing ("cvxpy" or "casadi").
    **options
        Any ``clarabel.DefaultSettings`` attribute.

    Returns
    -------
    clarabel.DefaultSettings

    Raises
    ------
    MissingDependencyError
        clarabel is not installed.
    ValidationError
        An unknown setting.
    """
    clarabel = _clarabel(extra)
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    for key, val in options.items():
        if not hasattr(settings, key):
            raise ValidationError(f"clarabel setting {key!r}: unknown")
        setattr(settings, key, val)
    return settings


@dataclass(frozen=True)
class ClarabelOutcome:
    """What :func:`solve_qp` returns.

    Attributes
    ----------
    x : ndarray
        Primal solution.
    y : ndarray
        Multipliers, in the convention ``P x + q + A' y = 0`` (Clarabel's z).
    status : str
    iterations : int
    solve_s : float
        Wall-clock seconds for setup plus solve (all attempts).
    info : dict
        Clarabel's residuals and gaps: r_prim, r_dual, gap_abs, gap_rel.
    attempts : list of str
        Status of every attempt, the last one ``"Solved"``.
    options : dict
        The settings of the successful attempt.
    """

    x: np.ndarray
    y: np.ndarray
    status: str
    iterations: int
    solve_s: float
    info: dict
    attempts: list
    options: dict


def solve_qp(
    P: sp.spmatrix,
    q: np.ndarray,
    A: sp.spmatrix,
    b: np.ndarray,
    cones: Sequence[tuple[str, int]],
    *,
    options: dict | None = None,
    label: str = "clarabel",
    extra: str = "cvxpy",
) -> ClarabelOutcome:
    """Solve a conic QP with Clarabel and insist on status ``Solved``.

    Parameters
    ----------
    P : sparse matrix, shape (nx, nx)
        Symmetric PSD (only the upper triangle is passed on).
    q : ndarray, shape (nx,)
    A : sparse matrix, shape (nc, nx)
    b : ndarray, shape (nc,)
    cones : sequence of (kind, dim)
        kind in {"zero", "nonneg", "soc"}; dims sum to nc.
    options : dict, optional
        Clarabel settings applied over every attempt of :data:`CLARABEL_ATTEMPTS`.
    label : str
        Prefix of error messages.
    extra : str
        The lqgf-opt extra named if clarabel is missing.

    Returns
    -------
    ClarabelOutcome

    Raises
    ------
    SolverError
        No attempt reached ``Solved`` (the message names every status), an
        infeasibility status, or a non-finite solution.
    ValidationError
        Inconsistent cone dimensions, an unknown cone kind or setting.
    MissingDependencyError
        clarabel is not installed.

    Examples
    --------
    >>> import scipy.sparse as sp, numpy as np
    >>> out = solve_qp(sp.identity(2, format="csc"), np.zeros(2),
    ...                sp.csc_matrix(np.ones((1, 2))), np.ones(1), [("zero", 1)])
    >>> out.status, np.round(out.x, 6).tolist()
    ('Solved', [0.5, 0.5])
    """
    clarabel = _clarabel(extra)
    P = sp.csc_matrix(sp.triu(sp.csc_matrix(P)))
    A = sp.csc_matrix(A)
    q = np.asarray(q, dtype=float).ravel()
    b = np.asarray(b, dtype=float).ravel()
    nc, nx = A.shape
    if P.shape != (nx, nx) or q.size != nx or b.size != nc:
        raise ValidationError(
            f"{label}: inconsistent QP data, P {P.shape}, q {q.shape}, A {A.shape}, b {b.shape}"
        )
    objs = []
    total = 0
    for kind, dim in cones:
        if kind not in _CONES:
            raise ValidationError(f"{label}: cone kind must be one of {list(_CONES)}, found {kind!r}")
        dim = int(dim)
        total += dim
        if kind == "zero":
            objs.append(clarabel.ZeroConeT(dim))
        elif kind == "nonneg":
            objs.append(clarabel.NonnegativeConeT(dim))
        else:
            objs.append(clarabel.SecondOrderConeT(dim))
    if total != nc:
        raise ValidationError(f"{label}: cone dimensions add up to {total}, A has {nc} rows")
    statuses: list[str] = []
    t0 = time.perf_counter()
    for opts in attempt_options(options):
        solver = clarabel.DefaultSolver(P, q, A, b, objs, clarabel_settings(extra=extra, **opts))
        sol = solver.solve()
        status = str(sol.status)
        statuses.append(status)
        if status == "Solved" or status not in RETRY_STATUSES:
            break
    solve_s = time.perf_counter() - t0
    if status != "Solved":
        raise SolverError(
            f"{label}: Clarabel returned status {' then '.join(repr(s) for s in statuses)} "
            "(only 'Solved' is accepted)"
        )
    x = np.asarray(sol.x, dtype=float)
    y = np.asarray(sol.z, dtype=float)
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise SolverError(f"{label}: Clarabel reported 'Solved' but returned non-finite values")
    info = {"r_prim": float(sol.r_prim), "r_dual": float(sol.r_dual)}
    try:
        full = solver.get_info()
        info.update(gap_abs=float(full.gap_abs), gap_rel=float(full.gap_rel))
    except AttributeError:  # older clarabel without get_info
        pass
    return ClarabelOutcome(x=x, y=y, status=status, iterations=int(sol.iterations),
                           solve_s=solve_s, info=info, attempts=statuses, options=dict(opts))
