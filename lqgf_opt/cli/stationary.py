"""The stationary (``"horizon": "infinite"``) branch of ``lqgf solve``, ``evaluate`` and ``simulate``.

The subcommand modules hand a stationary problem to these functions; every
cost printed here is an average per step.
"""

from __future__ import annotations

import math

import numpy as np

from ..closed_form.solver import solve
from ..exceptions import ValidationError
from ._format import align_points, column_decimals, number_column, percent_column, table
from ._common import print_json


def _title(problem, source: str) -> str:
    return problem.name or source or "problem"


# ---------------------------------------------------------------------- solve
def run_solve(args, problem, fields=None) -> int:
    sol = solve(problem)
    if args.json or fields is not None:
        print_json(sol.to_json(fields))
        return 0
    print(solve_summary(problem, sol, args.file))
    return 0


def solve_summary(problem, sol, source: str = "") -> str:
    s, fc, c = sol.system, sol.forecast, sol.cost
    lines = [f"lqgf solve: {_title(problem, source)}",
             f"  horizon infinite (stationary), n={s.n}, m={s.m}, k={s.k}"]
    params = ", ".join(f"{k}={v}" for k, v in fc.params.items() if k != "W")
    lags = fc.lags.tolist()
    lines.append(f"  forecast: {fc.model}{' (' + params + ')' if params else ''}, lags {lags}")
    lines.append("")
    lines.append("  cost per step")
    rows = [("per-step J* total", c.total), ("J_lqr", c.lqr), ("J_est", c.est),
            ("forecast part of J_lqr", c.forecast), ("classical (no forecast)", c.classical),
            ("value of forecast", c.value), ("  from feedforward", c.value_control),
            ("  from the filter", c.value_filter)]
    labels = [name for name, _ in rows]
    cells = [x.strip() for x in number_column([val for _, val in rows], digits=10)]
    if c.classical > 0:  # the base of every "saving" in the CLI: the classical cost
        labels.append("saving vs classical")
        cells.append(f"{100.0 * c.value / c.classical:.3f}%")
    for name, cell in zip(labels, align_points(cells)):
        lines.append(f"    {name:<26s}{cell}".rstrip())
    lines.append("")
    lines.append(f"  spectral radius of A + BK {sol.control_radius:.6g}, of A(I - LC) {sol.filter_radius:.6g}")
    with np.printoptions(precision=5, suppress=True, linewidth=100):
        lines.append("  P =")
        lines.extend("    " + row for row in str(sol.P).splitlines())
        lines.append("  K =")
        lines.extend("    " + row for row in str(sol.K).splitlines())
    if fc.K:
        lines.append("")
        lines.append("  lag   Tr((P - N_0) hat-W)")
        for lag, cell in zip(lags, number_column(np.asarray(sol.savings).tolist(), digits=6)):
            lines.append(f"    {lag:<5d} {cell}")
    return "\n".join(lines)


# ---------------------------------------------------------------------- evaluate
def run_evaluate(args, problem) -> int:
    from ..simulation.stationary import default_stationary_policies, exact_per_step

    sol = solve(problem)
    names = args.policy if args.policy else default_stationary_policies(sol)
    costs = {}
    for name in names:
        res = exact_per_step(sol, name)
        costs[res.policy] = res
    if args.json:
        print_json({name: c.per_step for name, c in costs.items()})
        return 0
    opt, base = sol.cost.per_step, sol.cost.classical
    lines = [f"lqgf evaluate: {_title(problem, args.file)}  (exact per-step cost, stationary; "
             f"J* per step = {opt:.10g}, classical = {base:.10g})"]
    names = list(costs)
    vals = [costs[n].per_step for n in names]
    nan = float("nan")
    lines += table(
        ["policy", "per step", "- J*", "above J*", "saving vs classical"],
        [names, number_column(vals, 10),
         number_column([v - opt for v in vals], 10, decimals=column_decimals(vals, 10)),
         percent_column([100.0 * (v - opt) / opt if opt else nan for v in vals]),
         percent_column([100.0 * (base - v) / base if base else nan for v in vals])],
    )
    lines.append("  above J* = (cost - J*) / J*; saving vs classical = (classical - cost) / classical")
    lines.append("  (stationary covariance of the closed loop from its discrete Lyapunov equation)")
    print("\n".join(lines))
    return 0


