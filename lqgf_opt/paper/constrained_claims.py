"""Checked claims of the constraint experiments (ids ``constrained-*``), and the measured findings.

Each check takes the numbers of :func:`.constrained_experiments.run_experiments`
and returns ``(passed, measured)``; a check whose points failed to solve
raises, and :func:`run_constrained_claims` reports it as FAIL with the error.
The findings (what happens to the forecast's value when constraints tighten,
and how the saturated law compares) are measurements, not claims: they are
reported with their numbers and never PASS or FAIL.

Tolerances come from the constrained program's accuracy
(:data:`lqgf_opt.verify.constrained.CONSTRAINED_TOLERANCES`): probabilities to
1e-7 absolute, budgets to 1e-7 relative, costs of neighbouring grid points
compared to 1e-6 relative (the accuracy of a constrained cost), J_c >= J* and
J_c = J* to 1e-8 relative.
"""

from __future__ import annotations

import traceback
from typing import Any, Callable

import numpy as np
from scipy.special import ndtri

from lqgf_opt.simulation.constraint_mc import wilson_interval
from lqgf_opt.verify.constrained import CONSTRAINED_TOLERANCES as CTOL

from .claims import Claim, ClaimResult
from .constrained_setup import ConstrainedSettings

__all__ = ["CONSTRAINED_CLAIMS", "run_constrained_claims", "findings", "point", "COST_RTOL",
           "EQUAL_RTOL", "MC_SIGMAS"]

#: Two constrained costs are compared to this relative accuracy.
COST_RTOL = CTOL["route_cost"]
#: J_c = J* (slack budget) and J_c >= J* to this relative accuracy.
EQUAL_RTOL = 1e-8
#: Monte Carlo cost agreement, in standard errors.
MC_SIGMAS = 4.0

CONSTRAINED_CLAIMS: list[Claim] = []


def _claim(id: str, source: str, statement: str, method: str):
    def deco(func):
        CONSTRAINED_CLAIMS.append(Claim(id, source, statement, method, func))
        return func
    return deco


def point(res: dict, key: str) -> dict:
    """The result of one grid point; raises with the point's error if it failed."""
    p = res["points"].get(key)
    if p is None:
        raise KeyError(f"grid point {key!r} was not computed")
    if "error" in p:
        raise RuntimeError(f"grid point {key!r} failed: {p['error']}")
    return p


def chance_key(gamma: float, eps: float) -> str:
    return f"chance g={gamma:g} eps={eps:g}"


def run_constrained_claims(res: dict, cs: ConstrainedSettings,
                           claims: list[Claim] | None = None) -> list[ClaimResult]:
    """Run every constrained claim on the experiment numbers; an exception is a FAIL."""
    out = []
    for c in CONSTRAINED_CLAIMS if claims is None else claims:
        try:
            passed, measured = c.func(res, cs)
            out.append(ClaimResult(c.id, c.source, c.statement, c.method, bool(passed), measured))
        except Exception as exc:  # a broken check must show as FAIL, loudly
            out.append(ClaimResult(c.id, c.source, c.statement, c.method, False, {},
                                   error=f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=3)}"))
    return out


# ---------------------------------------------------------------------------- 1. calibration
def calibration_rows(res: dict, cs: ConstrainedSettings) -> list[dict]:
    """Per eps: exact probabilities and Monte Carlo counts of every side and step."""
    rows = []
    for eps in cs.eps_grid:
        p = point(res, chance_key(cs.gamma, eps))
        if "mc" not in p:
            raise KeyError(f"{chance_key(cs.gamma, eps)}: no Monte Carlo run")
        rows.append({"eps": eps, "sides": p["sides"], "counts": p["mc"]["counts"], "samples": p["mc"]["samples"]})
    return rows


@_claim("constrained-calibration-exact", "beyond the paper: chance constraints, calibration",
        "The optimal constrained policy meets every chance constraint: the exact violation probability "
        "of each side and step is at most its risk eps.",
        "Exact probability P(a'u_t > b) = Phi((a' E u_t - b)/||a' Phi_t||) from the policy's own Gaussian "
        f"closed loop (not the solver's slack), every side of both inputs and every step, each eps of the "
        f"log grid; max(P - eps) <= {CTOL['probability']:g}.")
