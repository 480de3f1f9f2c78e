"""The closed-form route: the forecast-aware Kalman filter, the Riccati
recursion, the forecast coupling (M, N_0, feedforward gains), the solver that
runs them, its :class:`Solution` and the online controller.
"""

from .controller import OnlineController
from .solution import Cost, Solution
from .solver import solve

__all__ = ["solve", "Solution", "Cost", "OnlineController"]
