"""``lqgf campaign --instances N --seed S --out DIR``: the closed form against the program on random instances."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser(
        "campaign", help="cross-validate the closed form against the stacked program on random instances",
        description=(
            "Draw N seeded random instances (LTI and LTV, singular and partly singular V, singular Q "
            "and X, tilde-W = 0, rank-deficient portions, every forecast model), solve each in closed "
            "form and by the stacked convex program, and report the worst cost, law and N0 agreement "
            "with histograms. Failing instances are saved as problem files in DIR/failures. "
            "Resumable like lqgf sweep (results in DIR/results)."),
        epilog="Exit status: 0 when every instance passed, 1 when some failed, 2 for bad arguments.",
    )
    p.add_argument("--instances", type=int, required=True, metavar="N", help="number of instances")
    p.add_argument("--seed", type=int, required=True, metavar="S", help="campaign seed >= 0")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--max-T", type=int, default=12, metavar="T", help="largest horizon drawn (default 12)")
    p.add_argument("--backend", choices=["cvxpy", "casadi", "all"], default="all",
                   help="program route(s), as for lqgf verify (default: all)")
    p.add_argument("--qp-solver", default="piqp", metavar="NAME",
                   help="bundled CasADi QP solver of the casadi backend (default: piqp)")
    p.add_argument("--workers", type=int, default=None, metavar="W",
                   help="local worker processes (default: every CPU)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS", help="run on a Dask distributed cluster")
    p.add_argument("--restart", action="store_true", help="discard the results stored in DIR and start again")
    p.add_argument("--inject-error", type=float, default=0.0, metavar="EPS",
                   help="self-test: perturb the closed-form answer of every even instance by the relative "
                        "amount EPS before the comparison; the campaign must report and save them")
    p.add_argument("--inject-target", choices=["cost", "law"], default="cost",
                   help="what --inject-error perturbs: J* (cost) or the feedback gain K_0 (law)")
    p.add_argument("--no-progress", action="store_true", help="never show a progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..sweep.campaign import run_campaign

    rep = run_campaign(args.instances, args.seed, args.out, max_T=args.max_T, backend=args.backend,
                       qp_solver=args.qp_solver, workers=args.workers, scheduler=args.scheduler,
                       restart=args.restart, progress=False if args.no_progress else None,
                       inject=args.inject_error, inject_target=args.inject_target)
    print(rep.text())
    print("")
    print(f"  {args.out}/REPORT.md, summary.json" + (", agreement.png" if rep.plot else
                                                     " (install lqgf-opt[plot] for agreement.png)")
          + f"; {rep.run.computed} computed in {rep.run.seconds:.1f} s, {rep.run.already} already stored")
    return 0 if rep.passed else 1