def _calibration_exact(res: dict, cs: ConstrainedSettings):
    per, worst = [], -np.inf
    for r in calibration_rows(res, cs):
        P = np.array([s["probability"] for s in r["sides"]])
        excess = float(P.max() - r["eps"])
        worst = max(worst, excess)
        active = int(np.sum(P >= r["eps"] * (1 - 1e-4)))
        per.append({"eps": r["eps"], "max P": float(P.max()), "steps at the limit": active,
                    "side-steps": int(P.size)})
    return worst <= CTOL["probability"], {"max(P - eps)": worst, "tolerance": CTOL["probability"],
                                          "per eps": per}


def bonferroni_z(n_tests: int, family: float) -> float:
    """Two-sided normal quantile for ``n_tests`` intervals of family-wise level ``1 - family``."""
    return float(-ndtri(family / (2.0 * n_tests)))


@_claim("constrained-calibration-montecarlo", "beyond the paper: chance constraints, calibration",
        "The exact violation probabilities are what the closed loop does: every Monte Carlo frequency "
        "agrees with its exact probability.",
        "Seeded Monte Carlo of the constrained policy on the true system (its public step interface), "
        "violation counts per side and step; Wilson intervals widened by Bonferroni over all N "
        "side-steps of the grid (each at level 1 - 0.05/N, family-wise 95%) must all cover the exact "
        "value. The uncorrected 95% intervals are reported too: about 5% of them should miss.")
def _calibration_mc(res: dict, cs: ConstrainedSettings):
    rows = calibration_rows(res, cs)
    n_tests = sum(len(s["probability"]) for r in rows for s in r["sides"])
    z = bonferroni_z(n_tests, cs.family)
    miss_bonf, miss95, worst = [], 0, 0.0
    for r in rows:
        for s, k in zip(r["sides"], r["counts"]):
            P = np.asarray(s["probability"])
            k = np.asarray(k)
            lo, hi = wilson_interval(k, r["samples"], z)
            lo95, hi95 = wilson_interval(k, r["samples"])
            miss95 += int(np.sum((P < lo95) | (P > hi95)))
            bad = np.flatnonzero((P < lo) | (P > hi))
            for t in bad.tolist():
                miss_bonf.append({"eps": r["eps"], "side": s["side"], "step": t, "exact": float(P[t]),
                                  "frequency": float(k[t] / r["samples"])})
            se = np.sqrt(np.maximum(P * (1 - P), 1e-300) / r["samples"])
            worst = max(worst, float(np.max(np.abs(k / r["samples"] - P) / se)))
    return not miss_bonf, {
        "tests N": n_tests, "family-wise level": 1 - cs.family, "Bonferroni z": z,
        "misses (Bonferroni)": len(miss_bonf), "first misses": miss_bonf[:5],
        "misses of the uncorrected 95% intervals": miss95, "expected uncorrected misses": 0.05 * n_tests,
        "largest |frequency - P| / standard error": worst,
        "samples per eps": rows[0]["samples"] if rows else 0}


# ---------------------------------------------------------------------------- 2. price of constraints
def price_table(res: dict, cs: ConstrainedSettings) -> dict:
    """J* per gamma and J_c per (gamma, eps)."""
    Jc = {g: [point(res, chance_key(g, e))["J_c"] for e in cs.eps_grid] for g in cs.gammas}
    Js = {g: point(res, chance_key(g, cs.eps_grid[0]))["J_star"] for g in cs.gammas}
    return {"J_star": Js, "J_c": Jc}


@_claim("constrained-price-nonnegative", "beyond the paper: price of constraints against risk",
        "Constraints cost something: J_c(eps) >= J* for every risk and forecastable share.",
        f"J_c (exact cost of the constrained policy) against the closed-form J* of the same problem "
        f"without constraints, gamma in {{0, 0.5, 0.9}}, alpha = 2, every eps; "
        f"min (J_c - J*)/J* >= -{EQUAL_RTOL:g}.")
