"""``lqgf evaluate FILE [--policy NAME ...] [--json]``: exact expected cost of linear policies."""

from __future__ import annotations

from ..simulation.evaluation import evaluate_policies
from ..simulation.policies import BUILTIN_POLICIES, default_policy_names
from ..closed_form.solver import solve
from ._common import add_problem_argument, print_json, read_problem


def register(sub) -> None:
    p = sub.add_parser(
        "evaluate", help="exact expected cost of policies (no sampling)",
        description="Exact expected cost of each policy by covariance propagation of the joint "
                    "state (x, x-hat and the forecasts handed in but not yet applied).",
    )
    add_problem_argument(p)
    p.add_argument("--policy", action="extend", nargs="+", default=None, metavar="NAME",
                   help="policies to evaluate (repeatable): " + ", ".join(BUILTIN_POLICIES)
                        + "; default: all of them, truncated-1 .. truncated-<max lookahead>")
    p.add_argument("--no-progress", action="store_true",
                   help="never show a progress bar (default: on a terminal, for long evaluations)")
    p.add_argument("--json", action="store_true", help="print one JSON object mapping policy name to cost")
    p.set_defaults(func=run)


def run(args) -> int:
    problem = read_problem(args.file)
    sol = solve(problem)
    names = args.policy if args.policy else default_policy_names(sol.forecast)
    costs = evaluate_policies(sol, names, progress=False if args.no_progress else None)
    if args.json:
        print_json({name: c.total for name, c in costs.items()})
        return 0
    title = problem.name or args.file
    opt = sol.cost.total
    lines = [f"lqgf evaluate: {title}  (exact expected cost; J* = {opt:.10g})",
             f"  {'policy':<16s}{'cost':>18s}{'cost - J*':>16s}{'vs J*':>10s}"]
    for name, c in costs.items():
        rel = 100.0 * (c.total - opt) / opt if opt else float("nan")
        flag = "  (clairvoyant bound)" if c.anticipative else ""
        lines.append(f"  {name:<16s}{c.total:>18.10g}{c.total - opt:>16.6g}{rel:>9.3f}%{flag}")
    total = {name: c.total for name, c in costs.items()}
    if {"classical", "filter-only", "optimal"} <= set(total):
        rows = [("value of the forecast", "classical - optimal", total["classical"] - total["optimal"]),
                ("  in the filter", "classical - filter-only", total["classical"] - total["filter-only"]),
                ("  in the feedforward", "filter-only - optimal", total["filter-only"] - total["optimal"])]
        prev, prev_name, h = total["filter-only"], "filter-only", 1
        while f"truncated-{h}" in total:
            cur = total[f"truncated-{h}"]
            rows.append((f"  lookahead step {h}", f"{prev_name} - truncated-{h}", prev - cur))
            prev, prev_name, h = cur, f"truncated-{h}", h + 1
        lines.append("")
        for label, how, val in rows:
            lines.append(f"  {label:<24s}{how:<30s}{val:>14.8g}")
    print("\n".join(lines))
    return 0
