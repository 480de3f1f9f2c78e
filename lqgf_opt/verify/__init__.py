"""Verification of the closed form against independent computations.

:mod:`lqgf_opt.verify.crosscheck` compares the closed-form solution with the
stacked convex program (:mod:`lqgf_opt.stacked`); :mod:`lqgf_opt.verify.closed_loop`
propagates the closed-form controller's closed loop into response matrices.
"""

from .closed_loop import ClosedLoopResponses, closed_loop_responses
from .crosscheck import TOLERANCES, Check, VerifyReport, compare, verify

__all__ = [
    "Check", "ClosedLoopResponses", "TOLERANCES", "VerifyReport", "closed_loop_responses",
    "compare", "verify",
]
