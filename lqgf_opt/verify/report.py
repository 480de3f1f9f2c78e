"""The outcome of ``lqgf verify``: program records, checks, verdict, table and JSON."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lqgf_opt.stacked import StackedResult

from .attribution import Attribution
from .checks import Check

__all__ = ["ProgramRecord", "VerifyReport"]


def _num(v: float | None) -> float | None:
    if v is None:
        return None
    v = float(v)
    return v if np.isfinite(v) else None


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


@dataclass(frozen=True, eq=False)
class VerifyReport:
    """Outcome of :func:`lqgf_opt.verify.verify`.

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
    attribution : Attribution
        The verdict (see :mod:`lqgf_opt.verify.attribution`).
    tolerances : dict
        The tolerances used.
    results : list of StackedResult
        The successful program solves (not part of the JSON).
    """

    problem: str
    closed_form_cost: float
    closed_form_s: float
    programs: list
    checks: list
    attribution: Attribution
    tolerances: dict = field(default_factory=dict)
    results: list = field(default_factory=list)

    @property
    def passed(self) -> bool:
        """True when every check passed (and at least one route ran)."""
        return self.attribution.verdict == "verified"

    @property
    def verdict(self) -> str:
        return self.attribution.verdict

    @property
    def exit_status(self) -> int:
        """0 verified; 1 the closed form fails (or inconclusive); 3 a solver failed only."""
        return self.attribution.exit_status

    @property
    def failures(self) -> list[Check]:
        return [c for c in self.checks if not c.passed]

    def check(self, name: str) -> Check:
        """The check of this exact name (KeyError if there is none)."""
        for c in self.checks:
            if c.name == name:
                return c
        raise KeyError(name)

    def to_json(self) -> dict[str, Any]:
        """The object printed by ``lqgf verify --json``."""
        return {
            "problem": self.problem,
            "passed": self.passed,
            "verdict": self.verdict,
            "exit_status": self.exit_status,
            "message": self.attribution.message,
            "verified_by": list(self.attribution.consensus),
            "inaccurate": list(self.attribution.inaccurate),
            "closed_form_cost": _num(self.closed_form_cost),
            "closed_form_s": _num(self.closed_form_s),
            "tolerances": dict(self.tolerances),
            "programs": [p.as_dict() for p in self.programs],
            "checks": [c.as_dict() for c in self.checks],
        }

    def table(self) -> str:
        """Human-readable report: programs, then one PASS/FAIL line per check, then the verdict."""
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
        lines.append("")
        nfail = len(self.failures)
        head = {"verified": "VERIFIED", "solver": "SOLVER FAILURE", "closed form": "FAIL",
                "inconclusive": "FAIL", "no route": "NOT VERIFIED"}[self.verdict]
        if self.verdict == "verified":
            lines.append("ALL CHECKS PASSED")
        else:
            msg = self.attribution.message
            msg = msg[len("SOLVER FAILURE: "):] if msg.startswith("SOLVER FAILURE: ") else msg
            lines.append(f"{head}: {nfail} check(s) failed: {msg}")
        return "\n".join(lines)


def _fmt(v, spec: str) -> str:
    return "" if v is None else format(v, spec)
