"""One line of the verification table, and the scale-aware error metrics.

Every error is judged against the scale of the whole quantity it belongs to
(the whole law, the largest P, the P_(t+1) that bounds an N0), never against
one step whose value may be nearly zero.  When that scale is exactly zero,
both sides' natural size is zero and the error is reported as an absolute
number (see :func:`ratio`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["Check", "ratio", "law_errors", "CLOSED_FORM", "ROUTE", "PAIR", "PROGRAM"]

#: Scopes of a check, used by the attribution (:mod:`lqgf_opt.verify.attribution`).
CLOSED_FORM = "closed form"   # the closed form (or the forecast model) against itself
ROUTE = "route"               # one program route against the closed form
PAIR = "pair"                 # two program routes against each other
PROGRAM = "program"           # the program's data, shared by the routes in ``routes``


@dataclass(frozen=True)
class Check:
    """One line of the verification table.

    Attributes
    ----------
    name : str
        Stable name; the part before ``:`` is the family.
    value : float or None
        The measured number (None when it cannot be computed, e.g. a failed solve).
    tolerance : float
        Upper bound (``bound="upper"``) or, for ``bound="lower"``, the value
        must be at least ``-tolerance``.
    passed : bool
    bound : {"upper", "lower"}
    detail : str
        Where the worst case is, or why the check failed.
    scope : str
        :data:`CLOSED_FORM`, :data:`ROUTE`, :data:`PAIR` or :data:`PROGRAM`.
    routes : tuple of str
        The route label(s) the check concerns (empty for the closed form).
    """

    name: str
    value: float | None
    tolerance: float
    passed: bool
    bound: str = "upper"
    detail: str = ""
    scope: str = CLOSED_FORM
    routes: tuple = ()

    @staticmethod
    def upper(name: str, value: float | None, tol: float, detail: str = "", *,
              scope: str = CLOSED_FORM, routes: tuple = ()) -> "Check":
        """A check that passes when ``value <= tol`` (None or non-finite fails)."""
        ok = value is not None and bool(np.isfinite(value)) and value <= tol
        return Check(name, _num(value), float(tol), ok, "upper", detail, scope, tuple(routes))

    @staticmethod
    def lower(name: str, value: float | None, tol: float, detail: str = "", *,
              scope: str = CLOSED_FORM, routes: tuple = ()) -> "Check":
        """A check that passes when ``value >= -tol`` (None or non-finite fails)."""
        ok = value is not None and bool(np.isfinite(value)) and value >= -tol
        return Check(name, _num(value), float(tol), ok, "lower", detail, scope, tuple(routes))

    def line(self) -> str:
        flag = "PASS" if self.passed else "FAIL"
        val = "        n/a" if self.value is None else f"{self.value:11.3e}"
        op, bound = ("<=", self.tolerance) if self.bound == "upper" else (">=", -self.tolerance)
        tail = f"  {self.detail}" if self.detail else ""
        return f"{flag}  {self.name:<62s} {val} {op} {bound:9.1e}{tail}"

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "value": self.value, "tolerance": self.tolerance,
                "passed": bool(self.passed), "bound": self.bound, "detail": self.detail,
                "scope": self.scope, "routes": list(self.routes)}


def _num(v: float | None) -> float | None:
    if v is None:
        return None
    v = float(v)
    return v if np.isfinite(v) else None


def ratio(err: float, scale: float) -> float:
    """``err / scale``, or ``err`` itself when the scale is exactly zero.

    A zero scale means the reference quantity and its natural size are both
    zero (no noise reaches a weighted direction, or every weight is zero);
    the error is then an absolute number, which round-off keeps far below
    any tolerance.  Dividing by a tiny floor instead would turn a solver's
    1e-18 into a spurious FAIL.
    """
    err, scale = float(err), float(scale)
    if not np.isfinite(err) or not np.isfinite(scale):
        return float("inf")
    return err / scale if scale > 0.0 else err


def law_errors(Phi: np.ndarray, ref: np.ndarray, floor: float | None = None) -> tuple[float, float, int]:
    """Errors of u-responses against the scale of the whole law.

    Parameters
    ----------
    Phi, ref : ndarray, shape (T, m, Z)
        Responses under test and the reference.
    floor : float, optional
        Lower bound of the law's scale (see
        :func:`lqgf_opt.verify.crosscheck.law_floor`); 0 means the problem
        has no scale at all (every cost term is zero) and errors are
        absolute.  None: the scale is ``||ref||_F``.

    Returns
    -------
    total : float
        ``||Phi - ref||_F / ||ref||_F``.
    worst : float
        ``max_t ||Phi_t - ref_t||_F / (||ref||_F / sqrt(T))``: a step's
        error against the RMS step of the whole law.  It localises an error
        without magnifying round-off at a step whose gain is nearly zero.
    t : int
        The step of ``worst``.
    """
    Phi, ref = np.asarray(Phi, float), np.asarray(ref, float)
    if Phi.shape != ref.shape:
        return float("inf"), float("inf"), 0
    T = ref.shape[0]
    if T == 0:
        return 0.0, 0.0, 0
    scale = float(np.linalg.norm(ref))
    if floor is not None:
        scale = max(scale, float(floor)) if floor > 0 else 0.0
    diff = np.linalg.norm((Phi - ref).reshape(T, -1), axis=1)
    t = int(np.argmax(diff))
    return (ratio(float(np.linalg.norm(diff)), scale), ratio(float(diff[t]), scale / np.sqrt(T)), t)
