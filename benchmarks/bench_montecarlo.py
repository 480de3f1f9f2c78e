"""Monte Carlo and exact-evaluation benchmark (issue 3 targets).

Targets, robot example (T=50, H=5):
  * 10^6 closed-loop trajectories of the optimal law in <= 10 s on this 2-core
    machine (2 worker processes), peak memory <= 1.5 GB;
  * the exact evaluator <= 50 ms per policy.
Also reported: throughput in trajectory-steps/s, what bounds it (random
numbers vs the rest, measured by running the same kernel with the normal
generator replaced by a no-op), the chunk-size sweep behind the defaults and
the generic Policy-protocol loop for comparison.

Run:  python benchmarks/bench_montecarlo.py [--samples N] [--repeats R] [--workers W]
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import time
from pathlib import Path

import numpy as np

from lqgf_opt import load_problem, solve
from lqgf_opt.simulation import montecarlo as mc
from lqgf_opt.simulation.montecarlo.fast import FastLinear
from lqgf_opt.simulation.montecarlo.noise import NoisePlan
from lqgf_opt.simulation.evaluation import evaluate_linear, exact_cost
from lqgf_opt.simulation.policies import default_policy_names, linear_policy

from _timing import median_time

ROOT = Path(__file__).resolve().parent.parent


class _NoRNG:
    """Stands in for numpy.random.Generator: leaves the buffer as it is (no random numbers)."""

    def __init__(self, *args, **kwargs):
        pass

    def standard_normal(self, out=None, **kwargs):
        return out


def kernel_split(sol, blocks: int, repeats: int) -> tuple[float, float, float]:
    """ns per trajectory-step of the fast kernel with and without random-number generation."""
    plan = NoisePlan.build(sol.system, sol.forecast)
    fast = FastLinear(linear_policy("optimal", sol), plan)
    steps = blocks * mc.BLOCK * sol.system.T
    full = median_time(lambda: fast.run(1, 0, blocks, 0), repeats) / steps * 1e9
    real = np.random.Generator
    np.random.Generator = _NoRNG
    try:
        bare = median_time(lambda: fast.run(1, 0, blocks, 0), repeats) / steps * 1e9
    finally:
        np.random.Generator = real
    normals = (sum(plan.qm) + sum(plan.qf)) / sol.system.T
    return full, bare, normals


def rng_rate(repeats: int) -> float:
    """ns per normal of Generator(SFC64).standard_normal filling (28, BLOCK) buffers."""
    g = np.random.Generator(np.random.SFC64(0))
    buf = np.empty((64, 28, mc.BLOCK))

    def fill():
        for j in range(buf.shape[0]):
            g.standard_normal(out=buf[j])

    return median_time(fill, repeats) / buf.size * 1e9


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", type=int, default=1_000_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()

    robot = load_problem(ROOT / "examples" / "robot.json")
    sol = solve(robot)
    T = robot.system.T
    print(f"python {platform.python_version()}, numpy {np.__version__}, {platform.machine()}, "
          f"{os.cpu_count()} cpus, load average {os.getloadavg()[0]:.2f} (other processes share the machine)")

    # --- the headline run -------------------------------------------------------------
    N = args.samples
    res = []

    def big():
        res.append(mc.simulate(sol, "optimal", samples=N, seed=2024, workers=args.workers, progress=False))

    wall = median_time(big, args.repeats)
    r = res[-1]
    same = all(x.mean == r.mean and x.stderr == r.stderr for x in res)
    rss_self = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    rss_child = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print(f"\nrobot, optimal, N={N:,}, {args.workers} workers, chunk {r.chunk} (median of {args.repeats})")
    print(f"  wall time            {wall:8.2f} s    (target <= 10 s)")
    print(f"  throughput           {N * T / wall:8.3g} trajectory-steps/s")
    print(f"  peak RSS             parent {rss_self:.0f} MB, largest worker {rss_child:.0f} MB, "
          f"sum bound {rss_self + args.workers * rss_child:.0f} MB (target <= 1500 MB)")
    print(f"  mean {r.mean:.4f} +- {r.stderr:.4f}, J* {sol.cost.total:.4f}, "
          f"z = {r.z_score(sol.cost.total):+.2f}; repeats bit-identical: {same}")

    # --- what bounds it -----------------------------------------------------------------
    full, bare, normals = kernel_split(sol, 8, args.repeats)
    per_normal = rng_rate(args.repeats)
    print(f"\none process, chunk 8 blocks ({8 * mc.BLOCK} trajectories), {normals:.0f} normals per step:")
    print(f"  fast kernel          {full:6.0f} ns/trajectory-step ({1e9 / full:.3g} trajectory-steps/s)")
    print(f"  without RNG          {bare:6.0f} ns  -> random numbers take {full - bare:.0f} ns "
          f"({100 * (full - bare) / full:.0f} %), {(full - bare) / normals:.2f} ns per normal")
    print(f"  SFC64 ziggurat alone {per_normal:6.2f} ns per normal (x {normals:.0f} = {per_normal * normals:.0f} ns)")
    print(f"  ideal 2-process time {N * T * full * 1e-9 / 2:.2f} s; measured/ideal "
          f"{wall / (N * T * full * 1e-9 / 2):.2f}")

    # --- chunk sweep (one process) --------------------------------------------------------
    print("\nchunk sweep, one process, 65,536 trajectories:")
    for blocks in (1, 2, 4, 8, 16, 32):
        t = median_time(lambda: mc.simulate(sol, samples=65536, seed=1, chunk=blocks * mc.BLOCK,
                                            progress=False), args.repeats)
        print(f"  chunk {blocks * mc.BLOCK:6d}: {t / (65536 * T) * 1e9:6.0f} ns/trajectory-step")

    # --- generic loop -------------------------------------------------------------------
    n_gen = 65536
    tg = median_time(lambda: mc.simulate(sol, samples=n_gen, seed=1, fast=False, progress=False), args.repeats)
    tf = median_time(lambda: mc.simulate(sol, samples=n_gen, seed=1, progress=False), args.repeats)
    print(f"\ngeneric Policy loop (OnlineController), one process: {tg / (n_gen * T) * 1e9:.0f} ns/trajectory-step "
          f"= {tg / tf:.2f} x the fast path")

    # --- exact evaluator ----------------------------------------------------------------
    print("\nexact evaluator, robot (median of 20):")
    print(f"  {'policy':<14s}{'evaluate_linear':>16s}{'exact_cost':>12s}   (exact_cost includes building the policy)")
    worst = 0.0
    for name in default_policy_names(robot.forecast):
        lp = linear_policy(name, sol)
        te = median_time(lambda: evaluate_linear(lp), 20)
        tc = median_time(lambda: exact_cost(sol, name), 20)
        worst = max(worst, tc)
        print(f"  {name:<14s}{te * 1e3:13.2f} ms{tc * 1e3:9.2f} ms")
    print(f"  worst {worst * 1e3:.2f} ms (target <= 50 ms)")


if __name__ == "__main__":
    main()
