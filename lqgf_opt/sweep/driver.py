"""``run_sweep``: a spec, a store and an executor put together."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from .runner import FLUSH_S, RunSummary, run
from .spec import SweepSpec, load_spec
from .store import ResultStore
from .tasks import SweepTask, sweep_columns

__all__ = ["open_sweep_store", "run_sweep"]


def open_sweep_store(spec: SweepSpec, out: str | Path, *, restart: bool = False) -> ResultStore:
    """The store of ``spec`` in ``out``, created or reopened for resuming.

    Raises
    ------
    ValidationError
        ``out`` holds another sweep or the base file changed (unless ``restart``).
    """
    return ResultStore(out, kind="sweep", identity=spec.identity(), columns=sweep_columns(spec),
                       n_points=spec.n_points, base_sha256=spec.base_sha256,
                       base_path=str(spec.problem_path), restart=restart)


def run_sweep(spec: SweepSpec | str | Path, out: str | Path, *, workers: int | None = None,
              scheduler: str | None = None, restart: bool = False, progress: bool | None = None,
              on_rows: Callable[[int], None] | None = None, flush_seconds: float = FLUSH_S) -> RunSummary:
    """Run (or resume) a sweep and store its results in ``out``.

    Parameters
    ----------
    spec : SweepSpec or path
        A parsed spec or the path of a spec file.
    out : path
        The result folder (a Parquet dataset; see :mod:`lqgf_opt.sweep.store`).
    workers : int, optional
        Local worker processes; default every CPU.
    scheduler : str, optional
        Address of a Dask distributed scheduler; the points run there.
    restart : bool
        Discard the stored results of ``out`` first.
    progress : bool, optional
        Progress bar with ETA on stderr (default: when stderr is a terminal).
    on_rows : callable, optional
        Called with the number of finished points after each batch.
    flush_seconds : float
        Finished rows are written to ``out`` at least this often.

    Returns
    -------
    RunSummary

    Raises
    ------
    ValidationError, ProblemFileError
        A bad spec, or a store that cannot be resumed.
    MissingDependencyError
        pyarrow (extra ``sweep``), dask.distributed (extra ``dask``), or an
        extra the computations need (``cvxpy``/``casadi`` for verify).

    Examples
    --------
    >>> summary = run_sweep("sweep.toml", "sweep-out")  # doctest: +SKIP
    >>> import pyarrow.parquet as pq                     # doctest: +SKIP
    >>> df = pq.read_table("sweep-out").to_pandas()       # doctest: +SKIP
    """
    if not isinstance(spec, SweepSpec):
        spec = load_spec(spec)
    check_dependencies(spec)
    with open_sweep_store(spec, out, restart=restart) as store:
        return run(SweepTask.of(spec), store, lambda i: spec.point(i), workers=workers,
                   scheduler=scheduler, progress=progress, desc="sweep", on_rows=on_rows,
                   flush_seconds=flush_seconds)


def check_dependencies(spec: SweepSpec) -> None:
    """Fail before the first point when an extra the computations need is missing."""
    if "verify" in spec.compute:
        backend = spec.options["verify"]["backend"]
        from ..exceptions import missing_dependency

        for name, module, extra in (("cvxpy", "cvxpy", "cvxpy"), ("casadi", "casadi", "casadi")):
            if backend in (name, "all"):
                try:
                    __import__(module)
                except ImportError:
                    raise missing_dependency(module, extra) from None
