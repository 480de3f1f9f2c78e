"""Stacked-program benchmark (issue 4 targets).

Targets, on this 2-core machine:

* robot example (T=50, H=5): CVXPY build plus Clarabel solve <= 10 s, peak
  memory <= 1.5 GB (peak RSS of a fresh process doing only that);
* scalar example (T=20): <= 1 s.

Also reported: the growth of build and solve time with T (25, 50, 100, robot
matrices, H=5), the ratio to the closed-form solve, the cost of the probes
(full N_0 and P), and the CasADi route.  What bounds the speed: Clarabel's
sparse LDL factorisation of the KKT system (one factorisation, 0 IPM
iterations for the equality-constrained QP) and CVXPY's canonicalisation.

Run:  python benchmarks/bench_stacked.py [--repeats 3]
"""

from __future__ import annotations

import argparse
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from lqgf_opt import Forecast, LQGSystem, Problem, load_problem, solve
from lqgf_opt.stacked import build_structure
from lqgf_opt.stacked.casadi_backend import solve_casadi
from lqgf_opt.stacked.cvxpy_backend import solve_cvxpy

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"


def robot_of_horizon(T: int) -> Problem:
    base = load_problem(EXAMPLES / "robot.json")
    s0 = base.system
    s = LQGSystem.create(s0.A[0], s0.B[0], s0.C[0], s0.Q[0], s0.R[0], s0.X, s0.V[0], horizon=T)
    fc = Forecast.window(base.forecast.total[0], horizon=T, H=5, gamma=0.5, alpha=1.0)
    return Problem(s, fc, name=f"robot T={T}")


def run_cvxpy(problem: Problem, probes: bool):
    """Build (structure + CVXPY) and solve once; returns (total s, result)."""
    t0 = time.perf_counter()
    st = build_structure(problem, probes=probes)
    res = solve_cvxpy(st)
    return time.perf_counter() - t0, res


def medians(problem: Problem, probes: bool, repeats: int) -> dict:
    runs = [run_cvxpy(problem, probes) for _ in range(repeats)]
    res = runs[-1][1]
    J = solve(problem).cost.total
    return {
        "total": statistics.median(r[0] for r in runs),
        "build": statistics.median(r[1].build_s for r in runs),
        "solve": statistics.median(r[1].solve_s for r in runs),
        "unknowns": res.stats["unknowns"], "nnz_A": res.stats["nnz_A"],
        "relerr": abs(res.cost - J) / J,
    }


def closed_form_median(problem: Problem, repeats: int = 50) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        solve(problem)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


_CHILD = """
import resource, sys, time
from lqgf_opt import load_problem
from lqgf_opt.stacked import build_structure
from lqgf_opt.stacked.cvxpy_backend import solve_cvxpy
probes = sys.argv[2] == '1'
t0 = time.perf_counter()
res = solve_cvxpy(build_structure(load_problem(sys.argv[1]), probes=probes))
dt = time.perf_counter() - t0
print(dt, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)
"""


def peak_rss(path: Path, probes: bool) -> tuple[float, float]:
    """(seconds, peak RSS in MB) of a fresh process: import, build, solve."""
    out = subprocess.run([sys.executable, "-c", _CHILD, str(path), "1" if probes else "0"],
                         capture_output=True, text=True, check=True).stdout.split()
    return float(out[0]), float(out[1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    import casadi
    import clarabel
    import cvxpy

    print(f"python {platform.python_version()}, numpy {np.__version__}, cvxpy {cvxpy.__version__}, "
          f"clarabel {clarabel.__version__}, casadi {casadi.__version__}, {platform.machine()}")
    print(f"medians of {args.repeats} runs; times in seconds\n")

    robot = load_problem(EXAMPLES / "robot.json")
    scalar = load_problem(EXAMPLES / "scalar_R1.json")
    ok = True
    print("targets (CVXPY build + Clarabel solve, default program without probes)")
    for name, prob, path, limit in [("scalar T=20", scalar, EXAMPLES / "scalar_R1.json", 1.0),
                                    ("robot T=50, H=5", robot, EXAMPLES / "robot.json", 10.0)]:
        for probes in (False, True):
            m = medians(prob, probes, args.repeats)
            wall, rss = peak_rss(path, probes)
            tag = "probes" if probes else "plain "
            verdict = "PASS" if m["total"] <= limit else "FAIL"
            mem_ok = rss <= 1536.0
            if not probes:
                ok &= m["total"] <= limit and mem_ok
            print(f"  {name:<16s} {tag} build {m['build']:6.2f} solve {m['solve']:6.2f} "
                  f"total {m['total']:6.2f} (<= {limit:g}: {verdict}) | fresh process {wall:5.2f} s, "
                  f"peak RSS {rss:6.0f} MB (<= 1536: {'PASS' if mem_ok else 'FAIL'}) | "
                  f"unknowns {m['unknowns']:,}, nnz(A) {m['nnz_A']:,}, |dJ|/J {m['relerr']:.1e}")

    print("\ngrowth with T (robot matrices, H=5, CVXPY + Clarabel, plain)")
    print(f"  {'T':>5s} {'unknowns':>10s} {'nnz(A)':>10s} {'build':>7s} {'solve':>7s} {'total':>7s} "
          f"{'closed form':>12s} {'ratio':>8s}")
    prev = None
    for T in (25, 50, 100):
        prob = robot_of_horizon(T)
        m = medians(prob, False, args.repeats)
        cf = closed_form_median(prob)
        ratio = m["total"] / cf
        grow = "" if prev is None else f"  x{m['total'] / prev:.2f} vs T/2"
        print(f"  {T:5d} {m['unknowns']:10,d} {m['nnz_A']:10,d} {m['build']:7.2f} {m['solve']:7.2f} "
              f"{m['total']:7.2f} {cf * 1e3:9.2f} ms {ratio:8.0f}{grow}")
        prev = m["total"]

    print("\nCasADi route, robot T=50 with probes (one run)")
    st = build_structure(robot, probes=True)
    t0 = time.perf_counter()
    results = solve_casadi(st, ("clarabel", "piqp"))
    total = time.perf_counter() - t0
    J = solve(robot).cost.total
    for r in results:
        print(f"  {r.label:<16s} build {r.build_s:6.2f} (shared) solve {r.solve_s:6.2f}  "
              f"|dJ|/J {abs(r.cost - J) / J:.1e}  primal res {r.residuals['primal']:.1e}")
    print(f"  total {total:.2f}")
    print("\nALL TARGETS MET" if ok else "\nTARGET MISSED")


if __name__ == "__main__":
    main()
