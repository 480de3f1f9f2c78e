"""Sweep and campaign benchmark (issue 11 targets).

Targets:

- 10,000 closed-form robot points (compute = solve) in <= 60 s on a 2-core
  machine, with the store's overhead per point;
- a campaign of 200 small random instances (T <= 12, every program route) in
  <= 10 minutes;
- throughput locally and through a two-worker Dask LocalCluster.

Run:  python benchmarks/bench_sweep.py [--points 10000] [--instances 200] [--no-dask] [--no-campaign]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from lqgf_opt import parse_problem, solve
from lqgf_opt.sweep import read_results, run_sweep
from lqgf_opt.sweep.campaign import run_campaign
from lqgf_opt.sweep.runner import default_workers
from lqgf_opt.sweep.spec import apply_overrides, problem_hash
from lqgf_opt.sweep.store import ResultStore

from _timing import median_time

ROOT = Path(__file__).resolve().parent.parent


def robot_spec(folder: Path, points: int) -> Path:
    """A robot grid of about ``points`` points: gamma x alpha x H (H = 1..5, the paper's range)."""
    n_h, n_a = 5, 10
    n_g = max(1, points // (n_h * n_a))
    spec = {"problem": str(ROOT / "examples" / "robot.json"), "compute": ["solve"],
            "grid": {"forecast.gamma": [float(g) for g in np.linspace(0.0, 1.0, n_g)],
                     "forecast.alpha": [float(a) for a in np.geomspace(0.25, 4.0, n_a)],
                     "forecast.H": list(range(1, n_h + 1))}}
    path = folder / "robot_sweep.json"
    path.write_text(json.dumps(spec))
    return path


def cpu_seconds() -> float:
    """CPU time of this process and of its finished children (the local workers)."""
    import resource

    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def median_cpu(fn, repeats: int) -> float:
    """Median CPU seconds of ``fn()``: on a loaded machine the wall clock of a
    millisecond call mostly measures the wait for a core."""
    times = []
    for _ in range(repeats):
        t0 = time.process_time()
        fn()
        times.append(time.process_time() - t0)
    return statistics.median(times)


def per_point_costs() -> dict[str, tuple[float, float]]:
    """What one point costs in the worker, piece by piece: (wall, CPU) medians in seconds."""
    base = json.loads((ROOT / "examples" / "robot.json").read_text())
    over = [("forecast.gamma", 0.3), ("forecast.alpha", 2.0), ("forecast.H", 5)]
    data = apply_overrides(base, over)
    pieces = {
        "overrides": lambda: apply_overrides(base, over),
        "hash": lambda: problem_hash(data),
        "parse": lambda: parse_problem(data),
        "solve": lambda: solve(parse_problem(data)),   # a fresh problem, as in a sweep (minus parse below)
    }
    out = {k: (median_time(f, 200), median_cpu(f, 200)) for k, f in pieces.items()}
    out["solve"] = (out["solve"][0] - out["parse"][0], out["solve"][1] - out["parse"][1])
    return out


def store_overhead(tmp: Path, rows: list[dict], columns, chunk: int) -> tuple[float, int]:
    """Seconds per row to write ``rows`` to a fresh store in files of ``chunk`` rows."""
    with ResultStore(tmp, kind="sweep", identity={"bench": chunk}, columns=columns,
                     n_points=len(rows)) as store:
        t0 = time.perf_counter()
        for i in range(0, len(rows), chunk):
            store.write(rows[i:i + chunk])
        dt = time.perf_counter() - t0
    return dt / len(rows), -(-len(rows) // chunk)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--points", type=int, default=10_000)
    ap.add_argument("--dask-points", type=int, default=10_000)
    ap.add_argument("--instances", type=int, default=200)
    ap.add_argument("--no-dask", action="store_true")
    ap.add_argument("--no-campaign", action="store_true")
    args = ap.parse_args()

    print(f"bench_sweep: {platform.python_version()}, {default_workers()} CPUs, {platform.machine()}; "
          "NOTE: timings on a shared machine (other jobs running), so they are noisy upper bounds")
    pieces = per_point_costs()
    print("\nper-point work inside a worker (medians of 200 runs, ms):")
    print(f"  {'':<10s}{'wall':>8s}{'CPU':>8s}")
    for k, (w, c) in pieces.items():
        print(f"  {k:<10s}{1e3 * w:8.3f}{1e3 * c:8.3f}")
    total_cpu = sum(c for _, c in pieces.values())
    print(f"  {'sum':<10s}{1e3 * sum(w for w, _ in pieces.values()):8.3f}{1e3 * total_cpu:8.3f}  -> "
          f"{default_workers() / total_cpu:,.0f} points/s on {default_workers()} idle cores")

    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        spec = robot_spec(tmp, args.points)
        t0, c0 = time.perf_counter(), cpu_seconds()
        s = run_sweep(spec, tmp / "local", progress=False)
        wall, cpu = time.perf_counter() - t0, cpu_seconds() - c0
        table = read_results(tmp / "local")
        n = table.num_rows
        secs = table.column("seconds").to_numpy()
        ok = table.column("status").to_pylist().count("ok")
        print(f"\nrobot sweep, compute = solve, {n} points ({ok} ok), local, {s.workers} processes:")
        print(f"  wall {wall:.1f} s (target <= 60 s), {n / wall:,.0f} points/s; run loop {s.seconds:.1f} s")
        print(f"  CPU (client + workers) {cpu:.1f} s = {1e3 * cpu / n:.2f} ms per point -> "
              f"{cpu / s.workers:.1f} s for these points on {s.workers} idle cores")
        print(f"  per point in the worker: median {1e3 * np.median(secs):.2f} ms, "
              f"sum {secs.sum():.1f} s over {s.workers} processes "
              f"(parallel efficiency {secs.sum() / (s.workers * s.seconds):.0%})")
        print(f"  store: {s.files} part files, {s.write_seconds:.2f} s writing = "
              f"{1e6 * s.write_seconds / n:.1f} us per point ({s.write_seconds / s.seconds:.1%} of the run)")
        rows = table.to_pylist()
        from lqgf_opt.sweep.tasks import sweep_columns
        from lqgf_opt.sweep.spec import load_spec

        cols = sweep_columns(load_spec(spec))
        for chunk in (100, 1000, 5000):
            per, files = store_overhead(tmp / f"store{chunk}", rows, cols, chunk)
            print(f"  store alone, {chunk:>5d} rows per file ({files} files): {1e6 * per:6.1f} us per point")
        t0 = time.perf_counter()
        again = run_sweep(spec, tmp / "local", progress=False)
        print(f"  resume of the finished sweep (reads the store, computes {again.computed}): "
              f"{time.perf_counter() - t0:.2f} s")

        if not args.no_dask:
            import distributed

            dspec = robot_spec(tmp / "..", args.dask_points) if args.dask_points != args.points else spec
            t0 = time.perf_counter()
            cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                               host="127.0.0.1", dashboard_address=":0", silence_logs=40)
            start = time.perf_counter() - t0
            try:
                t0 = time.perf_counter()
                d = run_sweep(dspec, tmp / "dask", scheduler=cluster.scheduler_address, progress=False)
                dwall = time.perf_counter() - t0
            finally:
                cluster.close()
            dt = read_results(tmp / "dask")
            same = dt.drop(["seconds"]).equals(table.drop(["seconds"])) if dspec == spec else None
            print(f"\nsame sweep on a two-worker LocalCluster ({start:.1f} s to start it):")
            print(f"  wall {dwall:.1f} s, {dt.num_rows / dwall:,.0f} points/s "
                  f"(local: {n / wall:,.0f} points/s); bit-identical to local: {same}")

        if not args.no_campaign:
            t0 = time.perf_counter()
            rep = run_campaign(args.instances, 0, tmp / "campaign", max_T=12, backend="all", progress=False)
            cwall = time.perf_counter() - t0
            sm = rep.summary
            print(f"\ncampaign, {args.instances} instances, T <= 12, backends cvxpy + casadi (clarabel, piqp), "
                  f"{rep.run.workers} processes:")
            print(f"  wall {cwall:.1f} s (target <= 600 s), {args.instances / cwall:.2f} instances/s, "
                  f"median {sm['run']['seconds_per_instance_median']:.2f} s per instance in a worker")
            print(f"  {sm['passed']} passed, {sm['failed']} failed; worst cost {sm['worst']['verify_cost']['value']}, "
                  f"law {sm['worst']['verify_law']['value']}, N0 {sm['worst']['verify_n0']['value']}")
    print(f"\nwhat bounds the speed: CPU per point is parse + solve ({1e3 * total_cpu:.1f} ms here, "
          f"{1e3 * cpu / n:.1f} ms per point over the whole run including the client), and the workers "
          f"ran at {secs.sum() / (s.workers * s.seconds):.0%} parallel efficiency; the store cost "
          f"{1e6 * s.write_seconds / n:.0f} us per point in the run ({s.files} flushes; fsync on a shared disk) "
          "and about 10-30 us per point alone at >= 1000 rows per file. On a loaded machine the wall "
          "clock is set by the share of the cores the workers get, not by the sweep.")


if __name__ == "__main__":
    main()