def _price_nonneg(res: dict, cs: ConstrainedSettings):
    t = price_table(res, cs)
    rel = {f"gamma={g:g}": min((j - t["J_star"][g]) / t["J_star"][g] for j in t["J_c"][g]) for g in cs.gammas}
    return min(rel.values()) >= -EQUAL_RTOL, {"min (J_c - J*)/J*": rel, "J_star": {f"gamma={g:g}": v for g, v in t["J_star"].items()}}


@_claim("constrained-price-monotone", "beyond the paper: price of constraints against risk",
        "Accepting more risk never costs more: J_c is non-increasing in eps.",
        f"J_c on the eps grid for each gamma; every step J_c(eps_next) - J_c(eps) <= {COST_RTOL:g} J_c "
        "(the constrained program's cost accuracy).")
def _price_monotone(res: dict, cs: ConstrainedSettings):
    t = price_table(res, cs)
    worst = {}
    for g in cs.gammas:
        J = np.asarray(t["J_c"][g])
        worst[f"gamma={g:g}"] = float(np.max(np.diff(J) / J[:-1])) if J.size > 1 else -np.inf
    return max(worst.values()) <= COST_RTOL, {"max relative step up along eps": worst,
                                               "J_c": {f"gamma={g:g}": v for g, v in t["J_c"].items()}}


@_claim("constrained-price-gamma-order", "beyond the paper: price of constraints against risk",
        "The paper's Fig. 2(a) ordering persists under constraints: a larger forecastable share gives a "
        "lower cost at every risk.",
        f"J_c(gamma) at every eps strictly decreasing over gamma = 0, 0.5, 0.9 (each gap larger than "
        f"{COST_RTOL:g} J_c); the same ordering of J* is reported.")
def _price_gamma(res: dict, cs: ConstrainedSettings):
    t = price_table(res, cs)
    gs = sorted(cs.gammas)
    gaps = []
    for i, e in enumerate(cs.eps_grid):
        J = [t["J_c"][g][i] for g in gs]
        gaps.append(min((a - b) / a for a, b in zip(J, J[1:])))
    Js = [t["J_star"][g] for g in gs]
    return min(gaps) > COST_RTOL, {"min relative gap J_c(gamma) - J_c(next gamma), per eps":
                                   dict(zip([f"{e:g}" for e in cs.eps_grid], gaps)),
                                   "J* per gamma": dict(zip([f"{g:g}" for g in gs], Js))}


# ---------------------------------------------------------------------------- 3. lead time
def lead_table(res: dict, cs: ConstrainedSettings) -> dict:
    hs = list(range(1, cs.lead_H + 1))
    pts = [point(res, f"lead h={h}") for h in hs]
    Js = [p["J_star"] for p in pts]
    Jc = [p["J_c"] for p in pts]
    return {"h": hs, "J_star": Js, "J_c": Jc,
            "marginal unconstrained": [a - b for a, b in zip(Js, Js[1:])],
            "marginal constrained": [a - b for a, b in zip(Jc, Jc[1:])]}


@_claim("constrained-lead-monotone", "beyond the paper: lead time under constraints",
        "Earlier is still better under constraints: the cost is non-increasing in the forecast's lead h, "
        "with and without the constraints, and the constraints never help.",
        "Window forecast of the settings' lead_H (gamma = 0.5, alpha = 2) truncated to lead h = 1..lead_H "
        "(every portion revealed no earlier than h steps ahead); J*(h) (closed form) and J_c(h) (input "
        f"boxes at the focus risk): every step up <= {EQUAL_RTOL:g} J* resp. {COST_RTOL:g} J_c, and "
        f"J_c(h) >= J*(h) (1 - {EQUAL_RTOL:g}). Marginal values J(h-1) - J(h) are reported.")
def _lead(res: dict, cs: ConstrainedSettings):
    t = lead_table(res, cs)
    Js, Jc = np.asarray(t["J_star"]), np.asarray(t["J_c"])
    up_s = float(np.max(np.diff(Js) / Js[:-1])) if Js.size > 1 else -np.inf
    up_c = float(np.max(np.diff(Jc) / Jc[:-1])) if Jc.size > 1 else -np.inf
    below = float(np.min((Jc - Js) / Js))
    ok = up_s <= EQUAL_RTOL and up_c <= COST_RTOL and below >= -EQUAL_RTOL
    return ok, {"max relative step up, J*": up_s, "max relative step up, J_c": up_c,
                "min (J_c - J*)/J*": below, **t}


