"""The registry of the paper's claims, each with a check that can fail.

Each claim names its source in the paper, states what the paper says, says
how lqgf-opt checks it, and returns the numbers it measured together with
PASS or FAIL.  A check that raises is reported as FAIL with the error; it is
never skipped.
"""

from __future__ import annotations

import traceback
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from .context import ROBOT_WEIGHTS, Context

__all__ = ["Claim", "ClaimResult", "CLAIMS", "claim", "run_claims",
           "FLAT_THRESHOLD", "MC_SIGMAS"]

#: A relative change of N_0 between neighbouring reveal times below this is
#: "barely changes" (Fig. 1(a)); above it, an "obvious difference" (Fig. 1(c)).
FLAT_THRESHOLD = 0.01
#: Monte Carlo agreement: |mean - J*| within this many standard errors.
MC_SIGMAS = 4.0
SCALAR = ("scalar_R1", "scalar_R100")
EXAMPLES = SCALAR + ("robot",)


@dataclass(frozen=True)
class Claim:
    id: str
    source: str
    statement: str
    method: str
    func: Callable[[Context], tuple[bool, dict[str, Any]]]


@dataclass
class ClaimResult:
    id: str
    source: str
    statement: str
    method: str
    passed: bool
    measured: dict[str, Any] = field(default_factory=dict)
    error: str = ""

    def to_json(self) -> dict[str, Any]:
        return {"id": self.id, "source": self.source, "statement": self.statement,
                "method": self.method, "passed": self.passed, "measured": _plain(self.measured),
                "error": self.error}


CLAIMS: list[Claim] = []


def claim(id: str, source: str, statement: str, method: str):
    """Register a check: ``func(ctx) -> (passed, measured)``."""
    def deco(func):
        if any(c.id == id for c in CLAIMS):
            raise ValueError(f"duplicate claim id {id!r}")
        CLAIMS.append(Claim(id, source, statement, method, func))
        return func
    return deco


def _plain(obj: Any) -> Any:
    """JSON-ready copy: numpy scalars/arrays to Python, floats rounded to 12 significant digits.

    Rounding keeps ``claims.json`` byte-identical across runs whose last bits
    differ only by BLAS summation order.
    """
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return float(f"{v:.12g}") if np.isfinite(v) else str(v)
    return obj


def run_claims(ctx: Context, claims: list[Claim] | None = None) -> list[ClaimResult]:
    """Run every claim (or the given ones); an exception is a FAIL, not a skip."""
    results = []
    for c in CLAIMS if claims is None else claims:
        ctx.progress(f"claim {c.id}")
        try:
            passed, measured = c.func(ctx)
            results.append(ClaimResult(c.id, c.source, c.statement, c.method, bool(passed), measured))
        except Exception as exc:  # a broken check must show as FAIL, loudly
            results.append(ClaimResult(c.id, c.source, c.statement, c.method, False, {},
                                       error=f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=3)}"))
    return results


# ---------------------------------------------------------------------------- helpers
def _n0_rel_steps(ctx: Context, name: str) -> tuple[np.ndarray, np.ndarray]:
    """Scalar example: relative neighbour steps [N0(t,tau) - N0(t,tau-1)] / N0(t,t).

    Returns the steps with tau < t-1 ("early") and the rest.
    """
    prob = ctx.example(name)
    sol = ctx.solution(prob)
    fc = prob.forecast
    grid = np.full((fc.T, fc.T), np.nan)
    grid[fc.t, fc.tau] = sol.N0[:, 0, 0]
    early, late = [], []
    for t in range(fc.T):
        for tau in range(1, t + 1):
            step = (grid[t, tau] - grid[t, tau - 1]) / grid[t, t]
            (early if tau < t - 1 else late).append(step)
    return np.array(early), np.array(late)


def _closed_form_ordering(ctx: Context, name: str) -> dict[str, float]:
    """Smallest eigenvalues of P_{t+1} - N_0 and N_0(tau) - N_0(tau-1), relative to max |P|."""
    prob = ctx.example(name)
    sol = ctx.solution(prob)
    fc = prob.forecast
    scale = max(float(np.abs(sol.P).max()), np.finfo(float).tiny)
    later = np.nonzero(fc.t[1:] == fc.t[:-1])[0] + 1  # portion later-1 is revealed one step earlier
    return {
        "min_eig(P_t+1 - N0)/||P||": float(np.linalg.eigvalsh(sol.P[fc.t + 1] - sol.N0).min()) / scale,
        "min_eig(N0(tau) - N0(tau-1))/||P||": (
            float(np.linalg.eigvalsh(sol.N0[later] - sol.N0[later - 1]).min()) / scale if later.size else 0.0),
    }


