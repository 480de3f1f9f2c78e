"""Stacked-program benchmark (issue 4 targets).

Targets, on this 2-core machine:

* robot example (T=50, H=5): CVXPY build plus Clarabel solve <= 10 s, peak
  memory <= 1.5 GB (peak RSS of a fresh process doing only that);
* scalar example (T=20): <= 1 s.

Also reported: the growth of build and solve time with T (25, 50, 100, robot
matrices, H=5), the ratio to the closed-form solve, the cost of the probes
(full N_0 and P), the CasADi route, the KKT polish (residuals before and
after, its seconds), Clarabel's attempts on the mass-spring-damper at
T = 80 (issue 8.2) and the size estimate against measured peak RSS.  What
bounds the speed: Clarabel's sparse LDL factorisation of the KKT system
(one factorisation, 0 IPM iterations for the equality-constrained QP), the
polish's SuperLU factorisation, and CVXPY's canonicalisation.

Run:  python benchmarks/bench_stacked.py [--repeats 3] [--skip-memory]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from lqgf_opt import Forecast, LQGSystem, Problem, load_problem, solve
from lqgf_opt.model.problem import parse_problem
from lqgf_opt.stacked import build_structure, estimate_size, solve_route
from lqgf_opt.stacked.size import measure_peak_memory
from lqgf_opt.stacked.casadi_backend import solve_casadi
from lqgf_opt.stacked.clarabel_qp import solve_clarabel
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
hwm = [int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmHWM:")]
# VmHWM is this process's own peak; ru_maxrss can carry the parent's across fork + exec
print(dt, (hwm[0] if hwm else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) / 1024.0)
"""


def peak_rss(path: Path, probes: bool) -> tuple[float, float]:
    """(seconds, peak RSS in MB) of a fresh process: import, build, solve."""
    out = subprocess.run([sys.executable, "-c", _CHILD, str(path), "1" if probes else "0"],
                         capture_output=True, text=True, check=True).stdout.split()
    return float(out[0]), float(out[1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--skip-memory", action="store_true", help="skip the estimate-vs-RSS table")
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

    polish_table()
    attempts_at_80()
    if not args.skip_memory:
        memory_table()
    print("\nALL TARGETS MET" if ok else "\nTARGET MISSED")


def msd(T: int, R: float = 0.1) -> Problem:
    d = json.loads((EXAMPLES / "mass_spring_damper.json").read_text())
    d["horizon"], d["system"]["R"] = T, R
    return parse_problem(d)


def polish_table() -> None:
    print("\nKKT polish (program rows, relative residuals; one run each)")
    print(f"  {'case':<22s} {'route':<16s} {'stationarity before':>20s} {'after':>9s} {'primal after':>13s} "
          f"{'steps':>6s} {'polish s':>9s} {'solve s':>8s}")
    for name, prob in [("msd T=30 R=0.1", msd(30)), ("msd T=30 R=0.01", msd(30, 0.01)),
                       ("robot T=50 probes", load_problem(EXAMPLES / "robot.json"))]:
        st = build_structure(prob, probes=name.endswith("probes"))
        for route in ("cvxpy/clarabel", "casadi/clarabel", "casadi/piqp"):
            r = solve_route(st, route)
            p = r.stats["polish"]
            print(f"  {name:<22s} {route:<16s} {p['before']['stationarity']:20.1e} {p['after']['stationarity']:9.1e} "
                  f"{p['after']['primal']:13.1e} {p['steps']:6d} {p['total_s']:9.2f} {r.solve_s:8.2f}")


def attempts_at_80() -> None:
    """Clarabel on the T = 80 program: the attempt plan, and the old first attempt under the watch."""
    import clarabel
    import scipy.sparse as sp

    from lqgf_opt.stacked.clarabel_qp import CLARABEL_TOLERANCES, DivergenceWatch, clarabel_settings

    print("\nmass-spring-damper T=80 with probes (issue 8.2), structure data, Clarabel")
    st = build_structure(msd(80), probes=True)
    data = st.conic()
    t0 = time.perf_counter()
    sol = solve_clarabel(data)
    print(f"  attempt plan (default regularisation first): {time.perf_counter() - t0:6.1f} s, "
          f"attempts {list(sol.attempts)}, {sol.iterations} iterations")
    for scaled in (True, False):
        d = data if scaled else data.scaled(1.0)
        settings = clarabel_settings(**{**CLARABEL_TOLERANCES, "static_regularization_constant": 1e-12})
        solver = clarabel.DefaultSolver(sp.csc_matrix(sp.triu(d.P * d.scale)), d.q * d.scale, d.A, d.b,
                                        [clarabel.ZeroConeT(d.shape[0])], settings)
        watch = DivergenceWatch(None, "bench", time.perf_counter(), 1, 2)
        solver.set_termination_callback(watch)
        t0 = time.perf_counter()
        out = solver.solve()
        print(f"  regularisation 1e-12, {'scaled  ' if scaled else 'unscaled'} objective, watched: "
              f"{time.perf_counter() - t0:6.1f} s, {out.status}, {out.iterations} iterations"
              f"{'; ' + watch.diverged if watch.diverged else ''}")


def memory_table() -> None:
    print("\nsize estimate vs measured peak RSS (fresh process: build, solve, polish; probes)")
    print(f"  {'problem':<10s} {'T':>4s} {'layer':<7s} {'unknowns':>10s} {'estimate MB':>12s} "
          f"{'peak RSS MB':>12s} {'ratio':>6s}")
    for file, T in [("mass_spring_damper.json", 20), ("mass_spring_damper.json", 60),
                    ("mass_spring_damper.json", 100), ("robot.json", 20), ("robot.json", 40)]:
        d = json.loads((EXAMPLES / file).read_text())
        d["horizon"] = T
        nz = estimate_size(parse_problem(d), probes=True).unknowns
        for layer in ("cvxpy", "casadi"):
            est, rss = measure_peak_memory(d, layer)
            print(f"  {file.split('.')[0][:10]:<10s} {T:4d} {layer:<7s} {nz:10,d} {est / 1e6:12.0f} "
                  f"{rss / 1e6:12.0f} {est / rss:6.2f}")


if __name__ == "__main__":
    main()
