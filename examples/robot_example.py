"""Tutorial: the paper's robot example (Sec. IV-B, Fig. 2), end to end.

Run:  python examples/robot_example.py [--samples N]

It loads ``examples/robot.json``, solves it in closed form, runs the online
controller in a simulated loop, compares the optimal law with the baseline
policies exactly, and confirms J* by Monte Carlo.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from lqgf_opt import Forecast, load_problem, solve
from lqgf_opt.simulation.evaluation import evaluate_policies
from lqgf_opt.simulation.montecarlo import simulate

HERE = Path(__file__).resolve().parent


def one_loop(sol, rng: np.random.Generator) -> float:
    """One closed loop with the online controller, written out by hand."""
    s, f = sol.system, sol.forecast

    def draw(cov):  # a Gaussian sample through an eigen square root (covariances may be singular)
        ev, U = np.linalg.eigh(cov)
        return U @ (np.sqrt(np.clip(ev, 0.0, None)) * rng.standard_normal(len(ev)))

    portions = [draw(c) for c in f.cov]          # every forecast portion, drawn once
    x = draw(s.X)
    ctrl = sol.controller()
    ctrl.reset()
    cost = 0.0
    for t in range(s.T):
        y = s.C[t] @ x + draw(s.V[t])
        revealed = {}                             # what the forecaster reveals at time t
        for k in f.revealed_at(t):
            i = int(f.t[k])
            revealed[i] = revealed.get(i, 0.0) + portions[k]
        u = ctrl.step(y, revealed)                # the optimal law, Eq. 21
        cost += x @ s.Q[t] @ x + u @ s.R[t] @ u
        w = draw(f.unforecast[t]) + sum((portions[k] for k in np.nonzero(f.t == t)[0]), np.zeros(s.n))
        x = s.A[t] @ x + s.B[t] @ u + w
    return cost + x @ s.QT @ x


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=50_000)
    args = ap.parse_args()

    problem = load_problem(HERE / "robot.json")
    sol = solve(problem)
    c = sol.cost
    print(f"robot (T={problem.system.T}, H=5, gamma=0.5, alpha=1; Eq. 27 taken as Q = I, R = I)")
    print(f"  J* = {c.total:.3f} = J_lqr {c.lqr:.3f} + J_est {c.est:.3f}; classical {c.classical:.3f}")
    print(f"  value of the forecast {c.value:.3f} = feedforward {c.value_control:.3f} + filter {c.value_filter:.3f}")

    print(f"  one simulated loop with the online controller: J = {one_loop(sol, np.random.default_rng(7)):.3f}")

    print("  exact costs of the policies (no sampling):")
    for name, ec in evaluate_policies(sol).items():
        print(f"    {name:<14s}{ec.total:12.3f}")

    mc = simulate(sol, "optimal", samples=args.samples, seed=1)
    print(f"  Monte Carlo, N={mc.samples}: {mc.mean:.3f} +/- {mc.stderr:.3f} "
          f"(z = {mc.z_score(c.total):+.2f} against J*)")

    print("  J* along the window family (Fig. 2a):")
    for alpha in (0.5, 1.0, 2.0):
        row = [solve(problem.system, Forecast.window(problem.forecast.total, horizon=50, H=5,
                                                     gamma=g, alpha=alpha)).cost.total
               for g in (0.0, 0.5, 1.0)]
        print(f"    alpha={alpha:<4g} gamma=0, 0.5, 1: " + ", ".join(f"{v:9.2f}" for v in row))


if __name__ == "__main__":
    main()
