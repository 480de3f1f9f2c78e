"""Exact costs of policies by name: one, several, and the value of the forecast split into its parts."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Iterable

from ...exceptions import ValidationError, missing_dependency
from ..policies import LinearPolicy, default_policy_names, linear_policy, max_lookahead, resolve_policy
from ..policies.adjoint import AdjointPolicy
from ..policies.registry import REGISTRY, parse_policy_name
from .adjoint import evaluate_adjoint
from .propagate import ExactCost, evaluate_linear

if TYPE_CHECKING:
    from ...closed_form.solution import Solution
    from ...model.problem import Problem

__all__ = ["exact_cost", "evaluate_policies", "ForecastValue", "forecast_value", "PROGRESS_MIN_STEPS"]

#: Evaluations of at least this many policy-steps (policies x T) show a progress bar on a
#: terminal; about 0.15 ms per step at n = 4 (benchmarks/bench_montecarlo.py), so a few seconds.
PROGRESS_MIN_STEPS = 10_000


def _solution(source: Any) -> "Solution":
    from ...model.problem import Problem
    from ...closed_form.solution import Solution
    from ...closed_form.solver import solve

    if isinstance(source, Solution):
        return source
    if isinstance(source, Problem):
        return solve(source)
    raise ValidationError(f"source: expected a Problem or a Solution, found {type(source).__name__}")


def exact_cost(source: "Problem | Solution",
               policy: "str | LinearPolicy | AdjointPolicy" = "optimal") -> ExactCost:
    """Exact expected cost of a built-in policy (by name), a LinearPolicy or an AdjointPolicy.

    A built-in name whose registry entry has a compact (adjoint) form, such as
    ``earliest``, is evaluated in that form: O(T) instead of O(T^2) gains.

    Parameters
    ----------
    source : Problem or Solution
    policy : str, LinearPolicy or AdjointPolicy, default "optimal"

    Returns
    -------
    ExactCost

    Raises
    ------
    ValidationError
        Unknown name, or a policy that is not linear (only linear policies
        have an exact evaluation; simulate the others).

    Examples
    --------
    >>> from lqgf_opt import LQGSystem, Forecast, Problem, solve
    >>> prob = Problem(LQGSystem.create(1, 1, 1, 1, 1, 1, 1, horizon=20),
    ...                Forecast.window(1, horizon=20, H=20, gamma=0.5, alpha=1.0))
    >>> sol = solve(prob)
    >>> abs(exact_cost(sol, "classical").total - sol.cost.classical) < 1e-10 * sol.cost.classical
    True
    """
    from ..policies import check_linear_policy

    sol = _solution(source)
    if isinstance(policy, LinearPolicy):
        check_linear_policy(policy, sol.system, sol.forecast)
        return evaluate_linear(policy)
    if isinstance(policy, AdjointPolicy):
        check_linear_policy(policy, sol.system, sol.forecast)
        return evaluate_adjoint(policy)
    if isinstance(policy, str):
        kind, h = parse_policy_name(policy)
        compact = REGISTRY[kind].compact
        if compact is not None:
            return evaluate_adjoint(compact(policy, sol, h))
        return evaluate_linear(linear_policy(policy, sol))
    name, _, lin = resolve_policy(policy, sol, runnable=False)
    if lin is None:
        raise ValidationError(
            f"policy {name!r}: only linear policies (built-in names or LinearPolicy) have an exact "
            "evaluation; use simulate() for this one"
        )
    return evaluate_linear(lin)


def evaluate_policies(
    source: "Problem | Solution", policies: Iterable["str | LinearPolicy"] | None = None,
    *, progress: bool | None = None,
) -> dict[str, ExactCost]:
    """Exact costs of several policies (all built-in ones by default).

    Parameters
    ----------
    source : Problem or Solution
    policies : iterable of str or LinearPolicy, optional
        Default :func:`lqgf_opt.simulation.policies.default_policy_names`.
    progress : bool, optional
        Show a tqdm progress bar (one tick per policy) on stderr.  Default:
        only when stderr is a terminal and the evaluation has at least
        :data:`PROGRESS_MIN_STEPS` policy-steps.

    Returns
    -------
    dict
        Policy name -> :class:`ExactCost`, in the order asked for.

    Raises
    ------
    ValidationError
        An unknown policy name.
    MissingDependencyError
        ``progress=True`` without tqdm.

    Examples
    --------
    >>> from lqgf_opt import LQGSystem, Forecast, Problem
    >>> prob = Problem(LQGSystem.create(1, 1, 1, 1, 1, 1, 1, horizon=10),
    ...                Forecast.window(1, horizon=10, H=2, gamma=0.5, alpha=1.0))
    >>> costs = evaluate_policies(prob)
    >>> list(costs)
    ['optimal', 'classical', 'filter-only', 'truncated-1', 'truncated-2', 'earliest']
    >>> costs["earliest"].total <= costs["optimal"].total <= costs["classical"].total
    True
    """
    sol = _solution(source)
    names = list(default_policy_names(sol.forecast) if policies is None else policies)
    for p in names:
        if isinstance(p, str):
            parse_policy_name(p)  # a bad name fails before any work
    bar = _progress_bar(progress, len(names) * sol.system.T, len(names))
    out: dict[str, ExactCost] = {}
    try:
        for p in names:
            if bar is not None:
                bar.set_postfix_str(p if isinstance(p, str) else getattr(p, "name", ""), refresh=False)
            res = exact_cost(sol, p)
            out[res.policy] = res
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    return out


def _progress_bar(progress: bool | None, steps: int, total: int) -> Any:
    show = progress
    if show is None:
        show = steps >= PROGRESS_MIN_STEPS and sys.stderr.isatty()
    if not show:
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        if progress:
            raise missing_dependency("tqdm", "progress") from None
        return None
    return tqdm(total=total, unit="policy", desc="evaluate", file=sys.stderr, leave=False)


@dataclass(frozen=True)
class ForecastValue:
    """The value of the forecast and of its parts, from exact policy costs.

    Attributes
    ----------
    classical, filter_only, optimal, earliest : float
        Exact expected costs of those policies.
    truncated : dict of int to float
        h -> exact cost of truncated-h, h = 1..max lookahead.
    value : float
        classical - optimal.
    value_filter : float
        classical - filter_only: what using the forecast in the filter is worth.
    value_feedforward : float
        filter_only - optimal: what the feedforward adds.
    value_by_depth : dict of int to float
        h -> cost(truncated-(h-1)) - cost(truncated-h), with truncated-0 =
        filter-only: the worth of the h-th step of lookahead.
    value_earlier : float
        optimal - earliest: what revealing everything at t = 0 would add.
    """

    classical: float
    filter_only: float
    optimal: float
    earliest: float
    truncated: dict
    value: float
    value_filter: float
    value_feedforward: float
    value_by_depth: dict
    value_earlier: float

    def to_json(self) -> dict[str, Any]:
        return {
            "classical": self.classical, "filter_only": self.filter_only, "optimal": self.optimal,
            "earliest": self.earliest, "truncated": {str(h): c for h, c in self.truncated.items()},
            "value": self.value, "value_filter": self.value_filter,
            "value_feedforward": self.value_feedforward,
            "value_by_depth": {str(h): c for h, c in self.value_by_depth.items()},
            "value_earlier": self.value_earlier,
        }


def forecast_value(source: "Problem | Solution") -> ForecastValue:
    """Exact value of the forecast, split into filter, feedforward and lookahead depth.

    Parameters
    ----------
    source : Problem or Solution

    Returns
    -------
    ForecastValue

    Examples
    --------
    >>> from lqgf_opt import LQGSystem, Forecast, Problem
    >>> prob = Problem(LQGSystem.create(1, 1, 1, 1, 1, 1, 1, horizon=10),
    ...                Forecast.window(1, horizon=10, H=2, gamma=0.5, alpha=1.0))
    >>> v = forecast_value(prob)
    >>> sorted(v.value_by_depth)
    [1, 2]
    >>> abs(v.value - (v.value_filter + v.value_feedforward)) < 1e-12 * v.classical
    True
    """
    sol = _solution(source)
    cost = {name: exact_cost(sol, name).total for name in ("classical", "filter-only", "optimal", "earliest")}
    hmax = max_lookahead(sol.forecast)
    trunc = {h: exact_cost(sol, f"truncated-{h}").total for h in range(1, hmax + 1)}
    prev = cost["filter-only"]
    depth = {}
    for h in range(1, hmax + 1):
        depth[h] = prev - trunc[h]
        prev = trunc[h]
    return ForecastValue(
        classical=cost["classical"], filter_only=cost["filter-only"], optimal=cost["optimal"],
        earliest=cost["earliest"], truncated=trunc,
        value=cost["classical"] - cost["optimal"],
        value_filter=cost["classical"] - cost["filter-only"],
        value_feedforward=cost["filter-only"] - cost["optimal"],
        value_by_depth=depth, value_earlier=cost["optimal"] - cost["earliest"],
    )