# ---------------------------------------------------------------------------- 4. energy frontier
def energy_table(res: dict, cs: ConstrainedSettings) -> dict:
    E0 = float(res["energy_E0"])
    if not np.isfinite(E0):
        raise RuntimeError("the unconstrained law's expected energy was not computed")
    pts = [point(res, f"energy c={f:g} E0") for f in cs.energy_fractions]
    return {"E0": E0, "fraction": list(cs.energy_fractions), "budget": [p["budget"] for p in pts],
            "J_c": [p["J_c"] for p in pts], "J_star": pts[0]["J_star"], "energy": [p["energy"] for p in pts],
            "dual": [p["dual"] for p in pts], "active": [p["active"] for p in pts]}


@_claim("constrained-energy-slack", "beyond the paper: energy frontier",
        "Beyond the kink the energy budget does not bind and the constrained optimum is the unconstrained "
        "one: J_c = J*.",
        f"Budgets above the unconstrained law's expected input energy E0 = E sum u'u (exact): "
        f"|J_c - J*| / J* <= {EQUAL_RTOL:g}.")
def _energy_slack(res: dict, cs: ConstrainedSettings):
    t = energy_table(res, cs)
    beyond = [(f, j) for f, j in zip(t["fraction"], t["J_c"]) if f > 1]
    if not beyond:
        raise ValueError("no budget of the grid lies beyond the kink (fractions > 1)")
    dev = {f"{f:g} E0": abs(j - t["J_star"]) / t["J_star"] for f, j in beyond}
    return max(dev.values()) <= EQUAL_RTOL, {"|J_c - J*|/J*": dev, "tolerance": EQUAL_RTOL, "E0": t["E0"]}


def dual_kink(budget: list, dual: list, active: list) -> float | None:
    """Where the budget's multiplier -dJ/dc, extrapolated linearly from the two binding budgets nearest the kink, reaches 0."""
    pts = [(c, d) for c, d, a in zip(budget, dual, active) if a and d is not None]
    if len(pts) < 2:
        return None
    (c1, d1), (c2, d2) = pts[-2], pts[-1]
    if d2 == d1:
        return None
    return float(c2 - d2 * (c2 - c1) / (d2 - d1))


@_claim("constrained-energy-kink", "beyond the paper: energy frontier",
        "The kink of the frontier, where the budget stops binding, sits at the unconstrained law's "
        "expected input energy E0.",
        f"Below E0 every budget binds (the policy's exact energy equals the budget to "
        f"{CTOL['budget']:g}) and costs something (J_c - J* > {EQUAL_RTOL:g} J*); above E0 none binds "
        "(energy below the budget, J_c = J*): the kink lies between the grid's last binding and first "
        "slack budget, which bracket E0. The zero of the multiplier -dJ_c/dc, extrapolated from the two "
        "binding budgets nearest E0, is reported.")
def _energy_kink(res: dict, cs: ConstrainedSettings):
    t = energy_table(res, cs)
    E0, Js = t["E0"], t["J_star"]
    below = [i for i, f in enumerate(t["fraction"]) if f < 1]
    above = [i for i, f in enumerate(t["fraction"]) if f > 1]
    if not below or not above:
        raise ValueError("the grid must have budgets on both sides of E0")
    bind = [abs(t["energy"][i] / t["budget"][i] - 1) <= CTOL["budget"]
            and (t["J_c"][i] - Js) / Js > EQUAL_RTOL for i in below]
    slack = [t["energy"][i] <= t["budget"][i] * (1 + CTOL["budget"]) and abs(t["J_c"][i] - Js) / Js <= EQUAL_RTOL
             for i in above]
    lo, hi = t["budget"][below[-1]], t["budget"][above[0]]
    kink = dual_kink([t["budget"][i] for i in below], [t["dual"][i] for i in below],
                     [t["active"][i] for i in below])
    ok = all(bind) and all(slack) and lo < E0 < hi
    return ok, {"E0": E0, "bracket": [lo, hi], "every budget below E0 binds": all(bind),
                "every budget above E0 is slack": all(slack),
                "kink from the multiplier's zero / E0": None if kink is None else kink / E0}


