"""Exact-evaluation benchmark at long horizons (issue 8, item 3).

Target: every default policy of the robot problem (Sec. IV-B, H = 5) evaluated
exactly at T = 2000 within 10 s (``lqgf evaluate``: optimal, classical,
filter-only, truncated-1..5, earliest).

The dense evaluator propagates the joint covariance of [x, x-hat, the d_i
handed in and not yet applied]; its cost per step grows with the number of
such d_i, which is the lookahead for causal policies but the whole remaining
horizon for ``earliest`` (O(T^4) in total, plus T^2/2 explicit gains).  The
``earliest`` bound is evaluated in adjoint form instead (O(T), see
lqgf_opt/simulation/evaluation/adjoint.py); the dense route is timed at small
T for the comparison.  What bounds the others: one (2n + nH)-sized covariance
update per step, i.e. numpy call overhead on small matrices.

Run:  python benchmarks/bench_evaluate.py [--horizons 250 500 1000 2000] [--repeats R]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # this checkout's lqgf_opt, not an installed one

import numpy as np  # noqa: E402

from lqgf_opt import parse_problem, solve  # noqa: E402
from lqgf_opt.simulation.evaluation import evaluate_linear, exact_cost  # noqa: E402
from lqgf_opt.simulation.policies import default_policy_names, linear_policy  # noqa: E402

from _timing import median_time  # noqa: E402


def robot(T: int):
    data = json.loads((ROOT / "examples" / "robot.json").read_text())
    data["horizon"] = T
    return parse_problem(data)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--horizons", type=int, nargs="+", default=[250, 500, 1000, 2000])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    print(f"python {platform.python_version()}, numpy {np.__version__}, {os.cpu_count()} cpus, "
          f"load average {os.getloadavg()[0]:.2f} (other processes share the machine)")
    print("\nrobot, exact cost of every default policy (median of repeats, seconds)")
    for T in args.horizons:
        sol = solve(robot(T))
        names = default_policy_names(sol.forecast)
        times = {n: median_time(lambda n=n: exact_cost(sol, n), args.repeats) for n in names}
        total = sum(times.values())
        worst = max(times, key=times.get)
        print(f"  T={T:5d}: all {total:6.2f} s (target <= 10 s at T=2000), worst {worst} {times[worst]:.3f} s, "
              f"earliest {times['earliest']:.3f} s, optimal {times['optimal']:.3f} s")
    print("\nearliest, adjoint form against the dense joint-state propagation:")
    for T in (50, 100, 200):
        sol = solve(robot(T))
        fast = median_time(lambda: exact_cost(sol, "earliest"), args.repeats)
        dense = median_time(lambda: evaluate_linear(linear_policy("earliest", sol)), 1)
        a, b = exact_cost(sol, "earliest").total, evaluate_linear(linear_policy("earliest", sol)).total
        print(f"  T={T:4d}: adjoint {fast * 1e3:7.1f} ms, dense {dense * 1e3:8.1f} ms "
              f"(x{dense / fast:6.0f}), relative difference {abs(a - b) / b:.1e}")
    print(f"\npeak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")


if __name__ == "__main__":
    main()
