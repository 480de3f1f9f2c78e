"""Who is wrong when checks fail: the closed form, or one of the solvers.

The parties are the closed form and the program routes (``backend/solver``).
Two parties *agree* when every check between them passes:

* the closed form and route r: every check of scope ``route`` on r (cost,
  law, N0, P, classical, value, orderings in r's numbers, r's solve status)
  and every ``program`` check on r's data (CasADi's QP data);
* routes r and s: every check of scope ``pair`` on (r, s).

A *consensus* is a set of parties that agree pairwise.  Its weight counts
the closed form once and each distinct solver once (``cvxpy/clarabel`` and
``casadi/clarabel`` run the same solver on the same QP data, so together
they are one piece of evidence, not two).  The consensus of largest weight
decides, if it is unique:

``verified``
    every check passed.
``solver``
    the closed form is in the winning consensus together with at least one
    route, and every closed-form check passed: the routes outside it are
    inaccurate (or failed to solve).  Their numbers are not used: the
    theorem is verified only by the routes inside.
``closed form``
    a closed-form check failed (its own closed loop, the controllers, the
    forecast invariants, the value identity), or routes of at least two
    distinct solvers agree among themselves and not with the closed form.
``inconclusive``
    anything else: e.g. one solver only, disagreeing with the closed form,
    or no two parties agree.  Treated as a FAIL: nothing was verified.
``no route``
    no route solved at all and the closed-form checks passed.

:data:`EXIT_STATUS` maps these to the exit status of ``lqgf verify``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import combinations
from typing import Sequence

from .checks import CLOSED_FORM, PAIR, PROGRAM, ROUTE, Check

__all__ = ["Attribution", "attribute", "EXIT_STATUS"]

#: Exit status of ``lqgf verify`` per verdict (2 is reserved for bad input).
EXIT_STATUS = {"verified": 0, "closed form": 1, "inconclusive": 1, "solver": 3, "no route": 3}

_CF = "closed form"


@dataclass(frozen=True)
class Attribution:
    """Verdict of a verification run.

    Attributes
    ----------
    verdict : str
        One of the keys of :data:`EXIT_STATUS`.
    message : str
        One sentence for the report.
    consensus : tuple of str
        The routes that agree with the closed form (verified by them).
    inaccurate : tuple of str
        Routes blamed as inaccurate (verdict ``solver``).
    """

    verdict: str
    message: str
    consensus: tuple = ()
    inaccurate: tuple = field(default_factory=tuple)

    @property
    def exit_status(self) -> int:
        return EXIT_STATUS[self.verdict]


def _solver(label: str) -> str:
    return label.split("/", 1)[1] if "/" in label else label


def _weight(parties: Sequence[str]) -> int:
    routes = [p for p in parties if p != _CF]
    return len({_solver(r) for r in routes}) + (1 if _CF in parties else 0)


def attribute(checks: Sequence[Check], routes: Sequence[str]) -> Attribution:
    """Attribute the failed checks of a run (see the module docstring).

    Parameters
    ----------
    checks : sequence of Check
    routes : sequence of str
        Every route that was attempted (solved or not), in run order.

    Returns
    -------
    Attribution

    Examples
    --------
    >>> from lqgf_opt.verify.checks import Check
    >>> ok = [Check.upper("cost: a/x", 0.0, 1.0, scope="route", routes=("a/x",))]
    >>> attribute(ok, ["a/x"]).verdict
    'verified'
    """
    routes = list(dict.fromkeys(routes))
    failed = [c for c in checks if not c.passed]
    if not failed:
        if routes:
            return Attribution("verified", "ALL CHECKS PASSED", tuple(routes))
        return Attribution("no route", "no program route was run: nothing was verified")
    cf_fail = [c for c in failed if c.scope == CLOSED_FORM]
    bad_route = {r for c in failed if c.scope in (ROUTE, PROGRAM) for r in c.routes}
    bad_pair = {frozenset(c.routes) for c in failed if c.scope == PAIR}

    def agree(a: str, b: str) -> bool:
        if _CF in (a, b):
            other = b if a == _CF else a
            return other not in bad_route
        return frozenset((a, b)) not in bad_pair

    unsolved = _unsolved(checks)
    if cf_fail:
        names = ", ".join(c.name for c in cf_fail[:3]) + (" ..." if len(cf_fail) > 3 else "")
        return Attribution("closed form", f"the closed form fails its own checks ({names})")
    solved = [r for r in routes if r not in unsolved]
    if not solved:
        return Attribution("no route", "no program route solved: nothing was verified "
                           "(the closed form's own checks passed)")
    # the best consensus with and without the closed form, ranked by (weight, size)
    best: dict[bool, list] = {True: [], False: []}
    for size in range(len(solved) + 1, 0, -1):
        for sub in combinations([_CF] + solved, size):
            if all(agree(a, b) for a, b in combinations(sub, 2)):
                best[_CF in sub].append(((_weight(sub), len(sub)), sub))
    top = {k: max(v, key=lambda e: e[0]) if v else ((0, 0), ()) for k, v in best.items()}
    (w_cf, _), cf_group = top[True]
    (w_no, _), other = top[False]
    if w_cf > w_no and len(cf_group) > 1:
        ties = [sub for key, sub in best[True] if key == top[True][0]]
        if len(ties) == 1:
            good = tuple(r for r in routes if r in cf_group)
            bad = tuple(r for r in routes if r not in cf_group)
            what = ", ".join(f"{r} {'is inaccurate' if r not in unsolved else _why(checks, r)}" for r in bad)
            return Attribution("solver", f"SOLVER FAILURE: {what}; the closed form is verified by "
                               f"{', '.join(good)} only", good, bad)
    if w_no > w_cf and w_no >= 2:
        group = ", ".join(r for r in routes if r in other)
        return Attribution("closed form", f"the closed form disagrees with the program: {group} agree "
                           "among themselves and not with it")
    return Attribution("inconclusive", "the closed form and the program disagree and the disagreement "
                       "cannot be attributed (" + _describe(routes, solved) + "); nothing was verified")


def _why(checks: Sequence[Check], route: str) -> str:
    for c in checks:
        if c.name.startswith("status: ") and route in c.routes and not c.passed:
            what = c.name[len("status: "):].replace(route, "").strip()
            return f"did not solve{' the ' + what if what else ''}"
    return "did not solve"


def _unsolved(checks: Sequence[Check]) -> set:
    return {r for c in checks if c.name.startswith("status: ") and not c.passed for r in c.routes}


def _describe(routes: Sequence[str], solved: Sequence[str]) -> str:
    if len({_solver(r) for r in solved}) < 2:
        return "only one solver ran; add one with --solver"
    return "no two of " + ", ".join(["the closed form", *solved]) + " agree"