def _checks_summary(report: Any, prefixes: tuple[str, ...]) -> tuple[bool, dict[str, Any]]:
    rows = [c for c in report.checks if c.name.startswith(prefixes)]
    measured = {c.name: {"value": c.value, "bound": c.bound, "tolerance": c.tolerance, "passed": c.passed}
                for c in rows}
    return bool(rows) and all(c.passed for c in rows), measured


# ---------------------------------------------------------------------------- Theorem 3.1 / Eq. 25
for _name in EXAMPLES:
    def _program(ctx: Context, name: str = _name):
        rep = ctx.verify(name)
        ok, measured = _checks_summary(rep, ("cost",))
        measured["closed_form_cost"] = rep.closed_form_cost
        measured["programs"] = [{"backend": p.backend, "solver": p.solver, "cost": p.cost,
                                 "status": p.status} for p in rep.programs]
        backends = {p.backend for p in rep.programs}
        return ok and backends >= {"cvxpy", "casadi"} and rep.passed, measured

    claim(f"eq25-program-{_name}", "Theorem 3.1, Eq. 25",
          "J* of Eq. 25 is the optimal average cost over causal policies.",
          f"Closed-form J* against the independent stacked causal-feedback program "
          f"(CVXPY+Clarabel and CasADi, two solvers), |J_program - J*|/J* <= 1e-8, on {_name}.")(_program)

    def _law(ctx: Context, name: str = _name):
        return _checks_summary(ctx.verify(name), ("law",))

    claim(f"eq21-law-{_name}", "Theorem 3.1, Eq. 21",
          "The optimal law is LQR feedback on the forecast-aware estimate plus forecast feedforward.",
          f"Response of u to every primitive random vector, closed-form controller against the "
          f"program's optimum, relative Frobenius difference <= 1e-6 overall and per step, on {_name}.")(_law)

    def _mc(ctx: Context, name: str = _name):
        prob = ctx.example(name)
        J = ctx.solution(prob).cost.total
        res = ctx.monte_carlo(prob)
        z = res.z_score(J)
        return abs(z) <= MC_SIGMAS, {"J_star": J, "mc_mean": res.mean, "mc_stderr": res.stderr,
                                     "ci95": list(res.ci95), "z": z, "samples": res.samples,
                                     "seed": res.seed, "threshold_sigmas": MC_SIGMAS}

    claim(f"eq25-montecarlo-{_name}", "Theorem 3.1, Eq. 25",
          "J* is the expected cost of the closed loop under the optimal law.",
          f"Seeded Monte Carlo of the online controller on the true system, every noise portion "
          f"sampled and revealed at its tau; |mean - J*| <= {MC_SIGMAS:g} standard errors, on {_name}.")(_mc)

    def _order(ctx: Context, name: str = _name):
        measured = _closed_form_ordering(ctx, name)
        ok_prog, prog = _checks_summary(ctx.verify(name), ("ordering",))
        measured["program"] = prog
        ok = (measured["min_eig(P_t+1 - N0)/||P||"] >= -1e-9
              and measured["min_eig(N0(tau) - N0(tau-1))/||P||"] >= -1e-9 and ok_prog)
        return ok, measured

    claim(f"remarks23-ordering-{_name}", "Sec. III-C, remarks 2 and 3 after Eq. 25",
          "N_0(hat-w_t^(tau)) <= P_{t+1} for every portion, and an earlier forecast is worth at "
          "least as much: N_0(hat-w_t^(tau-1)) <= N_0(hat-w_t^(tau)).",
          f"Minimum eigenvalues of P_{{t+1}} - N_0 and of N_0(tau) - N_0(tau-1), from the closed form "
          f"and from the program's own N_0 and P numbers, >= -1e-9 ||P||, on {_name}.")(_order)


# ---------------------------------------------------------------------------- remark 1
@claim("remark1-jest", "Sec. III-C, remark 1 after Eq. 25",
       "A forecast makes the estimation cost J_est smaller than in the classical Eq. 12.",
       "J_est with the forecast-aware filter against J_est of the classical filter (W = tilde-W + "
       "hat-W), on every example and on the robot for every gamma > 0 of the Fig. 2 grid.")
