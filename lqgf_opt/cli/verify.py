"""``lqgf verify FILE [--backend cvxpy|casadi|all] [--qp-solver NAME] [--json]``.

Cross-checks the closed form against the independent stacked program and
prints one PASS/FAIL line per check; the exit status is 1 if any check
fails (2 for bad input or a missing optional dependency).
"""

from __future__ import annotations

from ._common import add_problem_argument, print_json, read_problem

def _qp_solvers() -> list[str]:
    """Bundled CasADi QP plugins offered on the command line (casadi is not imported)."""
    from ..stacked.casadi_backend import QP_SOLVERS

    return sorted(QP_SOLVERS)


def register(sub) -> None:
    p = sub.add_parser(
        "verify", help="cross-check the closed form against the stacked convex program",
        description=("Solve the problem as one convex program over causal linear policies "
                     "(CVXPY + Clarabel; CasADi + Clarabel and a bundled CasADi QP solver) "
                     "and compare cost, optimal law, N0 and the ordering N0 <= P with the "
                     "closed form. Exit status 1 if any check fails."),
    )
    add_problem_argument(p)
    p.add_argument("--backend", choices=["cvxpy", "casadi", "all"], default="all",
                   help="modelling layer(s) to run (default: all)")
    p.add_argument("--qp-solver", choices=_qp_solvers(), default="piqp",
                   help="bundled CasADi QP solver of the casadi backend (default: piqp)")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object: closed_form_cost, programs, checks")
    p.set_defaults(func=run)


def run(args) -> int:
    from lqgf_opt.verify import crosscheck

    problem = read_problem(args.file)
    if problem.stationary:
        from .stationary import refuse_verify

        return refuse_verify(problem)
    report = crosscheck.verify(problem, args.backend, qp_solver=args.qp_solver)
    if args.json:
        print_json(report.to_json())
    else:
        print(report.table())
    return 0 if report.passed else 1
