"""Errata and ambiguities of the source, each with the numbers that decide it.

The list comes from deriving every recursion from the dynamic program
(``docs/theory.md``) and comparing with the printed equations.  The
evidence functions compute, on the paper's own examples, what the printed
form would give against what the corrected form gives, next to the
independent stacked program and exact policy evaluation.
"""

from __future__ import annotations

import traceback
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from .claims import _plain
from .context import ROBOT_WEIGHTS, Context

__all__ = ["Erratum", "ERRATA", "collect_errata"]


@dataclass(frozen=True)
class Erratum:
    id: str
    location: str
    kind: str            # "wrong", "garbled", "ambiguous", "missing"
    printed: str
    corrected: str
    evidence: Callable[[Context], dict[str, Any]]


def _program_cost(ctx: Context, name: str) -> float | None:
    progs = [p for p in ctx.verify(name).programs if p.backend == "cvxpy"]
    return float(progs[0].cost) if progs else None


def _eq20(ctx: Context) -> dict[str, Any]:
    prob = ctx.example("robot")
    sol = ctx.solution(prob)
    s, fc = prob.system, prob.forecast
    P1 = sol.P[1:]
    Lam = s.B @ sol.F  # B S^-1 B'
    PLP = P1 @ Lam @ P1
    printed_tt = P1 - PLP @ s.A
    derived_tt = P1 - PLP
    asym = float(np.abs(printed_tt - np.swapaxes(printed_tt, 1, 2)).max() / np.abs(printed_tt).max())
    # The printed case shifts N_t(hat-w_t^(t)), hence every N_0(hat-w_t^(tau)) of that t, by P Lam P (I - A)
    shift = (printed_tt - derived_tt)[fc.t]
    J_printed = sol.cost.total + float(np.einsum("kij,kji->", shift, fc.cov))
    Jp = _program_cost(ctx, "robot")
    return {"example": "robot (A != I)", "J* derived": sol.cost.total, "J* with printed Eq. 20": J_printed,
            "J stacked program (independent)": Jp,
            "relative error derived": abs(sol.cost.total - Jp) / Jp,
            "relative error printed": abs(J_printed - Jp) / Jp,
            "max relative asymmetry of the printed N_t(hat-w_t^(t))": asym}


def _wtt(ctx: Context) -> dict[str, Any]:
    prob = ctx.example("robot")
    from lqgf_opt.closed_form.solver import solve

    early = solve(prob.system, prob.forecast.earliest()).cost.total
    return {"J* (causal, corrected definition)": ctx.solution(prob).cost.total,
            "J stacked program over causal policies": _program_cost(ctx, "robot"),
            "J if every portion were known from tau = 0 (printed reading)": early}


def _eq22(ctx: Context) -> dict[str, Any]:
    J1 = ctx.solution(ctx.example("scalar_R1")).cost.total
    J100 = ctx.solution(ctx.example("scalar_R100")).cost.total
    return {"robot: shape of Q vs shape of u": "Q is 4 x 4, u_t has 2 entries: u'Qu is undefined",
            "scalar J*, R = 1 (= J* if the stage cost were u'Qu with Q = 1)": J1,
            "scalar J*, R = 100": J100,
            "J stacked program, R = 100 (u'Ru)": _program_cost(ctx, "scalar_R100")}


def _jt(ctx: Context) -> dict[str, Any]:
    from lqgf_opt.simulation.evaluation import exact_cost

    sol = ctx.solution(ctx.example("robot"))
    first = float(exact_cost(sol, "optimal").per_step[0])
    return {"E[x_0'Q_0 x_0 + u_0'R_0 u_0] under the optimal law (dropped by a sum from i = 1)": first,
            "J*": sol.cost.total}


def _eq12(ctx: Context) -> dict[str, Any]:
    from lqgf_opt.simulation.evaluation import exact_cost

    prob = ctx.example("robot")
    sol = ctx.solution(prob)
    s = prob.system
    term0 = float(np.trace((s.Q[0] - sol.P[0]) @ sol.Sigma_classical[0]))
    exact = float(exact_cost(sol, "classical").total)
    return {"classical J, J_est summed from t = 0": sol.cost.classical,
            "classical J, J_est summed from t = 1": sol.cost.classical - term0,
            "exact evaluation of the classical LQG policy (no formula)": exact,
            "Tr((Q_0 - P_0) Sigma_0)": term0}


def _eq18(ctx: Context) -> dict[str, Any]:
    out = {}
    for name in ("scalar_R1", "robot"):
        out[name] = {"J* from Eq. 25 (revealed portions as arguments)": ctx.solution(ctx.example(name)).cost.total,
                     "J stacked program": _program_cost(ctx, name)}
    return out


def _window(ctx: Context) -> dict[str, Any]:
    out = {}
    for conv in ("lookahead", "ratio"):
        prob = ctx.robot(gamma=0.5, alpha=2.0, convention=conv)
        out[conv] = {"portions": prob.forecast.K, "J* (robot, gamma=0.5, alpha=2)": ctx.solution(prob).cost.total}
    out["Fig. 2 claims under both conventions"] = "see claims fig2a-monotone-*, fig2b-jest-*"
    return out


