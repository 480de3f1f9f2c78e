"""Figures of the constraint experiments (``fig_constrained_*``: PNG, PDF and JSON of the plotted numbers)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lqgf_opt.simulation.constraint_mc import wilson_interval

from .claims import _plain
from .constrained_claims import (baseline_table, calibration_rows, energy_table, forecast_value,
                                 lead_table, price_table)
from .constrained_setup import ConstrainedSettings
from .figures import _pyplot, _save

__all__ = ["constrained_figures", "FIGURES"]


def _calibration(res: dict, cs: ConstrainedSettings, out: Path) -> list[Path]:
    plt = _pyplot()
    from matplotlib.ticker import MaxNLocator
    rows = calibration_rows(res, cs)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10.0, 3.9))
    pts = []
    for r in rows:
        P = np.array([s["probability"] for s in r["sides"]])
        k = np.array(r["counts"])
        i, t = np.unravel_index(np.argmax(P), P.shape)
        lo, hi = wilson_interval(k[i, t:t + 1], r["samples"])
        pts.append({"eps": r["eps"], "exact": float(P[i, t]), "frequency": float(k[i, t] / r["samples"]),
                    "ci_low": float(lo[0]), "ci_high": float(hi[0]), "side": r["sides"][i]["side"],
                    "step": int(t), "samples": r["samples"]})
    e = np.array([p["eps"] for p in pts])
    grid = np.geomspace(e.min() / 1.5, e.max() * 1.5, 50)
    ax1.plot(grid, grid, "--", color="0.5", lw=1.0, label="probability = risk (diagonal)")
    ax1.plot(e, [p["exact"] for p in pts], "o", mfc="none", ms=8, color="C0",
             label="exact probability (policy's closed loop)")
    f = np.array([p["frequency"] for p in pts])
    ax1.errorbar(e, f, yerr=[f - [p["ci_low"] for p in pts], [p["ci_high"] for p in pts] - f],
                 fmt="x", color="C3", capsize=3, ms=6, label="Monte Carlo frequency, 95% interval")
    ax1.set_xscale("log")
    ax1.set_yscale("log")
    ax1.set_xlabel(r"allowed risk $\varepsilon$ per side and step")
    ax1.set_ylabel("violation probability at the worst step")
    ax1.set_title("(a) calibration: worst step of each risk")
    ax1.legend(frameon=False, loc="upper left")
    ax1.grid(alpha=0.3, which="both")
    # (b) every step at the focus risk, worst side
    r = next((r for r in rows if r["eps"] == cs.eps_focus), rows[len(rows) // 2])
    P = np.array([s["probability"] for s in r["sides"]])
    k = np.array(r["counts"])
    i = int(np.argmax(P.max(axis=1)))
    steps = np.arange(P.shape[1])
    lo, hi = wilson_interval(k[i], r["samples"])
    fr = k[i] / r["samples"]
    ax2.axhline(r["eps"], color="0.5", ls="--", lw=1.0, label=rf"risk $\varepsilon={r['eps']:g}$")
    ax2.plot(steps, P[i], "o-", ms=3.5, lw=1.2, color="C0", label="exact probability")
    ax2.errorbar(steps, fr, yerr=[fr - lo, hi - fr], fmt="x", color="C3", capsize=2, ms=5,
                 label="Monte Carlo frequency, 95% interval")
    ax2.set_xlabel(r"time step $t$")
    ax2.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax2.set_ylabel(f"P({r['sides'][i]['side']} beyond its bound)")
    ax2.set_title(rf"(b) every step at $\varepsilon={r['eps']:g}$ ({r['sides'][i]['side']} side)")
    ax2.legend(frameon=False)
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    data = {"description": "Calibration of the chance constraints: exact violation probability of the "
                           "constrained policy against its Monte Carlo frequency",
            "worst_step_per_eps": pts,
            "per_step": {"eps": r["eps"], "side": r["sides"][i]["side"], "exact": P[i].tolist(),
                         "frequency": fr.tolist(), "ci_low": lo.tolist(), "ci_high": hi.tolist(),
                         "samples": r["samples"]}}
    paths = _save(fig, out, "fig_constrained_calibration", _plain(data))
    plt.close(fig)
    return paths


def _price(res: dict, cs: ConstrainedSettings, out: Path) -> list[Path]:
    plt = _pyplot()
    t = price_table(res, cs)
    fv = forecast_value(res, cs)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10.0, 3.9))
    e = np.asarray(cs.eps_grid)
    for n, g in enumerate(sorted(cs.gammas)):
        ax1.plot(e, np.asarray(t["J_c"][g]) - t["J_star"][g], "osD^"[n % 4] + "-", ms=4, lw=1.2, color=f"C{n}",
                 label=rf"forecastable share $\gamma={g:g}$")
    ax1.set_xscale("log")
    ax1.set_xlabel(r"allowed risk $\varepsilon$ per side and step")
    ax1.set_ylabel(r"price of the constraints $J_c - J^*$")
    ax1.set_title("(a) price of the input constraints")
    ax1.legend(frameon=False)
    ax1.grid(alpha=0.3, which="both")
    ax2.axhline(1.0, color="0.5", ls="--", lw=1.0, label="value without constraints")
    for n, (g, d) in enumerate(fv.items(), start=1):
        ax2.plot(e, d["V(eps)/V unconstrained"], "osD^"[n % 4] + "-", ms=4, lw=1.2, color=f"C{n}",
                 label=rf"$\gamma={g}$: $[J_c(0)-J_c(\gamma)]\,/\,[J^*(0)-J^*(\gamma)]$")
    ax2.set_xscale("log")
    ax2.set_ylim(0, 1.1)
    ax2.set_xlabel(r"allowed risk $\varepsilon$ per side and step")
    ax2.set_ylabel("forecast's value, share of its\nvalue without constraints")
    ax2.set_title("(b) what the forecast is worth under constraints")
    ax2.legend(frameon=False, loc="lower right")
    ax2.grid(alpha=0.3, which="both")
    fig.tight_layout()
    data = {"description": "Price of the input constraints against risk, and the forecast's value",
            "eps": list(cs.eps_grid), "gamma": sorted(cs.gammas),
            "J_c": {f"{g:g}": t["J_c"][g] for g in cs.gammas},
            "J_star": {f"{g:g}": t["J_star"][g] for g in cs.gammas}, "forecast_value": fv}
    paths = _save(fig, out, "fig_constrained_price", _plain(data))
    plt.close(fig)
    return paths


def _lead(res: dict, cs: ConstrainedSettings, out: Path) -> list[Path]:
    plt = _pyplot()
    t = lead_table(res, cs)
    h = np.asarray(t["h"])
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10.0, 3.9))
    ax1.plot(h, t["J_c"], "o-", ms=4, lw=1.2, color="C3", label=rf"with input boxes ($\varepsilon={cs.eps_focus:g}$), $J_c$")
    ax1.plot(h, t["J_star"], "s-", ms=4, lw=1.2, color="C0", label=r"without constraints, $J^*$")
    ax1.set_xticks(h)
    ax1.set_xlabel("forecast lead $h$ (steps ahead a disturbance is first revealed)")
    ax1.set_ylabel("expected cost")
    ax1.set_title("(a) cost against the forecast's lead")
    ax1.legend(frameon=False)
    ax1.grid(alpha=0.3)
    w = 0.38
    hh = h[1:]
    ax2.bar(hh - w / 2, t["marginal unconstrained"], w, color="C0", label="without constraints")
    ax2.bar(hh + w / 2, t["marginal constrained"], w, color="C3", label="with input boxes")
    ax2.set_xticks(hh)
    ax2.set_xlabel("lead $h$")
    ax2.set_ylabel("cost saved by one more step of lead,\n$J(h-1) - J(h)$")
    ax2.set_title("(b) marginal value of each extra step of lead")
    ax2.legend(frameon=False)
    ax2.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    paths = _save(fig, out, "fig_constrained_lead", _plain({
        "description": f"Lead time: window H = {cs.lead_H} truncated to lead h, gamma = {cs.gamma:g}, "
                       f"alpha = {cs.alpha:g}, input boxes at eps = {cs.eps_focus:g}", **t}))
    plt.close(fig)
    return paths


def _energy(res: dict, cs: ConstrainedSettings, out: Path) -> list[Path]:
    plt = _pyplot()
    t = energy_table(res, cs)
    f = np.asarray(t["fraction"])
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10.0, 3.9))
    ax1.plot(f, t["J_c"], "o-", ms=4, lw=1.2, color="C3", label=r"constrained optimum $J_c$")
    ax1.axhline(t["J_star"], color="C0", ls="--", lw=1.0, label=r"unconstrained optimum $J^*$")
    ax1.axvline(1.0, color="0.4", ls=":", lw=1.2, label="unconstrained law's expected energy $E_0$")
    ax1.set_xlabel(r"input-energy budget $c\,/\,E_0$, with $\mathrm{E}\sum_t u_t^\top u_t \leq c$")
    ax1.set_ylabel("expected cost")
    ax1.set_title("(a) energy frontier")
    ax1.legend(frameon=False)
    ax1.grid(alpha=0.3)
    dual = np.array([np.nan if d is None else d for d in t["dual"]])  # the multiplier is -dJ_c/dc >= 0
    ax2.plot(f, dual, "o-", ms=4, lw=1.2, color="C2")
    ax2.axvline(1.0, color="0.4", ls=":", lw=1.2)
    ax2.axhline(0.0, color="0.5", lw=0.8)
    ax2.set_xlabel(r"input-energy budget $c\,/\,E_0$")
    ax2.set_ylabel(r"cost saved per unit of budget, $-\mathrm{d}J_c/\mathrm{d}c$")
    ax2.set_title("(b) the budget's multiplier vanishes at the kink")
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    paths = _save(fig, out, "fig_constrained_energy", _plain({
        "description": "Energy frontier: J_c against the expected-input-energy budget", **t}))
    plt.close(fig)
    return paths


def _baselines(res: dict, cs: ConstrainedSettings, out: Path) -> list[Path]:
    plt = _pyplot()
    from matplotlib.ticker import MaxNLocator
    b = baseline_table(res, cs)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10.0, 3.9), gridspec_kw={"width_ratios": [1.3, 1]})
    pu = np.asarray(b["unconstrained law"]["per step (worst side)"])
    pc = np.asarray(b["constrained per step (worst side)"])
    steps = np.arange(pu.size)
    floor = 1e-12  # keeps probabilities that are zero to round-off on the log axis
    ax1.semilogy(steps, np.maximum(pu, floor), "s-", ms=3.5, lw=1.2, color="C0", label="unconstrained optimal law")
    ax1.semilogy(steps, np.maximum(pc, floor), "o-", ms=3.5, lw=1.2, color="C3", label="constrained optimum")
    ax1.axhline(b["eps"], color="0.5", ls="--", lw=1.0, label=rf"allowed risk $\varepsilon={b['eps']:g}$")
    ax1.set_xlabel(r"time step $t$")
    ax1.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax1.set_ylabel("exact violation probability\n(worst side of the input box)")
    ax1.set_title("(a) who violates the input box (values below 1e-12 drawn at 1e-12)")
    ax1.legend(frameon=False)
    ax1.grid(alpha=0.3, which="both")
    names = ["unconstrained\noptimal law", "constrained\noptimum (affine)", "saturated law\n(clipped)"]
    ax2.plot([0], [b["J_star"]], "s", color="C0", ms=8, label="exact")
    ax2.plot([1], [b["constrained"]["cost"]], "s", color="C3", ms=8)
    mc = [(1, b["constrained"]["mc cost"], b["constrained"]["mc halfwidth"]),
          (2, b["saturated law"]["mc cost"], b["saturated law"]["mc halfwidth"])]
    ax2.errorbar([m[0] + (0.12 if m[0] == 1 else 0) for m in mc], [m[1] for m in mc], yerr=[m[2] for m in mc],
                 fmt="x", color="k", capsize=5, ms=7, label="Monte Carlo, 95% interval")
    ax2.set_xticks(range(3), names)
    ax2.set_xlim(-0.5, 2.5)
    ax2.set_ylabel("expected cost")
    ax2.legend(frameon=False, loc="lower right")
    ax2.set_title("(b) cost of each law")
    ax2.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    paths = _save(fig, out, "fig_constrained_baselines", _plain({
        "description": "Baselines at the focus risk: exact violation probabilities per step and costs", **b}))
    plt.close(fig)
    return paths


FIGURES = (_calibration, _price, _lead, _energy, _baselines)


def constrained_figures(res: dict, cs: ConstrainedSettings, out: Path) -> tuple[list[Path], list[str]]:
    """Write every ``fig_constrained_*``; returns the paths and the errors of figures whose points failed."""
    paths, errors = [], []
    for make in FIGURES:
        try:
            paths += make(res, cs, out)
        except Exception as exc:  # a failed point: the claims FAIL; the other figures still get drawn
            errors.append(f"{make.__name__.strip('_')}: {type(exc).__name__}: {exc}")
    return paths, errors
