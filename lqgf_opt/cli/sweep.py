"""``lqgf sweep SPEC --out DIR``: a grid of problems, resumable, locally or on a Dask cluster."""

from __future__ import annotations

import sys


def register(sub) -> None:
    p = sub.add_parser(
        "sweep", help="run a spec's grid of problems into a resumable Parquet dataset",
        description=(
            "Run every point of a spec (a base problem file, a [grid] of dotted keys, "
            "[[points]], seeds) and store one row per point in a Parquet dataset under DIR. "
            "Run the same command again to resume an interrupted sweep: finished points are "
            "kept, none is repeated. Load the results with pyarrow.parquet.read_table(DIR)."),
        epilog="Exit status: 0 when every point succeeded (and passed verify), 1 when some point "
               "failed, 2 for a bad spec, a store that cannot be resumed, or a missing extra.",
    )
    p.add_argument("spec", metavar="SPEC", help="spec file (.toml or .json)")
    p.add_argument("--out", required=True, metavar="DIR", help="result folder (created; resumed if it exists)")
    p.add_argument("--workers", type=int, default=None, metavar="W",
                   help="local worker processes (default: every CPU)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on a Dask distributed cluster, e.g. tcp://127.0.0.1:8786 (extra 'dask')")
    p.add_argument("--restart", action="store_true",
                   help="discard the results stored in DIR (after a spec or base-file change) and start again")
    p.add_argument("--flush", type=float, default=2.0, metavar="S",
                   help="write finished points to DIR at least every S seconds (default 2)")
    p.add_argument("--dry-run", action="store_true", help="print the points and columns, run nothing")
    p.add_argument("--no-progress", action="store_true", help="never show a progress bar")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..sweep.driver import open_sweep_store, run_sweep
    from ..sweep.spec import load_spec
    from ..sweep.tasks import sweep_columns

    spec = load_spec(args.spec)
    if args.dry_run:
        cols = sweep_columns(spec)
        print(f"lqgf sweep: {args.spec}: {spec.n_points} points over {spec.problem_path.name}, "
              f"compute {', '.join(spec.compute)}")
        for i in range(min(spec.n_points, 5)):
            over, seed = spec.point(i)
            text = ", ".join(f"{k}={v!r}" for k, v in over) or "(base problem)"
            print(f"  point {i}: {text}{'' if seed is None else f', seed {seed}'}")
        if spec.n_points > 5:
            print(f"  ... {spec.n_points - 5} more")
        print("  columns: " + ", ".join(name for name, _ in cols))
        return 0
    summary = run_sweep(spec, args.out, workers=args.workers, scheduler=args.scheduler,
                        restart=args.restart, progress=False if args.no_progress else None,
                        flush_seconds=args.flush)
    where = {"dask": f"on {args.scheduler}", "local": f"on {summary.workers} local processes",
             "inline": "in this process"}[summary.executor]
    head = f"lqgf sweep: {summary.total} points in {args.out}: {summary.already} already stored, "
    if summary.computed:
        rate = summary.computed / summary.seconds if summary.seconds > 0 else float("inf")
        print(head + f"{summary.computed} computed {where} in {summary.seconds:.1f} s ({rate:.3g} points/s)")
    else:
        print(head + "nothing left to compute")
    with open_sweep_store(spec, args.out) as store:
        wanted = ["status", "error"] + (["verify_passed"] if "verify" in spec.compute else [])
        table = store.read(wanted)
    status = table.column("status").to_pylist()
    errors = [i for i, s in enumerate(status) if s != "ok"]
    failed_verify = []
    if "verify_passed" in table.column_names:
        vp = table.column("verify_passed").to_pylist()
        failed_verify = [i for i, v in enumerate(vp) if v is False]
    if errors:
        err = table.column("error").to_pylist()
        pts = table.column("point").to_pylist()
        print(f"  {len(errors)} point(s) failed (status 'error'); the first: point {pts[errors[0]]}: "
              f"{err[errors[0]]}", file=sys.stderr)
    if failed_verify:
        print(f"  {len(failed_verify)} point(s) failed verification (verify_passed false)", file=sys.stderr)
    print(f"  load: pandas.read_parquet({str(args.out)!r})")
    return 1 if errors or failed_verify else 0
