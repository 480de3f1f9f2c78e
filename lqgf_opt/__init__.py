"""lqgf-opt: LQG control with a time-varying disturbance forecast (Cheng & Tang).

The closed-form core needs only numpy and scipy.  Conventions are stated once
in ``docs/theory.md``.
"""

from .closed_form.controller import OnlineController
from .policy import Policy
from .exceptions import (
    DimensionError,
    ForecastError,
    LqgfError,
    MissingDependencyError,
    NotDetectableError,
    NotStabilizableError,
    OutputError,
    ProblemFileError,
    ProblemTooLargeError,
    SolverError,
    StationaryError,
    UnitCircleModeError,
    ValidationError,
)
from .model.forecast import Forecast
from .model.problem import Problem, load_problem, parse_problem
from .model.revisions import RevisionTracker, portions_from_revisions
from .closed_form.solution import Cost, Solution
from .closed_form.solver import solve
from .model.system import LQGSystem
from .model.stationary import StationaryForecast, StationarySystem
from .closed_form.stationary_solution import StationaryCost, StationarySolution
from .closed_form.stationary_controller import StationaryController

__version__ = "0.1.0"

__all__ = [
    "LQGSystem", "Forecast", "Problem", "load_problem", "parse_problem", "solve",
    "Solution", "Cost", "OnlineController", "Policy", "RevisionTracker", "portions_from_revisions",
    "LqgfError", "ValidationError", "DimensionError", "ForecastError",
    "ProblemFileError", "ProblemTooLargeError", "OutputError", "SolverError", "MissingDependencyError", "__version__",
    "StationarySystem", "StationaryForecast", "StationarySolution", "StationaryCost",
    "StationaryController", "StationaryError", "NotStabilizableError", "NotDetectableError",
    "UnitCircleModeError",
]
