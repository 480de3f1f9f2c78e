"""``lqgf reproduce [--out DIR] [--quick]``: the paper's figures, claims and errata."""

from __future__ import annotations

import tempfile
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser(
        "reproduce", help="regenerate the paper's figures, check its claims, list its errata",
        description="Regenerate every figure of the paper, check every claim with numbers and "
                    "write REPORT.md and claims.json. Exit status 1 if any claim FAILs, 2 for "
                    "bad options or an output folder that cannot be written.")
    p.add_argument("--out", default="reproduction", metavar="DIR", help="output folder (default: reproduction)")
    p.add_argument("--quick", action="store_true", help="smaller Monte Carlo runs, for CI (under 2 minutes)")
    p.add_argument("--workers", type=int, default=2, metavar="N",
                   help="Monte Carlo worker processes (results do not depend on it; default 2)")
    p.set_defaults(func=run)


def prepare_output_dir(out: str | Path) -> Path:
    """Create ``out`` if needed and prove it is a writable folder, before any work starts.

    Raises
    ------
    OutputError
        ``out`` (or one of its parents) is a file, cannot be created, or is
        not writable.  Writability is tested by creating a file, since
        permission bits do not stop root and say nothing of read-only mounts.
    """
    from ..exceptions import OutputError

    path = Path(out)
    for parent in (path, *path.parents):
        if parent.exists() and not parent.is_dir():
            what = "is a file, not a folder" if parent == path else f"cannot be created: {parent} is a file"
            raise OutputError(f"--out: {path} {what}")
        if parent.exists():
            break
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"--out: cannot create {path} ({exc.strerror or exc})") from None
    try:
        with tempfile.NamedTemporaryFile(dir=path, prefix=".lqgf-write-test-"):
            pass
    except OSError as exc:
        raise OutputError(f"--out: cannot write into {path} ({exc.strerror or exc})") from None
    return path


def run(args) -> int:
    from ..exceptions import OutputError, ValidationError

    if args.workers < 1:
        raise ValidationError(f"--workers: must be at least 1, found {args.workers}")
    try:
        from lqgf_opt.paper.reproduce import reproduce
    except ModuleNotFoundError as exc:  # installed without the verification package
        raise ValidationError(f"the verification package is not importable ({exc})") from None
    out = prepare_output_dir(args.out)
    try:
        rep = reproduce(out, quick=args.quick, workers=args.workers)
    except OSError as exc:  # e.g. the disk filled up while writing the figures
        where = f" ({exc.filename})" if exc.filename else ""
        raise OutputError(f"--out: writing into {out} failed: {exc.strerror or exc}{where}") from None
    npass = sum(c.passed for c in rep.claims)
    print(f"{npass}/{len(rep.claims)} claims PASS; figures, claims.json and REPORT.md in {rep.out}")
    for c in rep.claims:
        if not c.passed:
            print(f"FAIL {c.id}: {c.error.splitlines()[0] if c.error else c.measured}")
    return 0 if rep.passed else 1
