"""Verification of the closed form against independent computations.

:mod:`lqgf_opt.verify.crosscheck` compares the closed-form solution, and the
controllers that run it, with the stacked convex program
(:mod:`lqgf_opt.stacked`) on every selected route;
:mod:`lqgf_opt.verify.attribution` decides who is wrong when checks fail.
Helpers: :mod:`.closed_loop` (the Solution's closed loop as response
matrices), :mod:`.policy_check` (impulse responses of a runnable policy),
:mod:`.forecast_check` (forecast-model invariants), :mod:`.checks` (the
metrics) and :mod:`.tolerances` (the table and ``--tol`` parsing).
"""

from .attribution import EXIT_STATUS, Attribution, attribute
from .checks import Check
from .closed_loop import ClosedLoopResponses, closed_loop_responses
from .crosscheck import compare, select_routes, verify
from .forecast_check import forecast_checks
from .policy_check import law_columns, policy_u_responses
from .report import ProgramRecord, VerifyReport
from .tolerances import TOLERANCES, merge_tolerances, parse_tolerances

__all__ = [
    "Attribution", "Check", "ClosedLoopResponses", "EXIT_STATUS", "ProgramRecord", "TOLERANCES",
    "VerifyReport", "attribute", "closed_loop_responses", "compare", "forecast_checks", "law_columns",
    "merge_tolerances", "parse_tolerances", "policy_u_responses", "select_routes", "verify",
]
