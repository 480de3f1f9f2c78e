"""Clarabel through its own Python API: ``solve_clarabel(data, options)``.

One backend of the contract in :mod:`.conic`: it takes :class:`ConicData`
built anywhere (the vectorised assembly, CasADi's extraction, a later
constraint layer) and returns a :class:`ConicSolution` with a status from
:data:`~.conic.STATUSES`.  Clarabel solves::

    minimise  1/2 x' P x + q' x   subject to   A x + s = b,  s in K

natively, with zero, nonnegative and second-order cones.

Attempts, limits and divergence
-------------------------------
The settings of :data:`CLARABEL_ATTEMPTS` are tried in turn until one ends
``Solved``.  Each attempt is bounded: :data:`CLARABEL_TOLERANCES` caps the
iterations, an optional ``time_limit`` caps the seconds, and a termination
callback stops an attempt as soon as it diverges (the larger of the relative
gap and the dual residual grows :data:`DIVERGENCE_RATIO`-fold above the best
value of the attempt and above :data:`DIVERGENCE_FLOOR`, or the cost stops
being finite).  The last attempt is never stopped that way: the iterates of
an infeasible problem diverge as well, and Clarabel needs them to build its
infeasibility certificate.  On the mass-spring-damper at T = 80 (unscaled
data, with probes) an attempt with static regularisation 1e-12 ran past 130
iterations (over 100 s) with the primal cost climbing past 1e300; the
callback stops it at iteration 7.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import scipy.sparse as sp

from ..exceptions import SolverError, ValidationError, missing_dependency
from .conic import ConicData, ConicSolution
from .progress import ProgressCallback, emit

__all__ = [
    "CLARABEL_TOLERANCES", "CLARABEL_ATTEMPTS", "RETRY_STATUSES", "STATUS_MAP", "DIVERGENCE_RATIO",
    "DIVERGENCE_FLOOR", "ClarabelOutcome", "DivergenceWatch", "attempt_options", "clarabel_settings",
    "solve_clarabel", "solve_qp",
]

#: Tolerances tightened from Clarabel's defaults (1e-8) so that a solve with
#: cones still meets the 1e-8 relative cost check with margin.  With
#: equality rows only the KKT polish (:mod:`.polish`) takes the solution to
#: round-off afterwards, whatever these are.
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
    # A converging solve of these programs takes 4-30 iterations; 100 bounds
    # a stalled attempt (Clarabel's default is 200).
    "max_iter": 100,
}

#: Settings tried in turn, each over :data:`CLARABEL_TOLERANCES`: Clarabel's
#: default static regularisation (1e-8) first, then 1e-12.  With the
#: objective scaled to max|P| = 1 (:func:`~.conic.default_scale`) and the KKT
#: polish afterwards, the default solves every case we tried in its initial
#: KKT solve (robot with R from 1e-8 I to 1e12 I, singular KKT matrices,
#: the mass-spring-damper up to T = 80), whereas 1e-12 first diverged at
#: T = 80 (stopped by the watch at iteration 7, 17-19 s on the shared
#: machine, before the fallback; 11 s in all with the default first) and
#: failed numerically on singular KKT matrices.  1e-12 remains the fallback for a default attempt that
#: stalls.  Every attempt is status-checked; the result records each.
CLARABEL_ATTEMPTS = ({}, {"static_regularization_constant": 1e-12})

#: Clarabel statuses after which the next attempt is tried (accuracy, not infeasibility).
RETRY_STATUSES = ("AlmostSolved", "MaxIterations", "MaxTime", "NumericalError",
                  "InsufficientProgress", "CallbackTerminated")

#: Clarabel status -> the contract's vocabulary.
STATUS_MAP = {
    "Solved": "optimal",
    "PrimalInfeasible": "infeasible",
    "DualInfeasible": "unbounded",
    "AlmostSolved": "inaccurate",
    "AlmostPrimalInfeasible": "inaccurate",
    "AlmostDualInfeasible": "inaccurate",
    "MaxIterations": "failed",
    "MaxTime": "failed",
    "NumericalError": "failed",
    "InsufficientProgress": "failed",
    "CallbackTerminated": "failed",
    "Unsolved": "failed",
}

#: Divergence test of :class:`DivergenceWatch` (see the module docstring).
DIVERGENCE_RATIO = 1e3
DIVERGENCE_FLOOR = 1e-4

#: Keys of ``options`` that are not Clarabel settings.
_OWN_KEYS = ("detect_divergence",)


def _clarabel(extra: str):
    try:
        import clarabel
    except ImportError:
        raise missing_dependency("clarabel", extra) from None
    return clarabel


def attempt_options(options: dict | None = None) -> list[dict]:
    """The distinct option sets of :data:`CLARABEL_ATTEMPTS`, each updated by ``options``."""
    opts = {k: v for k, v in (options or {}).items() if k not in _OWN_KEYS}
    out: list[dict] = []
    for step in CLARABEL_ATTEMPTS:
        merged = {**CLARABEL_TOLERANCES, **step, **opts}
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


class DivergenceWatch:
    """Clarabel termination callback: progress events and early stop on divergence.

    Parameters
    ----------
    progress : callable or None
        Receives an ``"iteration"`` event per iteration.
    route : str
    t0 : float
        ``time.perf_counter()`` at the route's start.
    attempt, attempts : int
    detect : bool
        Stop diverging attempts (True) or only report (False).

    Attributes
    ----------
    diverged : str
        Empty, or why the attempt was stopped.
    history : list of tuple
        ``(iteration, cost_primal, gap_rel, res_dual)`` of every iteration.
    """

    def __init__(self, progress: ProgressCallback | None, route: str, t0: float, attempt: int,
                 attempts: int, detect: bool = True) -> None:
        self.progress, self.route, self.t0 = progress, route, t0
        self.attempt, self.attempts, self.detect = attempt, attempts, detect
        self.best = math.inf
        self.diverged = ""
        self.history: list[tuple[int, float, float, float]] = []

    def __call__(self, info) -> bool:
        if self.diverged:
            return True
        it = int(info.iterations)
        pcost, gap, rd = float(info.cost_primal), float(info.gap_rel), float(info.res_dual)
        self.history.append((it, pcost, gap, rd))
        emit(self.progress, self.route, "iteration", self.t0,
             f"cost {pcost:.6e}, gap {gap:.1e}, dual res {rd:.1e}",
             attempt=self.attempt, attempts=self.attempts, iteration=it)
        if not self.detect:
            return False
        metric = max(abs(gap), abs(rd)) if math.isfinite(gap) and math.isfinite(rd) else math.inf
        if not math.isfinite(pcost) or not math.isfinite(metric):
            self.diverged = f"non-finite cost or gap at iteration {it}"
            return True
        if metric > DIVERGENCE_FLOOR and metric > DIVERGENCE_RATIO * self.best:
            self.diverged = (f"diverging at iteration {it}: max(gap, dual residual) {metric:.1e}, "
                             f"best of the attempt {self.best:.1e}")
            return True
        self.best = min(self.best, metric)
        return False


def _cone_objects(clarabel, data: ConicData) -> list:
    make = {"zero": clarabel.ZeroConeT, "nonneg": clarabel.NonnegativeConeT,
            "soc": clarabel.SecondOrderConeT}
    return [make[c.kind](c.dim) for c in data.cones if c.dim]


def solve_clarabel(
    data: ConicData,
    options: dict | None = None,
    *,
    progress: ProgressCallback | None = None,
    route: str = "clarabel",
    extra: str = "cvxpy",
    t0: float | None = None,
) -> ConicSolution:
    """Solve conic data with Clarabel, trying :data:`CLARABEL_ATTEMPTS` in turn.

    Parameters
    ----------
    data : ConicData
    options : dict, optional
        Clarabel settings applied over every attempt (e.g. ``time_limit``,
        ``max_iter``), and ``detect_divergence`` (default True).
    progress : callable, optional
        Receives ``solve`` and ``iteration`` events.
    route : str
        Name used in events and messages.
    extra : str
        The lqgf-opt extra named if clarabel is missing.
    t0 : float, optional
        ``time.perf_counter()`` at the start of the route (for the events' elapsed time).

    Returns
    -------
    ConicSolution
        Not raising on a non-optimal status: the caller decides.  ``x`` and
        ``y`` are those of the last attempt (None if not finite).

    Raises
    ------
    MissingDependencyError
        clarabel is not installed.
    ValidationError
        An unknown setting.

    Examples
    --------
    >>> import scipy.sparse as sp, numpy as np
    >>> d = ConicData.create(sp.identity(2), np.zeros(2), np.ones((1, 2)), np.ones(1), [("zero", 1)])
    >>> sol = solve_clarabel(d)
    >>> sol.status, np.round(sol.x, 6).tolist()
    ('optimal', [0.5, 0.5])
    """
    clarabel = _clarabel(extra)
    detect = bool((options or {}).get("detect_divergence", True))
    P = sp.csc_matrix(sp.triu(data.P * data.scale))
    q = data.q * data.scale
    cones = _cone_objects(clarabel, data)
    plan = attempt_options(options)
    statuses: list[str] = []
    reasons: list[str] = []
    t_start = time.perf_counter()
    t0 = t_start if t0 is None else t0
    sol = solver = None
    opts: dict = {}
    for i, opts in enumerate(plan, start=1):
        settings = clarabel_settings(extra=extra, **opts)
        emit(progress, route, "solve", t0, _describe(opts), attempt=i, attempts=len(plan))
        solver = clarabel.DefaultSolver(P, q, data.A, data.b, cones, settings)
        # the last attempt runs unwatched: an infeasible problem's iterates
        # diverge too, and Clarabel needs them to build its certificate
        watch = DivergenceWatch(progress, route, t0, i, len(plan), detect and i < len(plan))
        solver.set_termination_callback(watch)
        sol = solver.solve()
        status = str(sol.status)
        statuses.append(status)
        reasons.append(watch.diverged)
        if status == "Solved" or status not in RETRY_STATUSES:
            break
    solve_s = time.perf_counter() - t_start
    status = statuses[-1]
    x = np.asarray(sol.x, dtype=float)
    y = np.asarray(sol.z, dtype=float) / data.scale
    finite = bool(np.all(np.isfinite(x)) and np.all(np.isfinite(y)))
    mapped = STATUS_MAP.get(status, "failed")
    reason = "" if mapped == "optimal" else "; ".join(
        f"attempt {i}: {s}{' (' + r + ')' if r else ''}" for i, (s, r) in enumerate(zip(statuses, reasons), 1))
    if mapped == "optimal" and not finite:
        mapped, reason = "failed", "Clarabel reported 'Solved' but returned non-finite values"
    info = {"solver_res_primal": float(sol.r_prim), "solver_res_dual": float(sol.r_dual)}
    try:
        full = solver.get_info()
        info.update(solver_gap_abs=float(full.gap_abs), solver_gap_rel=float(full.gap_rel))
    except AttributeError:  # older clarabel without get_info
        pass
    return ConicSolution(
        status=mapped, raw_status=status, x=x if finite else None, y=y if finite else None,
        iterations=int(sol.iterations), solve_s=solve_s,
        attempts=tuple(s if not r else f"{s} ({r})" for s, r in zip(statuses, reasons)),
        settings=dict(opts), info=info, reason=reason,
    )


def _describe(opts: dict) -> str:
    reg = opts.get("static_regularization_constant")
    return f"Clarabel, static regularisation {reg:.0e}" if reg is not None else "Clarabel"


# ---------------------------------------------------------------------- legacy helper
@dataclass(frozen=True)
class ClarabelOutcome:
    """What :func:`solve_qp` returns (an optimal :class:`ConicSolution`'s fields)."""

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
    """Solve ``min 1/2 x'Px + q'x, A x + s = b, s in K`` with Clarabel and insist on ``Solved``.

    A raising convenience over :func:`solve_clarabel` for hand-made data.

    Parameters
    ----------
    P, q, A, b, cones
        As in :meth:`ConicData.create`.
    options : dict, optional
        Clarabel settings applied over every attempt.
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
        The status is not ``optimal`` (the message names Clarabel's status of every attempt).
    ValidationError
        Inconsistent data or cone dimensions, an unknown cone kind or setting.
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
    try:
        data = ConicData.create(P, q, A, b, cones)
    except ValidationError as exc:
        raise ValidationError(f"{label}: {exc}") from None
    sol = solve_clarabel(data, options, route=label, extra=extra)
    if not sol.optimal:
        raise SolverError(
            f"{label}: Clarabel returned status {' then '.join(repr(s) for s in sol.attempts)} "
            "(only 'Solved' is accepted)"
        )
    return ClarabelOutcome(x=sol.x, y=sol.y, status=sol.raw_status, iterations=sol.iterations,
                           solve_s=sol.solve_s,
                           info={k.replace("solver_res_primal", "r_prim").replace("solver_res_dual", "r_dual")
                                 .replace("solver_", ""): v for k, v in sol.info.items()},
                           attempts=list(sol.attempts), options=dict(sol.settings))
