"""The problem: the system (:class:`LQGSystem`), the forecast model
(:class:`Forecast`) and problem files (:func:`load_problem`).  Both routes,
closed form and stacked program, read only these.
"""

from .forecast import Forecast
from .problem import Problem, load_problem, parse_problem
from .revisions import RevisionTracker, portions_from_revisions
from .system import LQGSystem

__all__ = [
    "LQGSystem", "Forecast", "Problem", "load_problem", "parse_problem",
    "RevisionTracker", "portions_from_revisions",
]
