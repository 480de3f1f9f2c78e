""":func:`simulate`: validate the arguments, plan the chunks, run them, combine the statistics."""

from __future__ import annotations

import os
import sys
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from ...exceptions import ValidationError, missing_dependency
from ...model._validate import check_int
from ...model.forecast import Forecast
from ...model.problem import Problem, as_problem
from ...model.system import LQGSystem
from ..policies import check_linear_policy, parse_policy_name, resolve_policy, reveal_schedule_of
from .chunk import run_chunk
from .fast import FastLinear
from .noise import BLOCK, NoisePlan
from .parallel import run_parallel
from .result import MonteCarloResult, combine

if TYPE_CHECKING:
    from ...closed_form.solution import Solution

__all__ = ["simulate", "available_cores", "CHUNK_BYTES", "MAX_CHUNK_BLOCKS", "PROGRESS_MIN_STEPS"]

#: Default memory budget of one chunk's arrays, in bytes (approximate).
CHUNK_BYTES = 8 * 2**20

#: Default upper bound on the blocks of one chunk (larger chunks gain nothing, see
#: benchmarks/bench_montecarlo.py).
MAX_CHUNK_BLOCKS = 16

#: Runs of at least this many trajectory-steps show a progress bar on a terminal.
PROGRESS_MIN_STEPS = 5_000_000