def _remark1(ctx: Context):
    measured, ok = {}, True
    for name in EXAMPLES:
        c = ctx.solution(ctx.example(name)).cost
        measured[name] = {"J_est": c.est, "J_est_classical": c.classical_est}
        ok &= c.est < c.classical_est
    worst = -np.inf
    for g in ctx.settings.gammas:
        if g > 0:
            c = ctx.solution(ctx.robot(gamma=g)).cost
            worst = max(worst, c.est - c.classical_est)
    measured["robot_grid_max(J_est - J_est_classical)"] = worst
    return ok and worst < 0, measured


# ---------------------------------------------------------------------------- Fig. 1
@claim("fig1-bounds", "Sec. IV-A, Fig. 1(a), 1(b)",
       "For R = 1, N_0(hat-w_t^(tau)) <= 0.62 for all tau <= t and P_t >= 1 for all t.",
       "Closed form on the scalar example, every declared (t, tau) and every t.")
def _fig1_bounds(ctx: Context):
    sol = ctx.solution(ctx.example("scalar_R1"))
    mx, mn = float(sol.N0.max()), float(sol.P.min())
    return mx <= 0.62 and mn >= 1.0, {"max N0": mx, "min P": mn}


@claim("fig1-flat-R1", "Sec. IV-A, Fig. 1(a)",
       "For R = 1 and fixed t, N_0(hat-w_t^(tau)) barely changes for tau < t-1: knowing the "
       "forecast earlier brings nearly no advantage; H = 1 or 2 is good enough.",
       f"Relative neighbour step [N_0(t,tau) - N_0(t,tau-1)] / N_0(t,t) for tau < t-1: its maximum "
       f"must stay below {FLAT_THRESHOLD:.0%} (our reading of 'barely').")
def _fig1_flat(ctx: Context):
    early, late = _n0_rel_steps(ctx, "scalar_R1")
    return early.max() < FLAT_THRESHOLD, {
        "max step, tau < t-1": early.max(), "median step, tau < t-1": np.median(early),
        "min step, tau >= t-1": late.min(), "max step, tau >= t-1": late.max(),
        "threshold": FLAT_THRESHOLD}


@claim("fig1-distinct-R100", "Sec. IV-A, Fig. 1(c)",
       "For R = 100 there is an obvious difference between N_0(hat-w_t^(tau-1)) and "
       "N_0(hat-w_t^(tau)) for most neighbouring (t, tau-1), (t, tau): an early forecast matters.",
       f"Share of neighbouring pairs whose relative step exceeds {FLAT_THRESHOLD:.0%} must exceed 50%; "
       "also reported against R = 1.")
def _fig1_distinct(ctx: Context):
    e100, l100 = _n0_rel_steps(ctx, "scalar_R100")
    e1, l1 = _n0_rel_steps(ctx, "scalar_R1")
    all100, all1 = np.concatenate([e100, l100]), np.concatenate([e1, l1])
    share = float(np.mean(all100 > FLAT_THRESHOLD))
    return share > 0.5, {"share of steps > threshold, R=100": share,
                         "share of steps > threshold, R=1": float(np.mean(all1 > FLAT_THRESHOLD)),
                         "median step, R=100": np.median(all100), "median step, R=1": np.median(all1),
                         "threshold": FLAT_THRESHOLD}


# ---------------------------------------------------------------------------- Fig. 2
def _fig2_grid(ctx: Context, weights: str, convention: str) -> tuple[np.ndarray, np.ndarray]:
    s = ctx.settings
    J = np.array([[ctx.solution(ctx.robot(weights, gamma=g, alpha=a, convention=convention)).cost.total
                   for g in s.gammas] for a in s.alphas])
    E = np.array([[ctx.solution(ctx.robot(weights, gamma=g, alpha=a, convention=convention)).cost.est
                   for g in s.gammas] for a in s.alphas])
    return J, E