def _eq27(ctx: Context) -> dict[str, Any]:
    return {w: {"J* (gamma=0.5, alpha=1)": ctx.solution(ctx.robot(w)).cost.total,
                "J classical": ctx.solution(ctx.robot(w)).cost.classical}
            for w in ROBOT_WEIGHTS} | {"Fig. 2 claims per choice": "see claims fig2a-monotone-*, fig2b-jest-*"}


def _remark3(ctx: Context) -> dict[str, Any]:
    prob = ctx.example("robot")
    sol = ctx.solution(prob)
    fc = prob.forecast
    last = np.nonzero((fc.t[1:] == fc.t[:-1]) & (fc.tau[1:] == fc.t[1:]))[0]
    gaps = np.linalg.eigvalsh(sol.N0[last + 1] - sol.N0[last])
    return {"min eig N0(t,t) - N0(t,t-1), over t": float(gaps.min()),
            "max eig N0(t,t) - N0(t,t-1), over t": float(gaps.max())}


def _caption(ctx: Context) -> dict[str, Any]:
    return {"numerical evidence": "none needed: the text assigns (a) to J* and (b) to J_est, the caption "
            "says the right panel is J*; lqgf reproduce draws (a) J* on the left."}


ERRATA: list[Erratum] = [
    Erratum("eq20-first-case", "Eq. 20, first case", "wrong",
            "N_t(hat-w_i^(tau)) = P_{t+1} - P_{t+1} B (R + B'P_{t+1}B)^{-1} B' P_{t+1} A, for i > t",
            "N_t(hat-w_t^(tau)) = P_{t+1} - P_{t+1} B (R + B'P_{t+1}B)^{-1} B' P_{t+1}, for i = t "
            "(no trailing A; the case is i = t). Invisible in Fig. 1, where A = 1.", _eq20),
    Erratum("what-definition", "Sec. III-A, definition after Eq. 14", "wrong",
            "hat-w_{t|t'} = sum_{tau=0}^{t} hat-w_t^(tau)",
            "hat-w_{t|t'} = sum_{tau=0}^{t'} hat-w_t^(tau): only portions revealed by t' are known then.",
            _wtt),
    Erratum("eq22-stage-cost", "Eq. 22", "wrong",
            "x_t'Q x_t + u_t'Q u_t", "x_t'Q x_t + u_t'R u_t", _eq22),
    Erratum("jt-definition", "Definition of J_t^* (before Theorem 3.1)", "garbled",
            "sum_{i=1}^{T-1} (x_i'Q x_i + u_i'R u_i) + x_N'Q x_N",
            "sum_{i=t}^{T-1} (x_i'Q x_i + u_i'R u_i) + x_T'Q x_T", _jt),
    Erratum("eq12-jest-limit", "Eq. 12 (J_est of classical LQG)", "garbled",
            "sum_{t=1}^{T} Tr((Q - P_t) Sigma_t) (one of the OCR renderings)",
            "sum_{t=0}^{T} Tr((Q - P_t) Sigma_t) + sum_{t=1}^{T} Tr(P_t A Sigma_{t-1} A')", _eq12),
    Erratum("eq18-index-set", "Eq. 18", "ambiguous",
            "quadratic forms over t <= tau <= i (portions not yet revealed at t)",
            "quadratic forms over tau <= t <= i (revealed portions are the arguments of J_t^*); later "
            "portions enter the constant as Tr(N hat-W) when they are revealed.", _eq18),
    Erratum("window-convention", "Sec. III-A remark 3 vs Sec. IV-B", "ambiguous",
            "remark: hat-w_t^(tau) = 0 for tau <= t-H (H reveal times); Sec. IV-B: hat-W^(tau-1) = "
            "alpha hat-W^(tau) for max{0,t-H+1} <= tau <= t-1 (reaches tau = t-H: H+1 reveal times)",
            "a documented parameter: convention='lookahead' (default, H reveal times) or 'ratio' (H+1).",
            _window),
    Erratum("eq27-missing", "Eq. 27 (robot Q, R)", "missing",
            "(absent from the source)",
            "unknown; lqgf-opt uses Q = I, R = I by default and checks the Fig. 2 claims under "
            + ", ".join(ROBOT_WEIGHTS) + ".", _eq27),
    Erratum("remark3-range", "Sec. III-C, remark 3", "ambiguous",
            "N_0(hat-w_t^(tau-1)) <= ... = N_0(hat-w_t^(tau)), for all 0 < tau < t",
            "holds for all 0 < tau <= t (tau = t included).", _remark3),
    Erratum("fig2-caption", "Fig. 2 caption", "wrong",
            "The right and left figures plot the values of J* and J_est respectively",
            "left (a): J*; right (b): J_est, as the text says.", _caption),
]


def collect_errata(ctx: Context) -> list[dict[str, Any]]:
    """Evaluate the evidence of every erratum (a failing evidence is reported, not hidden)."""
    out = []
    for e in ERRATA:
        ctx.progress(f"erratum {e.id}")
        try:
            evidence, error = _plain(e.evidence(ctx)), ""
        except Exception as exc:
            evidence, error = {}, f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=3)}"
        out.append({"id": e.id, "location": e.location, "kind": e.kind, "printed": e.printed,
                    "corrected": e.corrected, "evidence": evidence, "error": error})
    return out
