"""Tutorial: the paper's scalar example (Sec. IV-A, Fig. 1).

Run:  python examples/scalar_example.py [--plot OUT.png]

It walks through the Python API: build the system and the forecast in code,
solve in closed form, read P_t and N_0(hat-w_t^(tau)), and check the
numbers of Fig. 1 (N_0 <= 0.62, P_t >= 1, the golden-ratio limits).
"""

from __future__ import annotations

import argparse

import numpy as np

from lqgf_opt import Forecast, LQGSystem, solve


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plot", metavar="OUT.png", help="also draw N_0 and P_t for both R")
    args = ap.parse_args()

    T = 20
    golden = (1 + np.sqrt(5)) / 2
    grids = {}
    for R in (1.0, 100.0):
        # 1. The system: a bare number is a 1 x 1 matrix; constant over time.
        system = LQGSystem.create(A=1, B=1, C=1, Q=1, R=R, X=1, V=1, horizon=T)
        # 2. The forecast: H = T makes every (t, tau <= t) a portion, so N_0 is defined
        #    on the whole triangle of Fig. 1. gamma and alpha change the cost, not N_0.
        forecast = Forecast.window(1.0, horizon=T, H=T, gamma=0.5, alpha=1.0)
        # 3. Solve in closed form (Theorem 3.1, Eq. 25).
        sol = solve(system, forecast)
        c = sol.cost
        print(f"R = {R:g}: J* = {c.total:.4f} (J_lqr {c.lqr:.4f} + J_est {c.est:.4f}); "
              f"classical LQG {c.classical:.4f}; the forecast is worth {c.value:.4f}")
        # 4. Coefficients: N_0 of each declared portion, aligned with forecast.t / forecast.tau.
        grid = np.full((T, T), np.nan)
        grid[forecast.t, forecast.tau] = sol.N0[:, 0, 0]
        grids[R] = (grid, sol.P[:, 0, 0])
        print(f"    max N_0 = {np.nanmax(grid):.4f}, min P_t = {sol.P.min():.4f}, "
              f"N_0(10, tau) for tau = 0..10: {np.round(grid[10, :11], 3)}")
        if R == 1.0:
            print(f"    P_0 = {sol.P[0, 0, 0]:.10f} (golden ratio {golden:.10f}); "
                  f"N_0(0, 0) = {sol.N0_at(0, 0)[0, 0]:.10f} (1/golden {1 / golden:.10f})")
    if args.plot:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(2, 2, figsize=(8, 6.5))
        for row, (R, (grid, P)) in enumerate(grids.items()):
            im = axes[row, 0].imshow(np.ma.masked_invalid(grid.T), origin="lower", cmap="viridis")
            axes[row, 0].set(xlabel="t", ylabel="tau", title=f"N_0, R={R:g}")
            fig.colorbar(im, ax=axes[row, 0])
            axes[row, 1].plot(P, "o-")
            axes[row, 1].set(xlabel="t", ylabel="P_t", title=f"P_t, R={R:g}")
        fig.tight_layout()
        fig.savefig(args.plot, dpi=150)
        print(f"figure written to {args.plot}")


if __name__ == "__main__":
    main()
