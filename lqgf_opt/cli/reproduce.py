"""``lqgf reproduce [--out DIR] [--quick]``: the paper's figures, claims and errata."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser(
        "reproduce", help="regenerate the paper's figures, check its claims, list its errata",
        description="Regenerate every figure of the paper, check every claim with numbers and "
                    "write REPORT.md and claims.json. Exit status 1 if any claim FAILs.")
    p.add_argument("--out", default="reproduction", metavar="DIR", help="output folder (default: reproduction)")
    p.add_argument("--quick", action="store_true", help="smaller Monte Carlo runs, for CI (under 2 minutes)")
    p.add_argument("--workers", type=int, default=2, metavar="N",
                   help="Monte Carlo worker processes (results do not depend on it; default 2)")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..exceptions import ValidationError

    if args.workers < 1:
        raise ValidationError(f"--workers: must be at least 1, found {args.workers}")
    try:
        from lqgf_opt.paper.reproduce import reproduce
    except ModuleNotFoundError as exc:  # installed without the verification package
        raise ValidationError(f"the verification package is not importable ({exc})") from None
    rep = reproduce(args.out, quick=args.quick, workers=args.workers)
    npass = sum(c.passed for c in rep.claims)
    print(f"{npass}/{len(rep.claims)} claims PASS; figures, claims.json and REPORT.md in {rep.out}")
    for c in rep.claims:
        if not c.passed:
            print(f"FAIL {c.id}: {c.error.splitlines()[0] if c.error else c.measured}")
    return 0 if rep.passed else 1
