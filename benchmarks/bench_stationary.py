"""Stationary (infinite-horizon) solver benchmark (issue 13 target).

Target: the stationary solve of the robot (examples/robot.json matrices) with a
window forecast of H = 10 takes <= 5 ms median.  Reported against
python-control's ``dlqr`` + ``dlqe`` for the classical case (no forecast),
all measured in one run.  Run:  python benchmarks/bench_stationary.py

BLAS is pinned to one thread (set OPENBLAS_NUM_THREADS etc. yourself to
override): on 4 x 4 matrices threads only add hand-off cost, and on a loaded
2-core machine that contention made LAPACK's QZ path (python-control's dlqr,
scipy's solve_discrete_are) 20-100 times slower in our runs.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")   # before numpy is imported

import argparse
import math
import platform
from pathlib import Path

import numpy as np

from lqgf_opt import Forecast, load_problem, solve
from lqgf_opt.closed_form import dare

from _timing import median_time

ROOT = Path(__file__).resolve().parent.parent
TARGET_S = 5e-3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=300)
    args = ap.parse_args()
    prob = load_problem(ROOT / "examples" / "robot_stationary.json")
    s, fc = prob.system, prob.forecast
    assert fc.lags.size == 10, "robot_stationary.json should carry the H = 10 window"
    classical = Forecast.none(fc.total, horizon="infinite")
    for _ in range(5):
        solve(prob)  # warm-up (imports, caches)

    t_h10 = median_time(lambda: solve(prob), args.repeats)
    t_cl = median_time(lambda: solve(s, classical), args.repeats)
    print(f"Python {platform.python_version()}, numpy {np.__version__}, OPENBLAS_NUM_THREADS="
          f"{os.environ.get('OPENBLAS_NUM_THREADS')}; median of {args.repeats} calls, machine shared "
          "(timings noisy)")
    verdict = "PASS" if t_h10 <= TARGET_S else "FAIL"
    print(f"  stationary solve, robot, window H=10     {t_h10 * 1e3:8.3f} ms   target <= 5 ms: {verdict}")
    print(f"  stationary solve, robot, no forecast     {t_cl * 1e3:8.3f} ms")

    # what the time goes to: the three Riccati solves, then the rest (coupling, costs)
    Wt, Wtot = fc.unforecast, fc.total
    t_ctrl = median_time(lambda: dare.control_dare(s.A, s.B, s.Q, s.R), args.repeats)
    t_filt = median_time(lambda: dare.filter_dare(s.A, s.C, Wt, s.V, name="f"), args.repeats)
    print(f"    control DARE (doubling)                {t_ctrl * 1e3:8.3f} ms")
    print(f"    one filter DARE (doubling), x2 solved  {t_filt * 1e3:8.3f} ms")
    print(f"    coupling, N0, costs, checks            {(t_h10 - t_ctrl - 2 * t_filt) * 1e3:8.3f} ms")

    try:
        import control
    except ModuleNotFoundError:
        print("  python-control not installed (pip install 'lqgf-opt[control]'): no comparison")
        return
    G = np.eye(s.n)

    def pc():
        control.dlqr(s.A, s.B, s.Q, s.R)
        control.dlqe(s.A, G, s.C, Wtot, s.V)

    for _ in range(5):
        pc()
    t_pc = median_time(pc, args.repeats)
    K, P, _ = control.dlqr(s.A, s.B, s.Q, s.R)
    Lp, Sp, _ = control.dlqe(s.A, G, s.C, Wtot, s.V)
    sol = solve(s, classical)
    dk = np.abs(sol.K + K).max()               # dlqr's u = -K x
    dl = np.abs(s.A @ sol.L_classical - Lp).max()   # dlqe's gain is the predictor gain A L
    print(f"  control.dlqr + control.dlqe (classical)  {t_pc * 1e3:8.3f} ms   "
          f"(ratio lqgf classical / python-control = {t_cl / t_pc:.2f})")
    print(f"    agreement: max|K + K_dlqr| = {dk:.2e}, max|P - P_dlqr| = {np.abs(sol.P - P).max():.2e}, "
          f"max|A L - L_dlqe| = {dl:.2e}, max|Sigma_p - P_dlqe| = {np.abs(sol.Sigma_pred_classical - Sp).max():.2e}")
    steps = math.ceil(math.log2(math.log(1e-16) / (2 * math.log(sol.control_radius))))
    print("  bound: per-call overhead of small (4 x 4) numpy/LAPACK calls.  lqgf solves three DAREs "
          f"(control, forecast-aware and classical filter) by structured doubling; each step squares "
          f"rho^2 (rho(A+BK) = {sol.control_radius:.3f}), so about {steps} steps reach round-off.  "
          "python-control solves two by the QZ method (SLICOT or scipy).")


if __name__ == "__main__":
    main()