@_claim("constrained-energy-frontier", "beyond the paper: energy frontier",
        "The frontier J_c(c) is non-increasing and convex in the budget c (a convex program's value "
        "function).",
        f"Slopes between neighbouring budgets <= {COST_RTOL:g} J*/c and non-decreasing (each slope at "
        f"least the previous one minus {COST_RTOL:g} J* / (budget spacing)).")
def _energy_frontier(res: dict, cs: ConstrainedSettings):
    t = energy_table(res, cs)
    c, J = np.asarray(t["budget"]), np.asarray(t["J_c"])
    slope = np.diff(J) / np.diff(c)
    tol_s = COST_RTOL * t["J_star"] / np.diff(c)
    up = float(np.max(slope - tol_s))
    conv = float(np.min(np.diff(slope) + tol_s[1:] + tol_s[:-1])) if slope.size > 1 else 0.0
    return up <= 0 and conv >= 0, {"slopes dJ_c/dc": slope.tolist(), "max slope - tolerance": up,
                                   "min slope increase + tolerance": conv}


# ---------------------------------------------------------------------------- 5. baselines
def baseline_table(res: dict, cs: ConstrainedSettings) -> dict:
    eps = cs.eps_focus
    con = point(res, chance_key(cs.gamma, eps))
    unc = point(res, "unconstrained")
    sat = point(res, "saturated")
    Pc = np.array([s["probability"] for s in con["sides"]])
    Pu = np.array([s["probability"] for s in unc["sides"]])
    ks = np.array(sat["mc"]["counts"])
    kc = np.array(con["mc"]["counts"]) if "mc" in con else None
    n = sat["mc"]["samples"]
    return {
        "eps": eps, "J_star": unc["cost"],
        "constrained": {"cost": con["J_c"], "max P": float(Pc.max()),
                        "side-steps above eps": int(np.sum(Pc > eps + CTOL["probability"])),
                        "mc cost": None if kc is None else con["mc"]["cost_mean"],
                        "mc halfwidth": None if kc is None else con["mc"]["cost_halfwidth"],
                        "mc max frequency": None if kc is None else float(kc.max() / con["mc"]["samples"])},
        "unconstrained law": {"cost": unc["cost"], "max P": float(Pu.max()),
                              "side-steps above eps": int(np.sum(Pu > eps)), "side-steps": int(Pu.size),
                              "per step (worst side)": Pu.max(axis=0).tolist()},
        "saturated law": {"mc cost": sat["mc"]["cost_mean"], "mc halfwidth": sat["mc"]["cost_halfwidth"],
                          "mc max frequency": float(ks.max() / n), "samples": n},
        "constrained per step (worst side)": Pc.max(axis=0).tolist(),
    }


@_claim("constrained-baselines", "beyond the paper: baselines",
        "The constraints are needed and the constrained policy delivers them: the unconstrained optimal "
        "law violates them, the constrained optimum meets them at a cost above J*, and clipping the "
        "optimal law to the box (the saturated law) keeps u in the box at a cost no lower than J*.",
        "At the focus risk: the unconstrained law's exact max P > eps; the constrained policy's exact "
        f"max P <= eps + {CTOL['probability']:g} and its Monte Carlo cost within {MC_SIGMAS:g} standard "
        "errors of its exact J_c; the saturated law's Monte Carlo violation frequency is 0 and its cost "
        f"is not below J* by more than {MC_SIGMAS:g} standard errors (J* is optimal over all causal "
        "policies, Theorem 3.1).")
