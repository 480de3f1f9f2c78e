"""Sweeps and verification campaigns: many points, a resumable Parquet store, local or Dask.

- :mod:`~lqgf_opt.sweep.spec`: the spec file (base problem, grid, points, seeds);
- :mod:`~lqgf_opt.sweep.tasks`: what a worker computes for one point;
- :mod:`~lqgf_opt.sweep.store`: the resumable Parquet dataset;
- :mod:`~lqgf_opt.sweep.runner`: local (all cores) and Dask executors;
- :mod:`~lqgf_opt.sweep.instances`, :mod:`~lqgf_opt.sweep.campaign`: random-instance
  cross-validation of the closed form against the stacked program.

pyarrow (extra ``sweep``) and dask.distributed (extra ``dask``) are imported
only when used.
"""

from .driver import run_sweep
from .runner import RunSummary
from .spec import SweepSpec, load_spec, parse_spec, problem_hash
from .store import ResultStore, read_results

__all__ = ["RunSummary", "ResultStore", "SweepSpec", "load_spec", "parse_spec", "problem_hash",
           "read_results", "run_sweep"]