# ---------------------------------------------------------------------- simulate
def add_simulate_arguments(p) -> None:
    """Options of ``lqgf simulate`` that only a stationary problem uses."""
    g = p.add_argument_group("stationary problems (\"horizon\": \"infinite\"): --samples is the "
                             "number of measured steps per replica")
    g.add_argument("--burn-in", type=int, default=None, metavar="B",
                   help="steps discarded per replica (default: until rho(closed loop)^(2B) <= 1e-8)")
    g.add_argument("--batches", type=int, default=20, metavar="NB",
                   help="batches per replica for the batch-means standard error (default 20)")
    g.add_argument("--replicas", type=int, default=32, metavar="R",
                   help="independent loops simulated together (default 32)")


def run_simulate(args, problem) -> int:
    from ..simulation.stationary import exact_per_step, simulate_stationary

    if getattr(args, "record", 0):
        raise ValidationError("--record: a stationary simulation records no trajectories")
    unused = [flag for flag, used in (("--workers", getattr(args, "workers", 1) not in (1, "auto")),
                                      ("--chunk", getattr(args, "chunk", None) is not None),
                                      ("--generic", getattr(args, "generic", False))) if used]
    if unused:
        raise ValidationError(f"{', '.join(unused)}: not used by a stationary simulation (it runs "
                              "--replicas loops together in one process, through the online controller)")
    sol = solve(problem)
    steps = args.samples
    replicas = getattr(args, "replicas", 32)
    if isinstance(steps, int) and isinstance(replicas, int) and steps * replicas > 10**9:
        raise ValidationError(f"--samples {steps} x --replicas {replicas}: more than 10^9 simulated "
                              "steps; the largest that fits in a reasonable time is 10^9 in total")
    res = simulate_stationary(sol, args.policy, steps=steps, burn_in=getattr(args, "burn_in", None),
                              batches=getattr(args, "batches", 20), replicas=replicas, seed=args.seed,
                              progress=False if args.no_progress else None)
    exact = exact_per_step(sol, res.policy).per_step
    if args.json:
        out = res.to_json()
        out["problem"] = problem.name or args.file
        out["horizon"] = "infinite"
        out["exact"] = exact
        z = res.z_score(exact)
        out["z"] = z if math.isfinite(z) else None
        out["optimal"] = sol.cost.per_step
        print_json(out)
        return 0
    lines = [f"lqgf simulate: {_title(problem, args.file)}  (stationary, policy {res.policy}, seed {res.seed})",
             f"  {res.replicas} replicas x {res.steps} measured steps after a burn-in of {res.burn_in} steps",
             f"  standard error by batch means: {res.batches} batches of {res.batch_length} steps per "
             f"replica (lag-1 correlation of batch means {res.batch_lag1:+.3f})"]
    mean, se, lo, hi, ex, opt = number_column(
        [res.mean, res.stderr, res.ci95[0], res.ci95[1], exact, sol.cost.per_step], digits=8)
    finite = math.isfinite(res.stderr) and res.stderr > 0
    rows = [("per-step cost", f" {mean}"), ("standard error", f" {se}" if finite else " n/a"),
            ("95% CI", f"[{lo}, {hi.strip()}]" if finite else " n/a"),
            ("exact per-step cost", f" {ex}" + (f"  (mean - exact = {res.z_score(exact):+.2f} SE)" if finite else "")),
            ("J* per step", f" {opt}")]
    for name, val in rows:
        lines.append(f"  {name:<22s}{val}".rstrip())
    lines.append(f"  {res.elapsed_s:.2f} s")
    print("\n".join(lines))
    return 0


# ---------------------------------------------------------------------- verify
def refuse_verify(problem) -> int:
    """The stacked program is finite: say what to run instead."""
    raise ValidationError(
        "lqgf verify: the stacked program is a finite-horizon program and this problem is "
        "stationary (\"horizon\": \"infinite\"); verify a finite horizon of it (set \"horizon\" to "
        "e.g. 50: its per-step average in the middle converges to the stationary cost, see "
        "docs/theory.md §12), or check the stationary solution with `lqgf evaluate` (Lyapunov) and "
        "`lqgf simulate`")
