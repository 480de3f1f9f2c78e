"""Exact violation probabilities and budget values of any affine policy.

Under an affine policy ``a' z_t`` is Gaussian with mean ``a' zbar_t`` and
standard deviation ``||a' Phi_t||`` (see :mod:`.affine_response`), so::

    P(a' z_t > b) = Phi_N((a' zbar_t - b) / ||a' Phi_t||)          (exact)
    E sum_{t in S} z_t' M z_t = sum_{t in S} zbar_t' M zbar_t + ||M^{1/2} Phi_t||_F^2

With ``||a' Phi_t|| = 0`` the value ``a' z_t`` is deterministic and the
probability is 0 or 1.  These are computed from the policy's closed loop,
never from a solver's slack.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from scipy.special import ndtr

from ..model.constraints import ChanceConstraint, ExpectedConstraint
from ..model.problem import Problem
from .affine_response import run_impulses

__all__ = ["ConstraintValues", "PolicyConstraintReport", "exact_constraint_values"]


@dataclass(frozen=True, eq=False)
class ConstraintValues:
    """Exact values of one constraint under one policy.

    Attributes
    ----------
    constraint : ChanceConstraint or ExpectedConstraint
    mean : ndarray, shape (S,)
        Chance: ``a' E z_t`` per step.
    std : ndarray, shape (S,)
        Chance: ``||a' Phi_t||`` per step.
    probability : ndarray, shape (S,)
        Chance: the exact violation probability P(a' z_t > b) per step.
    value : float
        Budget: E sum z_t' M z_t (NaN for a chance constraint).
    per_step : ndarray, shape (S,)
        Budget: each step's share of ``value``.
    """

    constraint: Any
    mean: np.ndarray
    std: np.ndarray
    probability: np.ndarray
    value: float
    per_step: np.ndarray

    @property
    def satisfied(self) -> bool:
        c = self.constraint
        if c.type == "chance":
            return bool(np.all(self.probability <= c.risk))
        return bool(self.value <= c.budget)

    @property
    def worst(self) -> float:
        """Largest violation probability (chance) or the value (budget)."""
        return float(np.max(self.probability)) if self.constraint.type == "chance" else self.value

    def as_dict(self) -> dict[str, Any]:
        c = self.constraint
        out: dict[str, Any] = {"index": int(c.index), "type": c.type, "signal": c.signal,
                               "steps": list(c.steps)}
        if c.origin is not None:
            out["box"] = dict(c.origin)
        if c.type == "chance":
            out.update(risk=float(c.risk), bound=float(c.bound),
                       coefficients=c.coefficients.tolist(),
                       probability=[float(p) for p in self.probability],
                       max_probability=float(np.max(self.probability)))
        else:
            out.update(value=float(self.value), budget=float(c.budget))
        out["satisfied"] = self.satisfied
        return out


@dataclass(frozen=True, eq=False)
class PolicyConstraintReport:
    """Exact constraint values and the exact cost of one policy.

    Attributes
    ----------
    policy : str
    cost : float
        Exact E J of the policy (mean part included).
    values : tuple of ConstraintValues
        One per (expanded) constraint, in declaration order.
    """

    policy: str
    cost: float
    values: tuple

    @property
    def satisfied(self) -> bool:
        return all(v.satisfied for v in self.values)

    def as_dict(self) -> dict[str, Any]:
        return {"policy": self.policy, "cost": float(self.cost), "satisfied": self.satisfied,
                "constraints": [v.as_dict() for v in self.values]}


def exact_constraint_values(
    policy: Any,
    problem: Problem,
    constraints: Sequence | None = None,
    *,
    name: str = "policy",
) -> PolicyConstraintReport:
    """Exact violation probabilities, budget values and cost of an affine policy.

    Parameters
    ----------
    policy : Policy
        Any affine policy object (``reset`` / ``step``), e.g. the closed-form
        controller, a baseline from :func:`lqgf_opt.simulation.policies.make_policy`
        or the constrained solution's ``.policy()``.
    problem : Problem
    constraints : sequence, optional
        Defaults to ``problem.constraints``.
    name : str

    Returns
    -------
    PolicyConstraintReport

    Raises
    ------
    ValidationError
        The policy is not affine.

    Examples
    --------
    >>> from lqgf_opt import load_problem, solve
    >>> prob = load_problem("examples/robot_constrained.json")  # doctest: +SKIP
    >>> rep = exact_constraint_values(solve(prob.unconstrained()).controller(), prob)  # doctest: +SKIP
    """
    cons = tuple(problem.constraints if constraints is None else constraints)
    s = problem.system
    acc: list[dict] = []
    for c in cons:
        S = len(c.steps)
        acc.append({"pos": {t: i for i, t in enumerate(c.steps)}, "mean": np.zeros(S),
                    "std": np.zeros(S), "per": np.zeros(S)})
    cost = [0.0]
    by_key: dict[tuple[str, int], list[int]] = {}
    for i, c in enumerate(cons):
        for t in c.steps:
            by_key.setdefault((c.signal, t), []).append(i)

    def visit(signal: str, t: int, mean: np.ndarray, Phi: np.ndarray) -> None:
        W = s.Q[t] if signal == "x" else s.R[t]
        cost[0] += float(mean @ W @ mean + np.einsum("ai,ab,bi->", Phi, W, Phi))
        for i in by_key.get((signal, t), []):
            c, a = cons[i], acc[i]
            p = a["pos"][t]
            if isinstance(c, ChanceConstraint):
                a["mean"][p] = float(c.coefficients @ mean)
                a["std"][p] = float(np.linalg.norm(c.coefficients @ Phi))
            else:
                M = c.weight
                a["per"][p] = float(mean @ M @ mean + np.einsum("ai,ab,bi->", Phi, M, Phi))

    run_impulses(policy, s, problem.forecast, visit, name=name)
    out = []
    for c, a in zip(cons, acc):
        if isinstance(c, ChanceConstraint):
            mean, std = a["mean"], a["std"]
            with np.errstate(divide="ignore", invalid="ignore"):
                zs = np.where(std > 0, (mean - c.bound) / np.where(std > 0, std, 1.0), 0.0)
            prob = np.where(std > 0, ndtr(zs), (mean > c.bound).astype(float))
            out.append(ConstraintValues(c, mean, std, prob, float("nan"), np.zeros(0)))
        else:
            out.append(ConstraintValues(c, np.zeros(0), np.zeros(0), np.zeros(0),
                                        float(a["per"].sum()), a["per"]))
    return PolicyConstraintReport(policy=name, cost=cost[0], values=tuple(out))
