"""Shared, cached computations for the claims, the errata and the figures.

Every expensive result (closed-form solutions, stacked-program verification
reports, Monte Carlo runs) is computed once per reproduction run and reused.
All randomness comes from fixed seeds, so two runs give the same numbers.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Callable

import numpy as np

from lqgf_opt.exceptions import ProblemFileError
from lqgf_opt.model.forecast import Forecast
from lqgf_opt.model.problem import Problem, load_problem
from lqgf_opt.closed_form.solution import Solution
from lqgf_opt.closed_form.solver import solve
from lqgf_opt.model.system import LQGSystem

__all__ = ["Settings", "Context", "EXAMPLES", "ROBOT_WEIGHTS"]

#: The paper's problem files, shipped as package data so that an installed wheel
#: reproduces the paper; ``examples/`` holds the user-facing copies (a test keeps
#: them identical).
EXAMPLES = Path(str(resources.files("lqgf_opt.paper") / "problems"))

#: Plausible choices for the missing Eq. 27 (the robot's Q and R).
ROBOT_WEIGHTS: dict[str, tuple[np.ndarray, np.ndarray]] = {
    "Q=I, R=I": (np.eye(4), np.eye(2)),
    "Q=diag(1,1,0,0), R=I": (np.diag([1.0, 1.0, 0.0, 0.0]), np.eye(2)),
    "Q=diag(1,1,0,0), R=0.01 I": (np.diag([1.0, 1.0, 0.0, 0.0]), 0.01 * np.eye(2)),
}


@dataclass(frozen=True)
class Settings:
    """What a reproduction run computes.

    ``quick`` shrinks the Monte Carlo sample sizes and the Fig. 2 grid so the
    whole run fits in a CI budget; every claim is still checked.
    """

    quick: bool = False
    seed: int = 20240501
    mc_samples: int = 200_000
    fig2_mc_samples: int = 20_000
    gammas: tuple[float, ...] = tuple(np.round(np.linspace(0.0, 1.0, 11), 10))
    alphas: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0)
    fig2_mc_points: tuple[tuple[float, float], ...] = ((0.0, 1.0), (0.5, 1.0), (1.0, 1.0), (1.0, 4.0))
    backends: tuple[str, ...] = ("cvxpy", "casadi")
    workers: int = 2

    @classmethod
    def make(cls, quick: bool = False, **over: Any) -> "Settings":
        if quick:
            base = dict(quick=True, mc_samples=20_000, fig2_mc_samples=4_000,
                        gammas=(0.0, 0.25, 0.5, 0.75, 1.0), alphas=(0.5, 1.0, 2.0),
                        fig2_mc_points=((0.5, 1.0), (1.0, 2.0)))
        else:
            base = {}
        base.update(over)
        return cls(**base)


@dataclass
class Context:
    """Lazily computed, cached results shared by claims and errata."""

    settings: Settings
    progress: Callable[[str], None] = lambda msg: None
    _cache: dict[tuple, Any] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)

    def _memo(self, key: tuple, make: Callable[[], Any]) -> Any:
        if key not in self._cache:
            self._cache[key] = make()
        return self._cache[key]

    # ---------------------------------------------------------------- problems
    def example(self, name: str) -> Problem:
        """``"scalar_R1"``, ``"scalar_R100"`` or ``"robot"``, from the package data."""
        path = EXAMPLES / f"{name}.json"
        if not path.is_file():
            raise ProblemFileError(f"{path}: the paper's problem file is missing from the installed "
                                   "package; reinstall lqgf-opt")
        return self._memo(("example", name), lambda: load_problem(path))

    def robot(self, weights: str = "Q=I, R=I", *, gamma: float = 0.5, alpha: float = 1.0,
              convention: str = "lookahead") -> Problem:
        """The robot of Sec. IV-B with one choice of the missing Eq. 27."""
        def make() -> Problem:
            base = self.example("robot")
            Q, R = ROBOT_WEIGHTS[weights]
            s0 = base.system
            s = LQGSystem.create(s0.A[0], s0.B[0], s0.C[0], Q, R, s0.X, s0.V[0], horizon=s0.T)
            fc = Forecast.window(base.forecast.total, horizon=s0.T, H=5, gamma=gamma, alpha=alpha,
                                 convention=convention)
            return Problem(s, fc, name=f"robot ({weights}, gamma={gamma:g}, alpha={alpha:g}, {convention})")
        return self._memo(("robot", weights, gamma, alpha, convention), make)

    def solution(self, problem: Problem) -> Solution:
        return self._memo(("solution", id(problem)), lambda: solve(problem))

    # ---------------------------------------------------------------- heavy, timed
    def timed(self, label: str, make: Callable[[], Any]) -> Any:
        import time

        self.progress(label)
        t0 = time.perf_counter()
        out = make()
        self.timings[label] = round(time.perf_counter() - t0, 3)
        return out

    def verify(self, name: str) -> Any:
        """The stacked-program cross-check report of an example (all backends)."""
        from ..verify.crosscheck import verify

        return self._memo(("verify", name), lambda: self.timed(
            f"stacked program: {name}", lambda: verify(self.example(name), backends=self.settings.backends)))

    def monte_carlo(self, problem: Problem, policy: str = "optimal", samples: int | None = None,
                    seed_offset: int = 0) -> Any:
        """A seeded Monte Carlo run of a policy."""
        from lqgf_opt.simulation.montecarlo import simulate

        n = self.settings.mc_samples if samples is None else samples
        seed = self.settings.seed + seed_offset
        key = ("mc", id(problem), policy, n, seed)
        return self._memo(key, lambda: self.timed(
            f"Monte Carlo: {problem.name or 'problem'}, {policy}, N={n}",
            lambda: simulate(self.solution(problem), policy, samples=n, seed=seed,
                             workers=self.settings.workers, progress=False)))