for _w in ROBOT_WEIGHTS:
    def _fig2a(ctx: Context, weights: str = _w):
        measured, ok = {}, True
        for conv in ("lookahead", "ratio"):
            J, _ = _fig2_grid(ctx, weights, conv)
            dg = np.diff(J, axis=1)              # along gamma, each alpha
            da = np.diff(J[:, 1:], axis=0)        # along alpha, each gamma > 0
            measured[conv] = {"max dJ*/step in gamma": dg.max(), "max dJ*/step in alpha (gamma>0)": da.max(),
                              "J*(gamma=0)": J[0, 0], "J*(gamma=1, largest alpha)": J[-1, -1]}
            ok &= bool(dg.max() < 0 and da.max() < 0)
        return ok, measured

    claim(f"fig2a-monotone-{_w}", "Sec. IV-B, Fig. 2(a)",
          "Larger gamma and larger alpha both lead to a lower J*.",
          f"J* on the (alpha, gamma) grid strictly decreasing along gamma for every alpha and along "
          f"alpha for every gamma > 0, under both window conventions, with Eq. 27 taken as {_w}.")(_fig2a)

    def _fig2b(ctx: Context, weights: str = _w):
        measured, ok = {}, True
        for conv in ("lookahead", "ratio"):
            _, E = _fig2_grid(ctx, weights, conv)
            spread = float(np.max(np.abs(E - E[0])) / np.max(np.abs(E)))
            dg = np.diff(E[0])
            measured[conv] = {"max dJ_est/step in gamma": dg.max(), "max relative spread over alpha": spread,
                              "J_est(gamma=0)": E[0, 0], "J_est(gamma=1)": E[0, -1]}
            ok &= bool(dg.max() < 0 and spread <= 1e-12)
        return ok, measured

    claim(f"fig2b-jest-{_w}", "Sec. IV-B, Fig. 2(b)",
          "J_est decreases with gamma and does not depend on how hat-W_t is spread over tau (alpha).",
          f"J_est strictly decreasing along gamma; relative spread over alpha <= 1e-12, under both "
          f"window conventions, with Eq. 27 taken as {_w}.")(_fig2b)


@claim("fig2a-montecarlo", "Sec. IV-B, Fig. 2(a)",
       "The plotted J* is the average cost achieved on the robot system.",
       f"Monte Carlo of the optimal law at the marked points of Fig. 2(a), each within "
       f"{MC_SIGMAS:g} standard errors of the closed form (Eq. 27 taken as Q = I, R = I).")
def _fig2_mc(ctx: Context):
    pts, ok = [], True
    for i, (g, a) in enumerate(ctx.settings.fig2_mc_points):
        prob = ctx.robot(gamma=g, alpha=a)
        J = ctx.solution(prob).cost.total
        res = ctx.monte_carlo(prob, samples=ctx.settings.fig2_mc_samples, seed_offset=100 + i)
        z = res.z_score(J)
        ok &= abs(z) <= MC_SIGMAS
        pts.append({"gamma": g, "alpha": a, "J_star": J, "mean": res.mean, "stderr": res.stderr,
                    "ci_low": res.ci95[0], "ci_high": res.ci95[1], "z": z, "samples": res.samples})
    return ok, {"points": pts}


# ---------------------------------------------------------------------------- the forecast's worth
@claim("value-baselines-robot", "Sec. III-C (discussion of Eq. 25)",
       "Using the forecast lowers the optimal cost; the optimal law beats policies that use less of it.",
       "Exact evaluation (no sampling) of the policies on the robot: optimal equals J* to 1e-10; "
       "classical, filter-only and "
       "truncated-h are >= J*, earliest (all portions at tau = 0) is <= J*, truncated-h is non-increasing "
       "in h and equals J* at h = H.")
def _baselines(ctx: Context):
    from lqgf_opt.simulation.evaluation import exact_cost

    prob = ctx.example("robot")
    sol = ctx.solution(prob)
    J = sol.cost.total
    names = ["optimal", "classical", "filter-only", "earliest"] + [f"truncated-{h}" for h in range(1, 6)]
    costs = {n: float(exact_cost(sol, n).total) for n in names}
    tol = 1e-9 * J
    trunc = [costs[f"truncated-{h}"] for h in range(1, 6)]
    ok = (abs(costs["optimal"] - J) <= 1e-10 * J and costs["classical"] >= J - tol and costs["filter-only"] >= J - tol
          and costs["earliest"] <= J + tol and all(b <= a + tol for a, b in zip(trunc, trunc[1:]))
          and abs(trunc[-1] - J) <= tol and all(c >= J - tol for c in trunc))
    return ok, {"J_star": J, **costs}
