"""Constrained problems: chance constraints and expected budgets, solved by the stacked program.

The stacked causal-feedback program (:mod:`lqgf_opt.stacked`) becomes the
solver: it finds the best causal *affine* policy under the constraints
(:func:`solve_constrained`); exact violation probabilities come from that
policy's Gaussian closed loop (:mod:`lqgf_opt.simulation.violations`).
``lqgf_opt.solve(problem)`` dispatches here when the problem declares
constraints.
"""

from __future__ import annotations

from .policy import AffinePolicy
from .solution import POLICY_CLASS, ConstrainedCost, ConstrainedSolution
from .solve import BACKENDS, describe_constraint, solve_constrained

__all__ = ["AffinePolicy", "ConstrainedCost", "ConstrainedSolution", "POLICY_CLASS", "BACKENDS",
           "describe_constraint", "solve_constrained"]
