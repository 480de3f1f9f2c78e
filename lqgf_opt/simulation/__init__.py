"""Running policies: baseline and linear policies, the Monte Carlo engine and
the exact (covariance-propagation) evaluator.

Subpackages and modules:

- :mod:`~lqgf_opt.simulation.policies`: the built-in policy names (one
  registry), :class:`LinearPolicy` and the runnable baseline controllers;
- :mod:`~lqgf_opt.simulation.montecarlo`: :func:`simulate`, the seeded,
  vectorised Monte Carlo of the closed loop;
- :mod:`~lqgf_opt.simulation.evaluation`: exact expected costs of linear
  policies.

The policy protocol they run is :mod:`lqgf_opt.policy`.
"""

from ..policy import BatchedPolicy, LinearLoop, Policy
from .evaluation import (
    ExactCost,
    ForecastValue,
    evaluate_adjoint,
    evaluate_linear,
    evaluate_policies,
    exact_cost,
    forecast_value,
)
from .montecarlo import BLOCK, MonteCarloResult, Trajectories, simulate
from .policies import (
    BUILTIN_POLICIES,
    REGISTRY,
    AdjointFeedforward,
    AdjointPolicy,
    EarliestController,
    LinearController,
    LinearPolicy,
    PolicyKind,
    TruncatedController,
    default_policy_names,
    linear_policy,
    make_policy,
    parse_policy_name,
    resolve_policy,
)

__all__ = [
    "Policy", "BatchedPolicy", "LinearLoop",
    "BUILTIN_POLICIES", "REGISTRY", "PolicyKind", "LinearPolicy", "AdjointPolicy", "AdjointFeedforward", "LinearController",
    "TruncatedController", "EarliestController", "default_policy_names", "linear_policy",
    "make_policy", "parse_policy_name", "resolve_policy",
    "BLOCK", "MonteCarloResult", "Trajectories", "simulate",
    "ExactCost", "ForecastValue", "evaluate_linear", "evaluate_adjoint", "evaluate_policies", "exact_cost", "forecast_value",
]
