"""The paper's figures, regenerated from the closed-form solver.

Each figure is written as PNG and PDF, with a JSON file of the plotted
numbers beside it, so a reviewer can check any value without re-running.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from lqgf_opt.exceptions import missing_dependency
from lqgf_opt.model.problem import Problem
from lqgf_opt.closed_form.solver import solve

__all__ = ["n0_grid", "figure1", "figure2", "Fig2Data", "fig2_data"]


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ModuleNotFoundError:
        raise missing_dependency("matplotlib", "plot") from None
    plt.rcParams.update({
        "font.size": 10, "axes.titlesize": 10, "axes.labelsize": 10, "legend.fontsize": 8,
        "figure.dpi": 100, "savefig.dpi": 200, "pdf.fonttype": 42,
    })
    return plt


def _save(fig, out: Path, stem: str, data: dict[str, Any]) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / f"{stem}.png", out / f"{stem}.pdf", out / f"{stem}.json"]
    # fixed metadata keeps the PDF/PNG bytes independent of the run date
    fig.savefig(paths[0], bbox_inches="tight", metadata={"Software": None})
    fig.savefig(paths[1], bbox_inches="tight", metadata={"CreationDate": None, "Producer": None})
    paths[2].write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
    return paths


def n0_grid(problem: Problem) -> tuple[np.ndarray, np.ndarray]:
    """Scalar problem: N_0(t, tau) on a (T, T) grid (NaN where undeclared) and P_t.

    Raises
    ------
    ValueError
        The problem is not scalar (n = 1).
    """
    if problem.system.n != 1:
        raise ValueError("n0_grid: the Fig. 1 grid needs a scalar system (n = 1)")
    sol = solve(problem)
    fc = problem.forecast
    T = problem.system.T
    grid = np.full((T, T), np.nan)
    grid[fc.t, fc.tau] = sol.N0[:, 0, 0]
    return grid, sol.P[:, 0, 0]


def figure1(problems: dict[str, Problem], out: Path) -> list[Path]:
    """Fig. 1: N_0 heat maps and P_t for the scalar system, one row per R.

    ``problems`` maps a row label (e.g. ``"R=1"``) to a scalar problem.
    """
    plt = _pyplot()
    from matplotlib.ticker import MaxNLocator

    rows = list(problems.items())
    fig, axes = plt.subplots(len(rows), 2, figsize=(9.0, 3.4 * len(rows)),
                             gridspec_kw={"width_ratios": [1.15, 1]})
    axes = np.atleast_2d(axes)
    data: dict[str, Any] = {"description": "Fig. 1: N_0(hat-w_t^(tau)) and P_t, scalar system", "rows": {}}
    letters = "abcdefgh"
    for r, (label, prob) in enumerate(rows):
        grid, P = n0_grid(prob)
        T = prob.system.T
        ax = axes[r, 0]
        im = ax.imshow(np.ma.masked_invalid(grid.T), origin="lower", cmap="viridis",
                       extent=(-0.5, T - 0.5, -0.5, T - 0.5), aspect="equal")
        ax.set_xlabel(r"disturbance time $t$")
        ax.set_ylabel(r"reveal time $\tau$")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_title(f"({letters[2 * r]}) $N_0(\\hat w_t^{{(\\tau)}})$, {label}")
        cb = fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
        cb.set_label(r"$N_0$")
        ax2 = axes[r, 1]
        ax2.plot(np.arange(T + 1), P, "o-", ms=3.5, lw=1.2, color="C3")
        ax2.set_xlabel(r"time $t$")
        ax2.set_ylabel(r"$P_t$")
        ax2.set_title(f"({letters[2 * r + 1]}) $P_t$, {label}")
        ax2.grid(alpha=0.3)
        data["rows"][label] = {
            "T": T,
            "N0": [{"t": int(t), "tau": int(tau), "value": float(grid[t, tau])}
                   for t in range(T) for tau in range(T) if np.isfinite(grid[t, tau])],
            "P": [float(v) for v in P],
        }
    fig.tight_layout()
    paths = _save(fig, out, "fig1_scalar", data)
    plt.close(fig)
    return paths


@dataclass(frozen=True)
class Fig2Data:
    """J* and J_est of the robot on a (alpha, gamma) grid."""

    gammas: np.ndarray
    alphas: np.ndarray
    J: np.ndarray        # (len(alphas), len(gammas))
    J_est: np.ndarray    # (len(alphas), len(gammas))


def fig2_data(problem: Problem, gammas: Sequence[float], alphas: Sequence[float],
              H: int = 5, convention: str = "lookahead") -> Fig2Data:
    """Solve the robot system for every (alpha, gamma) of the window family."""
    from lqgf_opt.model.forecast import Forecast

    s = problem.system
    W = problem.forecast.total
    J = np.empty((len(alphas), len(gammas)))
    E = np.empty_like(J)
    for a, alpha in enumerate(alphas):
        for g, gamma in enumerate(gammas):
            fc = Forecast.window(W, horizon=s.T, H=H, gamma=float(gamma), alpha=float(alpha),
                                 convention=convention)
            c = solve(s, fc).cost
            J[a, g], E[a, g] = c.total, c.est
    return Fig2Data(np.asarray(gammas, float), np.asarray(alphas, float), J, E)


def figure2(data: Fig2Data, out: Path, mc_points: Sequence[dict[str, float]] = (),
            label: str = "", stem: str = "fig2_robot") -> list[Path]:
    """Fig. 2: (a) J* against gamma for several alpha, with Monte Carlo points; (b) J_est.

    ``mc_points`` are dicts with keys gamma, alpha, mean, ci_low, ci_high.
    """
    plt = _pyplot()
    if mc_points:
        fig, (ax1, ax2, ax3) = plt.subplots(1, 3, figsize=(13.0, 3.6), gridspec_kw={"width_ratios": [1, 1, 0.62]})
    else:
        fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(9.5, 3.6))
    markers = "osD^v<>"
    for a, alpha in enumerate(data.alphas):
        ax1.plot(data.gammas, data.J[a], marker=markers[a % 7], ms=3.5, lw=1.2,
                 label=f"$\\alpha={alpha:g}$", color=f"C{a}")
    for p in mc_points:
        a = int(np.argmin(np.abs(data.alphas - p["alpha"])))
        ax1.errorbar([p["gamma"]], [p["mean"]],
                     yerr=[[p["mean"] - p["ci_low"]], [p["ci_high"] - p["mean"]]],
                     fmt="x", color="k", ms=6, capsize=3, zorder=5)
    if mc_points:
        ax1.plot([], [], "kx", label="Monte Carlo, 95% CI")
    ax1.set_xlabel(r"forecastable share $\gamma$")
    ax1.set_ylabel(r"$J^*$")
    ax1.set_title("(a) optimal average cost $J^*$" + (f" ({label})" if label else ""))
    ax1.legend(frameon=False)
    ax1.grid(alpha=0.3)
    for a, alpha in enumerate(data.alphas):
        ax2.plot(data.gammas, data.J_est[a], marker=markers[a % 7], ms=3.5 + 1.5 * (len(data.alphas) - a),
                 lw=1.0, ls="-" if a == 0 else "none", mfc="none", color=f"C{a}",
                 label=f"$\\alpha={alpha:g}$")
    ax2.set_xlabel(r"forecastable share $\gamma$")
    ax2.set_ylabel(r"$J_{\mathrm{est}}$")
    ax2.set_title(r"(b) estimation cost $J_{\mathrm{est}}$ (identical for every $\alpha$)")
    ax2.legend(frameon=False)
    ax2.grid(alpha=0.3)
    if mc_points:
        # the 95% intervals are too narrow to see in (a): show MC mean - J* on its own scale
        xs = np.arange(len(mc_points))
        J = [float(data.J[int(np.argmin(np.abs(data.alphas - p["alpha"]))),
                          int(np.argmin(np.abs(data.gammas - p["gamma"])))]) for p in mc_points]
        ax3.errorbar(xs, [p["mean"] - j for p, j in zip(mc_points, J)],
                     yerr=[[p["mean"] - p["ci_low"] for p in mc_points],
                           [p["ci_high"] - p["mean"] for p in mc_points]],
                     fmt="kx", capsize=4, ms=6)
        ax3.axhline(0.0, color="0.4", lw=1.0)
        ax3.set_xticks(xs, [f"$\\gamma={p['gamma']:g}$\n$\\alpha={p['alpha']:g}$" for p in mc_points])
        ax3.set_xlim(-0.5, len(mc_points) - 0.5)
        ax3.set_ylabel(r"Monte Carlo mean $-\ J^*$")
        ax3.set_title("(c) simulation against theory (95% CI)")
        ax3.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    payload = {
        "description": "Fig. 2: robot system, window forecast family" + (f" ({label})" if label else ""),
        "gamma": data.gammas.tolist(), "alpha": data.alphas.tolist(),
        "J_star": data.J.tolist(), "J_est": data.J_est.tolist(),
        "monte_carlo": list(mc_points),
    }
    paths = _save(fig, out, stem, payload)
    plt.close(fig)
    return paths