def _baselines(res: dict, cs: ConstrainedSettings):
    b = baseline_table(res, cs)
    c, u, s = b["constrained"], b["unconstrained law"], b["saturated law"]
    if c["mc cost"] is None:
        raise KeyError("the constrained policy at the focus risk has no Monte Carlo run")
    se_c = c["mc halfwidth"] / 1.959963984540054
    se_s = s["mc halfwidth"] / 1.959963984540054
    z_c = (c["mc cost"] - c["cost"]) / se_c
    z_s = (s["mc cost"] - b["J_star"]) / se_s
    ok = (u["max P"] > b["eps"] and c["max P"] <= b["eps"] + CTOL["probability"] and abs(z_c) <= MC_SIGMAS
          and s["mc max frequency"] == 0.0 and z_s >= -MC_SIGMAS and c["cost"] >= b["J_star"] * (1 - EQUAL_RTOL))
    return ok, {"eps": b["eps"], "J_star": b["J_star"], "constrained": c, "unconstrained law":
                {k: v for k, v in u.items() if k != "per step (worst side)"}, "saturated law": s,
                "z constrained MC vs exact": z_c, "z saturated MC vs J*": z_s}


# ---------------------------------------------------------------------------- findings (measured, not claimed)
def forecast_value(res: dict, cs: ConstrainedSettings) -> dict:
    """V(eps) = J_c(gamma=0) - J_c(gamma) and V* = J*(0) - J*(gamma), per gamma > 0."""
    t = price_table(res, cs)
    g0 = min(cs.gammas)
    out = {}
    for g in sorted(cs.gammas):
        if g == g0:
            continue
        V = [a - b for a, b in zip(t["J_c"][g0], t["J_c"][g])]
        Vs = t["J_star"][g0] - t["J_star"][g]
        d = np.diff(V)
        r = np.asarray(V) / Vs
        ends = (f"{r[-1]:.3g} of its value without constraints at eps = {cs.eps_grid[-1]:g}, "
                f"{r[0]:.3g} at eps = {cs.eps_grid[0]:g}")
        if np.all(d > 0):
            trend = f"shrinks as the constraints tighten, at every step of the eps grid ({ends})"
        elif np.all(d < 0):
            trend = f"grows as the constraints tighten, at every step of the eps grid ({ends})"
        else:
            overall = "shrinks" if V[0] < V[-1] else "grows"
            ups = [f"{cs.eps_grid[i]:g} -> {cs.eps_grid[i + 1]:g}" for i in np.flatnonzero(d < 0)]
            trend = (f"{overall} overall as the constraints tighten ({ends}) but not at every step: "
                     f"it falls with more risk between eps = {', '.join(ups)} (share between "
                     f"{r.min():.3g} and {r.max():.3g} on the grid)")
        out[f"{g:g}"] = {"V(eps)": V, "V unconstrained": Vs, "V(eps)/V unconstrained": [v / Vs for v in V],
                         "trend": trend}
    return out


def findings(res: dict, cs: ConstrainedSettings) -> list[dict]:
    """The measured findings (not claims), each with a text and its numbers; a failed point gives an error entry."""
    out: list[dict] = []

    def add(id: str, make: Callable[[], tuple[str, dict]]) -> None:
        try:
            text, numbers = make()
            out.append({"id": id, "text": text, "numbers": numbers, "error": ""})
        except Exception as exc:
            out.append({"id": id, "text": "", "numbers": {}, "error": f"{type(exc).__name__}: {exc}"})

    def value():
        fv = forecast_value(res, cs)
        parts = [f"for gamma = {g} the forecast's value J_c(0) - J_c({g}) {d['trend']}" for g, d in fv.items()]
        return "Measured: " + "; ".join(parts) + ".", fv

    def saturated():
        b = baseline_table(res, cs)
        c, s = b["constrained"], b["saturated law"]
        rel = "below" if s["mc cost"] + s["mc halfwidth"] < c["cost"] else (
            "above" if s["mc cost"] - s["mc halfwidth"] > c["cost"] else "indistinguishable from")
        return (f"Measured at eps = {b['eps']:g}: the saturated law (never leaves the box) costs "
                f"{s['mc cost']:.6g} +- {s['mc halfwidth']:.2g} (95%), {rel} the best affine policy's "
                f"J_c = {c['cost']:.6g}, which may leave the box with probability eps per side and step; "
                f"J* = {b['J_star']:.6g}. The constrained program optimises over affine policies only "
                "(lqgf_opt.constrained.POLICY_CLASS), so a nonlinear law may beat it.", b)

    add("constrained-finding-forecast-value", value)
    add("constrained-finding-saturated", saturated)
    return out
