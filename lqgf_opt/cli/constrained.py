"""The subcommands on a problem file with ``constraints``: the stacked program is the solver.

Exit status: 0 solved, 3 infeasible (the message names the constraints in
Clarabel's infeasibility certificate and no solution is printed), 4 any
other failed solve (the message gives the solver status), 2 bad input.
"""

from __future__ import annotations

import sys

import numpy as np

from ..exceptions import InfeasibleError, SolverError

__all__ = ["EXIT_INFEASIBLE", "EXIT_FAILED", "solve_or_exit", "run_solve", "verify_or_exit", "summary",
           "steps_text"]

EXIT_INFEASIBLE = 3
EXIT_FAILED = 4


def _fail(message: str, code: int) -> int:
    print(f"lqgf: error: {message}", file=sys.stderr)
    return code


def solve_or_exit(problem, backend: str = "cvxpy"):
    """(solution, 0) or (None, exit status) after printing the failure on stderr."""
    from ..constrained import solve_constrained

    try:
        return solve_constrained(problem, backend=backend), 0
    except InfeasibleError as exc:
        return None, _fail(str(exc), EXIT_INFEASIBLE)
    except SolverError as exc:
        return None, _fail(str(exc), EXIT_FAILED)


def steps_text(steps) -> str:
    """``0-49`` style text of a step list."""
    steps = list(steps)
    if not steps:
        return "none"
    out, start, prev = [], steps[0], steps[0]
    for s in steps[1:] + [None]:
        if s is not None and s == prev + 1:
            prev = s
            continue
        out.append(str(start) if start == prev else f"{start}-{prev}")
        if s is not None:
            start = prev = s
    return ",".join(out)


def run_solve(args, problem) -> int:
    from ._common import print_json

    sol, code = solve_or_exit(problem, getattr(args, "backend", None) or "cvxpy")
    if sol is None:
        return code
    if args.json:
        print_json(sol.to_json())
    else:
        print(summary(problem, sol, args.file))
    return 0


def verify_or_exit(args, problem) -> int:
    """``lqgf verify`` on a constrained file: 0 all PASS, 1 a FAIL, 3 infeasible."""
    from ..verify.constrained import verify_constrained
    from ._common import print_json

    try:
        report = verify_constrained(problem, args.backend, progress=not args.json)
    except InfeasibleError as exc:
        return _fail(str(exc), EXIT_INFEASIBLE)
    if args.json:
        print_json(report.to_json())
    else:
        print(report.table())
    return 0 if report.passed else 1


def summary(problem, sol, source: str = "") -> str:
    from ..constrained import describe_constraint

    s = problem.system
    c = sol.cost
    lines = [f"lqgf solve: {problem.name or source or 'problem'} (constrained)",
             f"  horizon T={s.T}, n={s.n}, m={s.m}, k={s.k}; {len(problem.constraint_specs)} declared "
             f"constraint(s), {len(problem.constraints)} after expanding boxes",
             f"  route: stacked program ({sol.solver['name']}), status {sol.status}",
             f"  policy: {sol.policy_class}", "",
             "  cost",
             f"    {'J_c (constrained)':<28s}{c.total:>16.8g}",
             f"    {'  of which the mean':<28s}{c.mean:>16.8g}",
             f"    {'J* without constraints':<28s}{c.unconstrained:>16.8g}",
             f"    {'price of the constraints':<28s}{c.price:>16.8g}", "",
             "  constraints (probabilities are exact, from the policy's Gaussian closed loop)"]
    for vals, steps in zip(sol.exact.values, sol.steps):
        con = vals.constraint
        active = [st["step"] for st in steps if st["active"]]
        head = f"    {describe_constraint(con)}, steps {steps_text(con.steps)}"
        lines.append(head)
        if con.type == "chance":
            k = int(np.argmax(vals.probability))
            split = ""
            if con.origin is not None:
                o = con.origin
                split = (f" (box risk {o['declared_risk']:g} split '{o['split']}' over {o['sides']} sides)")
            lines.append(f"      risk {con.risk:.6g}{split}; max violation probability "
                         f"{vals.probability[k]:.6g} at step {con.steps[k]}; active at "
                         f"{len(active)} step(s): {steps_text(active)}")
        else:
            dual = steps[0]["dual"] if steps else None
            lines.append(f"      value {vals.value:.8g} <= budget {con.budget:.8g}; "
                         f"{'active' if active else 'slack'}"
                         + ("" if dual is None else f", dJ/dbudget = {-dual:.4g}"))
    sv = sol.solver
    r = sv["kkt_residuals"]
    lines += ["", f"  solver: {sv['name']}, {sv['iterations']} iterations, build {sv['build_s']:.2f} s, "
              f"solve {sv['solve_s']:.2f} s; {sv['size']['unknowns']} unknowns, "
              f"{sv['size']['cones']} cones",
              "  KKT residuals: " + ", ".join(f"{k} {v:.2g}" for k, v in r.items() if v is not None)]
    return "\n".join(lines)
