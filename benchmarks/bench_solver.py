"""Closed-form solver benchmark (issue 2 targets).

Targets: robot example (T=50, H=5) solve <= 2 ms median; T=10,000, H=10 with
the robot matrices <= 0.5 s and <= 200 MB; cost linear in T*H (ratio of
T=10,000 to T=5,000 near 2).  Run:  python benchmarks/bench_solver.py
"""

from __future__ import annotations

import argparse
import platform
import statistics
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

from lqgf_opt import Forecast, LQGSystem, load_problem, solve
from lqgf_opt.closed_form.coupling import coupling
from lqgf_opt.closed_form.kalman import covariance_recursions, filter_member, kalman_covariances
from lqgf_opt.closed_form.riccati import dual_member, riccati

from _timing import median_time

ROOT = Path(__file__).resolve().parent.parent


def peak_mb(fn) -> float:
    tracemalloc.start()
    fn()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak / 2**20


def long_problem(robot, T: int, H: int, time_varying: bool = False):
    s0 = robot.system
    A = s0.A[0]
    if time_varying:
        rng = np.random.default_rng(0)
        A = [A + 1e-3 * rng.standard_normal(A.shape) for _ in range(T)]
    s = LQGSystem.create(A, s0.B[0], s0.C[0], s0.Q[0], s0.R[0], s0.X, s0.V[0], horizon=T)
    return s, Forecast.window(robot.forecast.total[0], horizon=T, H=H, gamma=0.5, alpha=1.0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--processes", type=int, default=5,
                    help="fresh processes for the robot timing (the per-process median varies)")
    ap.add_argument("--robot-only", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    robot = load_problem(ROOT / "examples" / "robot.json")
    s, f = robot.system, robot.forecast
    solve(robot)  # warm-up
    if args.robot_only:
        print(median_time(lambda: solve(robot), args.repeats))
        return
    print(f"python {platform.python_version()}, numpy {np.__version__}, {platform.machine()}")
    per_process = sorted(
        float(subprocess.run([sys.executable, __file__, "--robot-only", "--repeats", str(args.repeats)],
                             capture_output=True, text=True, check=True).stdout)
        for _ in range(args.processes))
    print(f"robot T=50 H=5: median of {args.processes} fresh processes "
          f"{statistics.median(per_process) * 1e3:.3f} ms (per-process medians "
          + ", ".join(f"{v * 1e3:.2f}" for v in per_process) + " ms; target <= 2 ms)")
    t_robot = median_time(lambda: solve(robot), args.repeats)
    r = riccati(s)
    members = lambda: [dual_member(s), filter_member(s.A, s.C, s.V, s.X, f.unforecast),
                       filter_member(s.A, s.C, s.V, s.X, f.total)]
    parts = {
        "Riccati + both filters (one loop)": median_time(
            lambda: covariance_recursions(members(), definite=[True, False, False]), args.repeats),
        "coupling / N0 / feedforward": median_time(
            lambda: coupling(r.P, r.Acl, r.Lam, r.F, f.t, f.tau), args.repeats),
        "(riccati alone)": median_time(lambda: riccati(s), args.repeats),
        "(both filters alone)": median_time(
            lambda: kalman_covariances(s.A, s.C, s.V, s.X, f.unforecast, f.total), args.repeats),
    }
    print(f"this process: solve median {t_robot * 1e3:.3f} ms, of which")
    for name, val in parts.items():
        print(f"    {name:<36s}{val * 1e3:8.3f} ms")

    res = {}
    for tv in (False, True):
        for T in (5000, 10000):
            sT, fT = long_problem(robot, T, 10, tv)
            solve(sT, fT)
            res[(tv, T)] = median_time(lambda: solve(sT, fT), 5)
        label = "time-varying A" if tv else "time-invariant"
        sT, fT = long_problem(robot, 10000, 10, tv)
        mem = peak_mb(lambda: solve(sT, fT))
        ratio = res[(tv, 10000)] / res[(tv, 5000)]
        print(f"{label}: T=5000 {res[(tv, 5000)]:.3f} s, T=10000 {res[(tv, 10000)]:.3f} s "
              f"(target <= 0.5 s), ratio {ratio:.2f}, peak traced memory {mem:.0f} MB (target <= 200 MB)")
        if not tv:
            kal = median_time(lambda: kalman_covariances(sT.A, sT.C, sT.V, sT.X, fT.unforecast, fT.total), 5)
            full = median_time(lambda: kalman_covariances(
                sT.A, sT.C, sT.V, sT.X, fT.unforecast, fT.total, shortcut=False), 3)
            print(f"    T=10000 filters with exact cycle shortcut {kal:.3f} s, without {full:.3f} s")


if __name__ == "__main__":
    main()
