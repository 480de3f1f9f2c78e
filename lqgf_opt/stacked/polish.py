"""KKT polish: take an equality-constrained QP's solution to round-off.

For conic data whose cones are all zero cones, the program is
``min 1/2 x'Px + q'x  s.t.  A x = b`` and its optimality conditions are the
linear KKT system::

    [ P  A' ] [x]   [-q]
    [ A  0  ] [y] = [ b]

(necessary and sufficient, the problem being convex).  An interior-point
solver stops at its tolerances (relative gap 1e-10 here), which on the
mass-spring-damper left input responses 1e-5 off at a step whose gain is
nearly zero.  The polish factorises the *regularised* KKT matrix once
(SuperLU, COLAMD ordering)::

    K_d = [ P + d I   A'  ]
          [ A        -d I ]

and runs iterative refinement against the exact KKT matrix, ``v <- v + K_d^{-1}
(rhs - K v)``, starting from the solver's point.  The regularisation ``d``
makes ``K_d`` non-singular even when ``K`` is singular (non-unique gains Y);
the refinement converges to a solution of the exact system whenever it is
consistent (a proximal-point iteration), and the primal responses of x and u
are unique.  Refinement stops when the residuals stop decreasing.  The
polished point is kept only if its residuals are no larger than the
solver's: the residuals before and after are both reported.

Data with other cones is not polished (the active set would have to be
guessed), nor is a point already at round-off (:data:`POLISH_TARGET`);
:func:`polish_kkt` says why in its ``skipped`` field.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from .conic import ConicData, conic_residuals

__all__ = ["POLISH_REGULARIZATION", "POLISH_MAX_STEPS", "POLISH_TARGET", "PolishOutcome", "polish_kkt"]

#: ``d`` of the regularised factor.  Small against the weights of the
#: program (1e-8 of max |P| and 1 for the equality block) so that each
#: refinement step gains about eight digits.
POLISH_REGULARIZATION = 1e-8

#: Upper bound on refinement steps (3 to 5 reach round-off in our trials).
POLISH_MAX_STEPS = 20

#: A point whose relative primal and stationarity residuals are both at most
#: this is already at round-off: it is kept without factorising (on the robot
#: with probes the factorisation alone takes 5-18 s on the shared machine).
POLISH_TARGET = 1e-14


@dataclass(frozen=True, eq=False)
class PolishOutcome:
    """Result of :func:`polish_kkt`.

    Attributes
    ----------
    x, y : ndarray
        The polished point (or the input point if the polish did not help).
    applied : bool
        True if the polished point replaced the input point.
    skipped : str
        Empty, or why no polish was attempted.
    before, after : dict
        :func:`~.conic.conic_residuals` of the input and of the returned point.
    steps : int
        Refinement steps taken.
    factor_s, total_s : float
        Seconds of the factorisation and of the whole polish.
    factor_nnz : int
        Nonzeros of the LU factors (memory: about 12 bytes each).
    """

    x: np.ndarray
    y: np.ndarray | None
    applied: bool
    skipped: str
    before: dict
    after: dict
    steps: int = 0
    factor_s: float = 0.0
    total_s: float = 0.0
    factor_nnz: int = 0
    history: list = field(default_factory=list)

    def record(self) -> dict:
        """JSON-ready summary."""
        return {"applied": self.applied, "skipped": self.skipped, "steps": self.steps,
                "factor_s": self.factor_s, "total_s": self.total_s, "factor_nnz": self.factor_nnz,
                "before": dict(self.before), "after": dict(self.after)}


def _score(res: dict) -> float:
    return max(res["primal"], res["stationarity"] if res["stationarity"] is not None else np.inf)


def polish_kkt(
    data: ConicData,
    x: np.ndarray,
    y: np.ndarray | None,
    *,
    regularization: float = POLISH_REGULARIZATION,
    max_steps: int = POLISH_MAX_STEPS,
    target: float = POLISH_TARGET,
) -> PolishOutcome:
    """Refine a solution of an equality-constrained QP against its exact KKT system.

    Parameters
    ----------
    data : ConicData
        Polished only if :attr:`ConicData.equality_only`.
    x : ndarray, shape (nx,)
        The solver's primal point.
    y : ndarray or None
        Its multipliers (``P x + q + A' y = 0``); zeros if None.
    regularization : float
        ``d`` of the factorised matrix (relative to max |P| for the top block).
    max_steps : int
    target : float
        Residuals at which the input point is kept unpolished (:data:`POLISH_TARGET`).

    Returns
    -------
    PolishOutcome

    Examples
    --------
    >>> import scipy.sparse as sp, numpy as np
    >>> d = ConicData.create(sp.identity(2), np.zeros(2), np.ones((1, 2)), np.ones(1), [("zero", 1)])
    >>> out = polish_kkt(d, np.array([0.4, 0.5]), None)
    >>> np.round(out.x, 12).tolist(), out.applied
    ([0.5, 0.5], True)
    """
    import scipy.sparse.linalg as spla

    t0 = time.perf_counter()
    x = np.asarray(x, dtype=float).ravel()
    y0 = np.zeros(data.shape[0]) if y is None else np.asarray(y, dtype=float).ravel()
    before = conic_residuals(data, x, y0)
    if not data.equality_only:
        return PolishOutcome(x=x, y=y, applied=False, skipped="the data has inequality or cone rows",
                             before=before, after=before, total_s=time.perf_counter() - t0)
    if y is not None and _score(before) <= target:
        return PolishOutcome(x=x, y=y, applied=False, skipped=f"already at round-off (<= {target:.0e})",
                             before=before, after=before, total_s=time.perf_counter() - t0)
    nc, nx = data.shape
    # the refinement runs on the scaled problem (the solvers' weights), so
    # that d is small against the weights whatever their units
    sc = data.scale
    P, A = data.P * sc, data.A
    dP = regularization * max(float(abs(P).max()) if P.nnz else 1.0, 1.0)
    K = sp.bmat([[P, A.T], [A, None]], format="csc")
    Kd = sp.bmat([[P + dP * sp.identity(nx), A.T], [A, -regularization * sp.identity(nc)]], format="csc")
    t1 = time.perf_counter()
    try:
        # the matrix is symmetric quasi-definite: diagonal pivots are safe
        lu = spla.splu(Kd, permc_spec="COLAMD", diag_pivot_thresh=0.0,
                       options={"SymmetricMode": True})
    except RuntimeError as exc:  # exactly singular factor
        return PolishOutcome(x=x, y=y, applied=False, skipped=f"factorisation failed: {exc}",
                             before=before, after=before, total_s=time.perf_counter() - t0)
    factor_s = time.perf_counter() - t1
    rhs = np.concatenate([-data.q * sc, data.b])
    v = np.concatenate([x, y0 * sc])
    best_v, best = v.copy(), _score(before)
    history = [best]
    steps = 0
    for steps in range(1, max_steps + 1):
        r = rhs - K @ v
        v = v + lu.solve(r)
        if not np.all(np.isfinite(v)):
            break
        score = _score(conic_residuals(data, v[:nx], v[nx:] / sc))
        history.append(score)
        if score < best:
            improved = score < 0.5 * best
            best_v, best = v.copy(), score
            if not improved:
                break
        elif steps >= 2:
            break
    after = conic_residuals(data, best_v[:nx], best_v[nx:] / sc)
    applied = _score(after) <= _score(before) and not np.array_equal(best_v[:nx], x)
    if not applied:
        after = before
    return PolishOutcome(
        x=best_v[:nx] if applied else x, y=best_v[nx:] / sc if applied else y, applied=applied, skipped="",
        before=before, after=after, steps=steps, factor_s=factor_s, total_s=time.perf_counter() - t0,
        factor_nnz=int(lu.L.nnz + lu.U.nnz), history=history,
    )