def _source(source: Any) -> tuple[LQGSystem, Forecast, "Solution | None"]:
    from ...closed_form.solution import Solution

    if isinstance(source, Solution):
        return source.system, source.forecast, source
    pair = (isinstance(source, tuple) and len(source) == 2 and isinstance(source[0], LQGSystem)
            and isinstance(source[1], Forecast))
    if pair or isinstance(source, Problem):
        prob = as_problem(*source, caller="simulate") if pair else source
        return prob.system, prob.forecast, None
    raise ValidationError(
        f"source: expected a Problem, a Solution or a (LQGSystem, Forecast) pair, found {type(source).__name__}"
    )


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity; ``os.cpu_count()`` where unknown).

    Returns
    -------
    int
        At least 1.

    Examples
    --------
    >>> available_cores() >= 1
    True
    """
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # no affinity API on this platform (macOS, Windows)
        return max(1, os.cpu_count() or 1)


def _chunk_blocks(plan: NoisePlan, depth_truth: int, depth_view: int, nblocks: int, workers: int) -> int:
    """Default blocks per chunk: what fits :data:`CHUNK_BYTES`, at most :data:`MAX_CHUNK_BLOCKS`,
    and small enough to give every worker several chunks."""
    n, k, m = plan.n, plan.k, plan.m
    floats = ((plan.T + 2) + (depth_truth + depth_view) * n + 2 * max(plan.qf) + max(plan.qm)
              + 10 * (n + m + k))
    cb = max(1, min(MAX_CHUNK_BLOCKS, CHUNK_BYTES // (8 * floats * BLOCK)))
    if workers > 1:
        cb = min(cb, max(1, -(-nblocks // (4 * workers))))
    return cb


def simulate(
    source: "Problem | Solution | tuple[LQGSystem, Forecast]",
    policy: Any = "optimal",
    *,
    samples: int,
    seed: int | None = None,
    chunk: int | None = None,
    workers: "int | str" = 1,
    record: int = 0,
    progress: bool | None = None,
    fast: bool = True,
    start_method: str | None = None,
) -> MonteCarloResult:
    """Simulate N closed-loop trajectories of the true system under a policy.

    Parameters
    ----------
    source : Problem, Solution or (LQGSystem, Forecast)
        The problem.  A Solution avoids re-solving for built-in policies.
    policy : str, LinearPolicy or Policy, default "optimal"
        A built-in name (see :mod:`lqgf_opt.simulation.policies`), a LinearPolicy, or any
        object implementing the Policy protocol.
    samples : int
        N >= 1.
    seed : int, optional
        Non-negative seed; None draws fresh entropy (reported in the result).
    chunk : int, optional
        Trajectories simulated together, rounded up to whole blocks of
        :data:`BLOCK`; default: as many blocks as fit :data:`CHUNK_BYTES`.
        Does not change the result.
    workers : int or "auto", default 1
        Worker processes; ``"auto"`` is :func:`available_cores` (the
        default of ``lqgf simulate``).  Does not change the result.  The
        result's ``workers`` is the number actually used (at most the number
        of chunks).
    record : int, default 0
        Record states, inputs and estimates of the first ``record`` samples.
    progress : bool, optional
        Show a tqdm progress bar on stderr.  Default: only when stderr is a
        terminal and the run has at least :data:`PROGRESS_MIN_STEPS`
        trajectory-steps.
    fast : bool, default True
        Use the vectorised path for linear policies.  The generic path calls
        ``reset``/``step`` of the runnable policy instead; the batch passed to
        ``reset`` is a whole number of blocks, so it can exceed N.
    start_method : str, optional
        multiprocessing start method of the workers; default Python's
        (``"fork"`` on Linux before Python 3.14: fast start, nothing pickled).
        With ``"spawn"`` or ``"forkserver"`` the policy must be picklable, a
        script must guard its entry point with ``if __name__ == "__main__":``,
        and the workers' BLAS threads default to 1 (OPENBLAS_NUM_THREADS etc.,
        unless set).  Forked workers inherit the parent's BLAS threading; for
        large systems set OPENBLAS_NUM_THREADS=1 before starting Python.

    Returns
    -------
    MonteCarloResult

    Raises
    ------
    ValidationError
        samples < 1, a bad seed/chunk/workers/record, an unknown policy name,
        a bad reveal schedule, a non-picklable policy with workers > 1, or a
        non-finite input from the policy.
    DimensionError
        The policy returned u of the wrong shape (the message names the step).
    MissingDependencyError
        ``progress=True`` without tqdm.

    Examples
    --------
    >>> from lqgf_opt import LQGSystem, Forecast, Problem, solve
    >>> prob = Problem(LQGSystem.create(1, 1, 1, 1, 1, 1, 1, horizon=20),
    ...                Forecast.window(1, horizon=20, H=3, gamma=0.5, alpha=1.0))
    >>> res = simulate(prob, "truncated-1", samples=10000, seed=7, record=2)
    >>> res.samples, res.path, res.trajectories.u.shape
    (10000, 'fast', (2, 20, 1))
    >>> from lqgf_opt.simulation.evaluation import exact_cost
    >>> abs(res.z_score(exact_cost(prob, "truncated-1").total)) < 4
    True
    """
    samples = check_int(samples, "samples", 1)
    workers = available_cores() if workers == "auto" else check_int(workers, "workers", 1)
    record = check_int(record, "record", 0)
    if record > samples:
        raise ValidationError(f"record: cannot exceed samples={samples}, found {record}")
    if seed is None:
        seed = int(np.random.SeedSequence().entropy)
    seed = check_int(seed, "seed", 0)
    system, forecast, solution = _source(source)
    if solution is None and isinstance(policy, str):
        from ...closed_form.solver import solve

        parse_policy_name(policy)  # a bad name fails before the solve
        solution = solve(system, forecast)
    name, runnable, linear = resolve_policy(policy, solution, runnable=not fast)
    if linear is not None:
        check_linear_policy(linear, system, forecast)
    plan = NoisePlan.build(system, forecast)
    if fast and linear is not None:
        schedule = np.array(linear.schedule)
        payload = {"kind": "fast", "fast": FastLinear(linear, plan)}
        path = "fast"
    else:
        if runnable is None:
            runnable = resolve_policy(policy, solution)[1]
        schedule = reveal_schedule_of(runnable, forecast, f"policy {name!r}")
        payload = {"kind": "generic", "policy": runnable, "name": name}
        path = "generic"
    payload.update(plan=plan, schedule=schedule, seed=seed, samples=samples, record=record)
    anticipative = bool(np.any(schedule < forecast.tau))

    nblocks = -(-samples // BLOCK)
    if chunk is None:
        draw = np.zeros_like(forecast.tau) if anticipative else forecast.tau
        dt = int(np.max(forecast.t - draw)) + 1 if forecast.K else 1
        dv = int(np.max(forecast.t - schedule)) + 1 if forecast.K else 1
        cb = _chunk_blocks(plan, dt, dv, nblocks, workers)
    else:
        cb = -(-check_int(chunk, "chunk", 1) // BLOCK)
    tasks = [(b0, min(cb, nblocks - b0)) for b0 in range(0, nblocks, cb)]

    show = progress
    if show is None:
        show = samples * system.T >= PROGRESS_MIN_STEPS and sys.stderr.isatty()
    bar = None
    if show:
        try:
            from tqdm import tqdm
        except ImportError:
            if progress:
                raise missing_dependency("tqdm", "progress") from None
        else:
            bar = tqdm(total=samples, unit="traj", desc=f"simulate {name}", file=sys.stderr, leave=False)

    t0 = time.perf_counter()
    results: list[dict] = []
    workers = min(workers, len(tasks))
    try:
        if workers == 1:
            for b0, nb in tasks:
                results.append(run_chunk(payload, b0, nb))
                if bar is not None:
                    bar.update(min(samples, (b0 + nb) * BLOCK) - b0 * BLOCK)
        else:
            results = run_parallel(payload, tasks, workers, samples, bar, name, start_method)
    finally:
        if bar is not None:
            bar.close()
    elapsed = time.perf_counter() - t0
    return combine(results, name, samples, seed, anticipative, path, cb * BLOCK,
                    workers, elapsed, system.T, record)
