"""Cross-check of the closed form (Theorem 3.1, Eqs. 20, 21, 25) against the stacked program.

:func:`verify` solves the stacked program (CVXPY + Clarabel; CasADi +
Clarabel; CasADi + a bundled QP solver), propagates the closed loop of the
closed-form controller over the same standard-normal columns, and compares:

=====================================  =====================================  =========
check (name prefix)                    value                                  tolerance
=====================================  =====================================  =========
``cost:``                              |J_program - J*| / J*                  <= 1e-8
``law:`` ... all steps                 ||dPhi_u||_F / ||Phi_u||_F             <= 1e-6
``law:`` ... worst step                max_t ||dPhi_u,t||_F / ||Phi_u,t||_F   <= 1e-6
``N0:`` ... worst portion              ||dN0||_F / ||N0||_F                   <= 1e-6
``P:`` ... worst step                  ||dP_t||_F / ||P_t||_F                 <= 1e-6
``N0:`` ... portion columns vs probe   ||N0_zeta - G' N0 G||_F / ||.||_F      <= 1e-6
``ordering:`` P_(t+1) - N0 >= 0        min eig(P_(t+1) - N0) / ||P_(t+1)||_2  >= -1e-9
``ordering:`` N0(tau) - N0(tau-1)      min eig(N0(tau) - N0(tau')) / ||P||_2  >= -1e-9
=====================================  =====================================  =========

J*, N0 and P on the closed-form side are the Solution's own numbers (Eqs. 25,
20, 5); the law is compared through the closed loop's u-responses.  The
ordering checks use only the program's numbers.  Two checks of the closed
form against its own closed loop (cost of the loop = Eq. 25, N0 of the loop =
Eq. 20), the CasADi QP data against the vectorised assembly, and every
program route against the first one complete the table.

Relative errors divide by the norm of the closed-form quantity, floored where
that can vanish: a step's u-response by 1e-3 times the RMS step norm, N0 by
1e-3 ||P_(t+1)||_F.  The floors only matter when the quantity is at least a
thousand times smaller than its natural scale.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Iterable, Sequence

import numpy as np

from lqgf_opt.exceptions import SolverError, ValidationError
from lqgf_opt.model.problem import Problem
from lqgf_opt.closed_form.solution import Solution
from lqgf_opt.closed_form.solver import solve
from lqgf_opt.stacked import BACKENDS, StackedResult, build_structure

from .closed_loop import ClosedLoopResponses, closed_loop_responses

__all__ = ["TOLERANCES", "Check", "ProgramRecord", "VerifyReport", "verify", "compare"]

#: Tolerances of the checks (see the module docstring).
TOLERANCES = {
    "cost": 1e-8,
    "law": 1e-6,
    "N0": 1e-6,
    "P": 1e-6,
    "ordering": -1e-9,
    # the closed form against its own closed loop: both exact up to round-off
    "closed_loop_cost": 1e-9,
    "closed_loop_N0": 1e-6,
    # CasADi's QP data against the vectorised assembly: same products of the
    # same numbers, so equal up to round-off
    "qp_data": 1e-12,
    # program routes against each other: the same QP data solved to <= 1e-12
    # residuals; observed differences are <= 1e-11, far below the closed-form
    # tolerances, which these leave room under
    "route_cost": 1e-9,
    "route_law": 1e-7,
}

_STEP_FLOOR = 1e-3
_N0_FLOOR = 1e-3


@dataclass(frozen=True)
class Check:
    """One line of the verification table.

    Attributes
    ----------
    name : str
    value : float or None
        The measured number (None when it cannot be computed, e.g. a failed solve).
    tolerance : float
        Upper bound (``bound="upper"``) or lower bound (``bound="lower"``).
    passed : bool
    bound : {"upper", "lower"}
    detail : str
        Where the worst case is, or why the check failed.
    """

    name: str
    value: float | None
    tolerance: float
    passed: bool
    bound: str = "upper"
    detail: str = ""

    @staticmethod
    def upper(name: str, value: float | None, tol: float, detail: str = "") -> "Check":
        ok = value is not None and bool(np.isfinite(value)) and value <= tol
        return Check(name, _num(value), tol, ok, "upper", detail)

    @staticmethod
    def lower(name: str, value: float | None, tol: float, detail: str = "") -> "Check":
        ok = value is not None and bool(np.isfinite(value)) and value >= tol
        return Check(name, _num(value), tol, ok, "lower", detail)

    def line(self) -> str:
        flag = "PASS" if self.passed else "FAIL"
        val = "        n/a" if self.value is None else f"{self.value:11.3e}"
        op = "<=" if self.bound == "upper" else ">="
        tail = f"  {self.detail}" if self.detail else ""
        return f"{flag}  {self.name:<60s} {val} {op} {self.tolerance:8.1e}{tail}"

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "value": self.value, "tolerance": self.tolerance,
                "passed": bool(self.passed), "bound": self.bound, "detail": self.detail}


@dataclass(frozen=True)
class ProgramRecord:
    """One program route of a verification run.

    Attributes
    ----------
    backend, solver : str
    cost : float or None
        J of the program (None if the solve failed).
    status : str
        The solver's status, or ``"failed: <message>"``.
    build_s, solve_s : float or None
    iterations : int or None
    residuals : dict
    size : dict
        Unknowns, equalities, nonzeros of A_eq, columns.
    attempts : list of str
        Status of every solver attempt (the last one is the reported status).
    """

    backend: str
    solver: str
    cost: float | None
    status: str
    build_s: float | None = None
    solve_s: float | None = None
    iterations: int | None = None
    residuals: dict = field(default_factory=dict)
    size: dict = field(default_factory=dict)
    attempts: list = field(default_factory=list)

    @property
    def label(self) -> str:
        return f"{self.backend}/{self.solver}"

    @staticmethod
    def of(res: StackedResult) -> "ProgramRecord":
        rec = res.record()
        return ProgramRecord(backend=rec["backend"], solver=rec["solver"], cost=rec["cost"],
                             status=rec["status"], build_s=rec["build_s"], solve_s=rec["solve_s"],
                             iterations=rec["iterations"], residuals=rec["residuals"], size=rec["size"],
                             attempts=rec["attempts"])

    def as_dict(self) -> dict[str, Any]:
        return {"backend": self.backend, "solver": self.solver, "cost": _num(self.cost),
                "status": self.status, "build_s": _num(self.build_s), "solve_s": _num(self.solve_s),
                "iterations": self.iterations, "residuals": dict(self.residuals), "size": dict(self.size),
                "attempts": list(self.attempts)}


def _num(v: float | None) -> float | None:
    if v is None:
        return None
    v = float(v)
    return v if np.isfinite(v) else None


@dataclass(frozen=True, eq=False)
class VerifyReport:
    """Outcome of :func:`verify`.

    Attributes
    ----------
    problem : str
        Problem name.
    closed_form_cost : float
        J* from Eq. 25 (the Solution's ``cost.total``).
    closed_form_s : float
        Seconds of the closed-form solve.
    programs : list of ProgramRecord
        One record per program route (a failed route has ``cost=None`` and
        its status).
    checks : list of Check
    results : list of StackedResult
        The successful program solves (not part of the JSON).
    """

    problem: str
    closed_form_cost: float
    closed_form_s: float
    programs: list
    checks: list
    results: list = field(default_factory=list)

    @property
    def passed(self) -> bool:
        """True when every check passed (and there is at least one program)."""
        return bool(self.checks) and all(c.passed for c in self.checks)

    @property
    def failures(self) -> list[Check]:
        return [c for c in self.checks if not c.passed]

    def to_json(self) -> dict[str, Any]:
        """The object printed by ``lqgf verify --json``."""
        return {
            "problem": self.problem,
            "passed": self.passed,
            "closed_form_cost": _num(self.closed_form_cost),
            "closed_form_s": _num(self.closed_form_s),
            "programs": [p.as_dict() for p in self.programs],
            "checks": [c.as_dict() for c in self.checks],
        }

    def table(self) -> str:
        """Human-readable report: programs, then one PASS/FAIL line per check."""
        lines = [f"lqgf verify: {self.problem}",
                 f"  closed form (Eq. 25): J* = {self.closed_form_cost:.12g}"
                 f"  ({self.closed_form_s * 1e3:.1f} ms)", ""]
        lines.append(f"  {'program':<18s}{'status':<12s}{'J':>20s}{'build s':>10s}{'solve s':>10s}"
                     f"{'primal res':>12s}{'stat. res':>12s}")
        for p in self.programs:
            res = p.residuals or {}
            cost = "" if p.cost is None else f"{p.cost:.12g}"
            lines.append(
                f"  {p.label:<18s}{str(p.status)[:11]:<12s}{cost:>20s}"
                f"{_fmt(p.build_s, '.2f'):>10s}{_fmt(p.solve_s, '.2f'):>10s}"
                f"{_fmt(res.get('primal'), '.1e'):>12s}{_fmt(res.get('stationarity'), '.1e'):>12s}"
            )
        lines.append("")
        lines.extend(c.line() for c in self.checks)
        nfail = len(self.failures)
        lines.append("")
        lines.append("ALL CHECKS PASSED" if self.passed else
                     f"{nfail} CHECK(S) FAILED: the closed form and the program disagree")
        return "\n".join(lines)


def _fmt(v, spec: str) -> str:
    return "" if v is None else format(v, spec)


# ---------------------------------------------------------------------- comparisons
def _rel(a: np.ndarray, b: np.ndarray, floor: float = 0.0) -> float:
    den = max(float(np.linalg.norm(b)), floor, np.finfo(float).tiny)
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / den)


def _law_checks(label: str, Phi: np.ndarray, ref: np.ndarray, tol: float) -> list[Check]:
    T = ref.shape[0]
    total = _rel(Phi, ref)
    rms = float(np.linalg.norm(ref)) / np.sqrt(max(T, 1))
    per = np.array([_rel(Phi[t], ref[t], _STEP_FLOOR * rms) for t in range(T)])
    worst = int(np.argmax(per)) if per.size else 0
    return [
        Check.upper(f"law: {label} u-responses, all steps", total, tol),
        Check.upper(f"law: {label} u-responses, worst step",
                    float(per.max()) if per.size else 0.0, tol, f"t={worst}"),
    ]


def _portion_label(fc, j: int) -> str:
    return f"(t={int(fc.t[j])}, tau={int(fc.tau[j])})"


def _n0_check(name: str, N0: np.ndarray | None, ref: np.ndarray, P: np.ndarray, fc, tol: float) -> Check:
    if fc.K == 0:
        return Check.upper(name, 0.0, tol, "no portions declared")
    if N0 is None:
        return Check.upper(name, None, tol, "no N0 from this side")
    if np.shape(N0) != np.shape(ref):
        return Check.upper(name, None, tol, f"{len(ref)} N0 matrices for {fc.K} declared portions")
    floors = _N0_FLOOR * np.linalg.norm(P[fc.t + 1], axis=(1, 2))
    errs = np.array([_rel(N0[j], ref[j], floors[j]) for j in range(fc.K)])
    j = int(np.argmax(errs))
    return Check.upper(name, float(errs[j]), tol, _portion_label(fc, j))


def _ordering_checks(label: str, res: StackedResult, tol: float) -> list[Check]:
    fc = res.structure.forecast
    name1 = f"ordering: {label} P_(t+1) - N0 >= 0"
    name2 = f"ordering: {label} N0(tau) - N0(tau-1) >= 0"
    if res.P is None or res.N0 is None:
        return [Check.lower(name1, None, tol, "needs probes"), Check.lower(name2, None, tol, "needs probes")]
    if fc.K == 0:
        return [Check.lower(name1, 0.0, tol, "no portions declared"),
                Check.lower(name2, 0.0, tol, "no portions declared")]
    P = res.P
    scale = np.linalg.norm(P, ord=2, axis=(1, 2))
    scale = np.where(scale > 0, scale, 1.0)
    gap = np.linalg.eigvalsh(P[fc.t + 1] - res.N0)[:, 0] / scale[fc.t + 1]
    j = int(np.argmin(gap))
    out = [Check.lower(name1, float(gap[j]), tol, _portion_label(fc, j))]
    # consecutive declared reveal times of the same w_t (sorted by (t, tau))
    same = np.nonzero(fc.t[1:] == fc.t[:-1])[0]
    if same.size == 0:
        out.append(Check.lower(name2, 0.0, tol, "no w_t with two portions"))
        return out
    later, earlier = same + 1, same
    d = np.linalg.eigvalsh(res.N0[later] - res.N0[earlier])[:, 0] / scale[fc.t[later] + 1]
    i = int(np.argmin(d))
    detail = (f"t={int(fc.t[later[i]])}, tau={int(fc.tau[later[i]])} vs {int(fc.tau[earlier[i]])}")
    out.append(Check.lower(name2, float(d[i]), tol, detail))
    return out


def compare(
    res: StackedResult, sol: Solution, cl: ClosedLoopResponses, tolerances: dict | None = None
) -> list[Check]:
    """Checks of one program solve against the closed form.

    Parameters
    ----------
    res : StackedResult
        A program solve with probes (for full N0, P and the ordering checks).
    sol : Solution
        The closed-form solution under test.
    cl : ClosedLoopResponses
        Its closed loop over ``res.structure``'s columns.
    tolerances : dict, optional
        Overrides of :data:`TOLERANCES`.

    Returns
    -------
    list of Check
    """
    tol = {**TOLERANCES, **(tolerances or {})}
    label = res.label
    fc = res.structure.forecast
    # the program's responses carry the zero-mean part; known means are checked in verify/means.py
    Jstar = float(sol.cost.total) - float(sol.cost.mean)
    checks = [Check.upper(f"cost: {label} |J - J*| / J*",
                          abs(res.cost - Jstar) / max(abs(Jstar), np.finfo(float).tiny),
                          tol["cost"], f"J = {res.cost:.12g}")]
    checks += _law_checks(label, res.Phi_u, cl.Phi_u_primitive, tol["law"])
    checks.append(_n0_check(f"N0: {label} worst portion vs Eq. 20", res.N0, sol.N0, sol.P, fc, tol["N0"]))
    if res.P is None:
        checks.append(Check.upper(f"P: {label} worst step vs Riccati", None, tol["P"], "needs probes"))
    else:
        errs = np.array([_rel(res.P[t], sol.P[t]) for t in range(sol.P.shape[0])])
        t = int(np.argmax(errs))
        checks.append(Check.upper(f"P: {label} worst step vs Riccati", float(errs[t]), tol["P"], f"t={t}"))
    if res.N0 is not None and fc.K:
        st = res.structure
        errs = []
        for j in range(fc.K):
            g = st.groups_of("portion")[j]
            G = st.group_sqrt[g]
            errs.append(_rel(res.N0_zeta[j], G.T @ res.N0[j] @ G) if G.shape[1] else 0.0)
        j = int(np.argmax(errs))
        checks.append(Check.upper(f"N0: {label} portion columns vs probe", float(errs[j]), tol["N0"],
                                  _portion_label(fc, j)))
    checks += _ordering_checks(label, res, tol["ordering"])
    return checks


def _route_checks(ref: StackedResult, other: StackedResult, tol: dict) -> list[Check]:
    name = f"routes: {other.label} vs {ref.label}"
    out = [
        Check.upper(f"{name}, cost", abs(other.cost - ref.cost) / max(abs(ref.cost), np.finfo(float).tiny),
                    tol["route_cost"]),
        Check.upper(f"{name}, u-responses", _rel(other.Phi_u, ref.Phi_u), tol["route_law"]),
    ]
    if ref.N0 is not None and other.N0 is not None and ref.N0.size:
        errs = [_rel(a, b) for a, b in zip(other.N0, ref.N0)]
        out.append(Check.upper(f"{name}, N0", float(max(errs)), tol["route_law"]))
    return out


# ---------------------------------------------------------------------- driver
def _as_backends(backends: str | Iterable[str]) -> tuple[str, ...]:
    if isinstance(backends, str):
        backends = BACKENDS if backends == "all" else (backends,)
    out = tuple(backends)
    for b in out:
        if b not in BACKENDS:
            raise ValidationError(f"backend: must be one of {list(BACKENDS) + ['all']}, found {b!r}")
    if not out:
        raise ValidationError("backend: at least one backend is needed")
    return out


def verify(
    problem: Problem,
    backends: str | Sequence[str] = ("cvxpy", "casadi"),
    *,
    qp_solver: str = "piqp",
    solution: Solution | None = None,
    tolerances: dict | None = None,
) -> VerifyReport:
    """Cross-check the closed form against the stacked program on one problem.

    Parameters
    ----------
    problem : Problem
    backends : "all", "cvxpy", "casadi" or a sequence of them
        ``"cvxpy"``: CVXPY + Clarabel.  ``"casadi"``: CasADi + Clarabel and
        CasADi + ``qp_solver``.
    qp_solver : str
        Bundled CasADi QP plugin (see
        :data:`lqgf_opt.stacked.casadi_backend.QP_SOLVERS`).
    solution : Solution, optional
        The closed-form solution to check; default ``lqgf_opt.solve(problem)``.
        Pass an altered one to see the checks fail.
    tolerances : dict, optional
        Overrides of :data:`TOLERANCES`.

    Returns
    -------
    VerifyReport
        ``report.passed`` is False if any check failed, including a solver
        that did not reach an optimal status (recorded as a FAIL line).

    Raises
    ------
    ValidationError
        Unknown backend or QP solver.
    MissingDependencyError
        A backend's optional dependency is missing.

    Examples
    --------
    >>> from lqgf_opt import load_problem
    >>> rep = verify(load_problem("examples/scalar_R1.json"), "cvxpy")  # doctest: +SKIP
    >>> rep.passed  # doctest: +SKIP
    True
    """
    backends = _as_backends(backends)
    tol = {**TOLERANCES, **(tolerances or {})}
    if "casadi" in backends:
        from lqgf_opt.stacked.casadi_backend import check_solver_name

        check_solver_name(qp_solver)
    t0 = time.perf_counter()
    sol = solve(problem) if solution is None else solution
    cf_s = time.perf_counter() - t0
    st = build_structure(problem, probes=True)
    cl = closed_loop_responses(sol, st)
    # known means separate (docs/theory.md): the responses carry the zero-mean
    # part and verify/means.py checks the mean part against the stacked mean program
    Jstar = float(sol.cost.total) - float(sol.cost.mean)
    checks: list[Check] = [
        Check.upper("closed form: cost of its closed loop vs Eq. 25",
                    abs(cl.cost - Jstar) / max(abs(Jstar), np.finfo(float).tiny),
                    tol["closed_loop_cost"], f"loop J = {cl.cost:.12g}"),
        _n0_check("closed form: N0 of its closed loop vs Eq. 20", cl.N0, sol.N0, sol.P,
                  problem.forecast, tol["closed_loop_N0"]),
    ]
    programs: list[ProgramRecord] = []
    results: list[StackedResult] = []
    route_checks: list[Check] = []

    def run(backend: str, solver: str, make) -> None:
        try:
            res = make()
        except SolverError as exc:
            programs.append(ProgramRecord(backend=backend, solver=solver, cost=None,
                                          status=f"failed: {exc}"))
            route_checks.append(Check.upper(f"status: {backend}/{solver}", None, 0.0, str(exc)))
            return
        results.append(res)
        programs.append(ProgramRecord.of(res))
        route_checks.extend(compare(res, sol, cl, tol))

    for backend in backends:
        if backend == "cvxpy":
            from lqgf_opt.stacked.cvxpy_backend import solve_cvxpy

            run("cvxpy", "clarabel", lambda: solve_cvxpy(st))
        else:
            from lqgf_opt.stacked.casadi_backend import build_casadi, compare_with_structure, solve_casadi

            qp = build_casadi(st)
            diff = compare_with_structure(st, qp)
            worst = max(diff, key=diff.get)
            checks.append(Check.upper("qp data: casadi vs vectorised assembly", diff[worst],
                                      tol["qp_data"], f"worst in {worst}"))
            for name in ("clarabel", qp_solver):
                run("casadi", name, lambda name=name: solve_casadi(st, (name,), qp=qp)[0])
    checks.extend(route_checks)
    from .means import mean_checks

    checks.extend(mean_checks(problem, sol))
    for other in results[1:]:
        checks.extend(_route_checks(results[0], other, tol))
    return VerifyReport(problem=problem.name or "problem", closed_form_cost=Jstar, closed_form_s=cf_s,
                        programs=programs, checks=checks, results=results)

